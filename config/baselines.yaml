# Gains of the baseline controllers (issue 14; equations in docs/controllers.md).
# Vectors are per joint (q1, q2, q3, q4). The torque limit (controller.torque_limit)
# and the period (sim.dt) come from the scenario, the same for every controller.
# A --params file may carry its own `baselines:` section; it is merged over this
# one key by key (a tuned set from dar-tune has that shape).
#
# Where the values come from: HAND-TUNED on the paper scenario (config/paper.yaml,
# the paper's faults, offline, ideal sensor), see the comment of each block; they
# are starting points, not optimised (the tuner's sets replace them).
baselines:
  pd-ctc:
    # T = M (qdd_d - kd e_dot - kp e) + C qdot + G.  Error dynamics e'' + kd e' + kp e = M^-1 U:
    # critically damped (kd = 2 sqrt(kp)). Hand-tuned: w_n = 20 -> 30 rad/s halved the hold error
    # after the motor-3 fault (11.9 -> 5.2 deg); no integral action, so a fault leaves an offset.
    kp: [900.0, 900.0, 900.0, 900.0]         # [1/s^2], > 0 (= w_n^2)
    kd: [60.0, 60.0, 60.0, 60.0]             # [1/s], > 0 (= 2 w_n)
  smc:
    # T = M (qdd_d - lam e_dot - K sat(s/phi)) + C qdot + G,  s = e_dot + lam e.
    # Hand-tuned: lam = the PD's bandwidth order (20 rad/s); K must exceed the fault's share in
    # acceleration units: K = 10 and 40 let q3 fall away after the 80 % loss of motor 3 (116, 91 deg),
    # K = 100 holds it (1.1 deg); phi = 0.5 keeps the layer's gain K/phi at 200 1/s.
    lam: [20.0, 20.0, 20.0, 20.0]            # surface slope [1/s], > 0
    K: [100.0, 100.0, 100.0, 100.0]          # switching gain [rad/s^2], > 0 (torque M K)
    phi: [0.5, 0.5, 0.5, 0.5]                # boundary layer [rad/s], > 0 (inside: gain K/phi [1/s])
  asmc:
    # smc with K_hat' = gamma |s| sgn(|s| - delta), K_hat in [K_min, K_max], frozen under saturation.
    # Hand-tuned: K_hat settles where |s| = delta, so e ~ delta/lam: delta 0.05 -> 0.03 (0.14 -> 0.09 deg
    # in phase 1); gamma 200 -> 500 and K_max 100 -> 200 for the motor-3 fault (0.65 -> 0.27 deg).
    # With the 4096-count encoder |s| is noisy above delta and K_hat climbs to K_max (docs/controllers.md).
    lam: [20.0, 20.0, 20.0, 20.0]            # [1/s], > 0
    K0: [10.0, 10.0, 10.0, 10.0]             # K_hat(0) [rad/s^2], in [K_min, K_max]
    K_min: [1.0, 1.0, 1.0, 1.0]              # [rad/s^2], > 0
    K_max: [200.0, 200.0, 200.0, 200.0]      # [rad/s^2], >= K_min
    gamma: [500.0, 500.0, 500.0, 500.0]      # adaptation rate [1/s^2], > 0
    delta: [0.03, 0.03, 0.03, 0.03]          # |s| below which K_hat decreases [rad/s], in (0, phi)
    phi: [0.2, 0.2, 0.2, 0.2]                # boundary layer [rad/s], > 0
  rbf-smc:
    # T = M qdd_r + C qdot_r + G - Kd s - K sat(s/phi) - U_hat,  U_hat_i = W_i^T phi_i(q_i - q0_i, qdot_i),
    # W_i' = Gamma (phi_i s_i - sigma |s_i| W_i),  |W_i| <= W_max.
    # Hand-tuned: lam as smc; Kd = 5, K = 0.3 tracked to 0.04 deg but saturated 22 % of the samples
    # with the encoder; Kd = 1.5, K = 0.2 keep 0.04-0.06 deg ideal and 0.4 % saturated with it.
    # Gamma: U_hat reaches the ~0.4 N m fault share in ~0.3 s at |s| ~ 0.05 rad/s.
    lam: [20.0, 20.0, 20.0, 20.0]            # [1/s], > 0
    Kd: [1.5, 1.5, 1.5, 1.5]                 # [N m s/rad], > 0
    K: [0.2, 0.2, 0.2, 0.2]                  # [N m], > 0
    phi: [0.1, 0.1, 0.1, 0.1]                # [rad/s], > 0
    Gamma: [20.0, 20.0, 20.0, 20.0]          # [N m/rad], > 0
    sigma: [0.1, 0.1, 0.1, 0.1]              # e-modification [1/(N m)], >= 0
    W_max: [5.0, 5.0, 5.0, 5.0]              # bound of |W_i| [N m], > 0
    q_span: 1.5                              # centres q0_i + [-q_span, q_span] [rad]
    n_q: 5                                   # centres along q, integer in [1, 15]
    qdot_span: 1.2                           # centres in [-qdot_span, qdot_span] [rad/s]
    n_qdot: 3                                # centres along qdot, integer in [1, 15]
    width: 1.0                               # Gaussian width / centre spacing [-], > 0
    bias: true                               # a constant basis node
  itsmc:
    # Scheme N adaptive at alpha = 1 through the AIFO-FTSMC tick: the scheme's Table III gains
    # (gains.schemeN of the scenario) unless `gains:` here overrides some of them, and the
    # scenario's reading of eq. 54 (controller.adaptation, --adaptation). Not tuned: the paper's.
    scheme: 2                                # 1 or 2
