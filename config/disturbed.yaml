# The paper's scenario plus a bounded disturbance D(t) (eq. 17-19: U includes D),
# merged over config/paper.yaml:  dar-sim --params config/disturbed.yaml
# The paper simulates none; this exercises the three-in-one estimate Û on a
# signal it can only track with lag (0.5-0.8 Hz against the estimator's
# slowest mode, ~1 rad/s under the 80 % loss of motor 3).
disturbance:
  amplitude: [0.1, 0.1, 0.1, 0.1]      # [N m] per joint: 2-40 % of the torques the path needs
  frequency: [0.5, 0.7, 0.6, 0.8]      # [Hz]
