# Search spaces of dar-tune (docs/tuning.md), one mapping per controller name.
# A key is a dotted path into the scenario mapping that `dar-sim --params` merges
# over config/paper.yaml (for baselines: the `baselines:` section, defaults in
# config/baselines.yaml). Each entry:
#   low, high   bounds (numbers, low < high; log: low > 0), in the parameter's own unit
#   log         sample log-uniformly (default false)
#   per_joint   true: one value per joint (4 parameters: name[1]..name[4]);
#               false: one value for all four joints (a 4-vector of it) (default true)
#   int         integer parameter (default false)
# The paper's (Table III) or the config's values are the first trial when they lie inside.
# Ranges: a decade or more around the defaults; alpha over the fractional range the
# paper discusses (0.5, 1); torque limit, epsilon, zeta are not tuned (same for all).

cost:
  # cost of a trial = mean over the training scenarios of
  #   w_iae * IAE + w_ise * ISE + w_fault * fault deviation + w_final * final error
  #   + w_tv * TV + w_sat * saturated share
  # IAE [deg s] and ISE [deg^2 s]: mean over joints of the integral of |e|, e^2 over the run;
  # fault deviation [deg]: max |e| over joints from the first fault onset on, minus the
  #   max |e| before it (what the fault added, >= 0);
  # final error [deg]: max |e| over joints in the last 1 s of the run (run_metrics' final_max_error_deg);
  # TV [N m / s]: sum over joints of sum_k |T_k - T_k-1|, per second of run;
  # saturated share [-]: fraction of (tick, joint) samples at the torque limit.
  weights: {iae: 1.0, ise: 0.0, fault: 1.0, final: 1.0, tv: 0.1, sat: 10.0}
  abort_error_deg: 30.0        # a run stops (the trial is pruned) once any |e| exceeds this [deg]

controllers:
  scheme2-adaptive:
    controller.alpha: {low: 0.5, high: 0.999}
    gains.scheme2.beta: {low: 0.5, high: 40.0, log: true}
    gains.scheme2.gamma: {low: 0.01, high: 5.0, log: true}
    gains.scheme2.K: {low: 0.5, high: 40.0, log: true}
    gains.scheme2.Upsilon: {low: 0.05, high: 20.0, log: true}
  scheme2-robust:
    controller.alpha: {low: 0.5, high: 0.999}
    gains.scheme2.beta: {low: 0.5, high: 40.0, log: true}
    gains.scheme2.gamma: {low: 0.01, high: 5.0, log: true}
    gains.scheme2.K: {low: 0.5, high: 40.0, log: true}
  scheme1-adaptive:
    controller.alpha: {low: 0.5, high: 0.999}
    gains.scheme1.beta: {low: 0.5, high: 40.0, log: true}
    gains.scheme1.lambda: {low: 0.003, high: 1.0, log: true}
    gains.scheme1.K: {low: 0.5, high: 40.0, log: true}
    gains.scheme1.Upsilon: {low: 0.05, high: 20.0, log: true}
  scheme1-robust:
    controller.alpha: {low: 0.5, high: 0.999}
    gains.scheme1.beta: {low: 0.5, high: 40.0, log: true}
    gains.scheme1.lambda: {low: 0.003, high: 1.0, log: true}
    gains.scheme1.K: {low: 0.5, high: 40.0, log: true}
  itsmc:
    # alpha = 1 by construction; the scheme-2 gains it uses, under baselines.itsmc.gains
    baselines.itsmc.gains.beta: {low: 0.5, high: 40.0, log: true}
    baselines.itsmc.gains.gamma: {low: 0.01, high: 5.0, log: true}
    baselines.itsmc.gains.K: {low: 0.5, high: 40.0, log: true}
    baselines.itsmc.gains.Upsilon: {low: 0.05, high: 20.0, log: true}
  pd-ctc:
    baselines.pd-ctc.kp: {low: 10.0, high: 5000.0, log: true}
    baselines.pd-ctc.kd: {low: 2.0, high: 200.0, log: true}
  smc:
    baselines.smc.lam: {low: 1.0, high: 100.0, log: true}
    baselines.smc.K: {low: 0.5, high: 200.0, log: true}
    baselines.smc.phi: {low: 0.005, high: 2.0, log: true}
  asmc:
    baselines.asmc.lam: {low: 1.0, high: 100.0, log: true}
    baselines.asmc.K0: {low: 1.0, high: 100.0, log: true}
    baselines.asmc.gamma: {low: 1.0, high: 5000.0, log: true}
    baselines.asmc.phi: {low: 0.06, high: 2.0, log: true}     # > delta (0.05)
  rbf-smc:
    baselines.rbf-smc.lam: {low: 1.0, high: 100.0, log: true}
    baselines.rbf-smc.Kd: {low: 0.1, high: 50.0, log: true}
    baselines.rbf-smc.K: {low: 0.01, high: 5.0, log: true}
    baselines.rbf-smc.phi: {low: 0.005, high: 2.0, log: true}
    baselines.rbf-smc.Gamma: {low: 0.5, high: 500.0, log: true}
