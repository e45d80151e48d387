# The paper's simulation scenario (Tuan & Ha 2024, Sec. 6.1, Tables II, III),
# in SI units. Readings of ambiguous values: docs/paper_readings.md.
robot:
  # Table II. Lengths printed in mm, here in m.
  m: [0.25, 0.27, 0.25, 0.27]          # link masses m1..m4 [kg]
  l: [0.135, 0.147, 0.135, 0.147]      # link lengths l1..l4 [m]
  I: [0.03, 0.036, 0.03, 0.036]        # link inertias about the COM [kg m^2], as printed
  k: [0.065, 0.070, 0.065, 0.070]      # joint-to-COM distances k1..k4 [m]
  g: 9.81                              # gravity [m/s^2], along -y
  base1: [-0.08769, -0.0035]           # base of arm 1 (joints q1, q2) [m]
  base2: [0.08769, -0.0035]            # base of arm 2 (joints q3, q4) [m]
  q0: [0.0, 2.6179938779914944, 3.141592653589793, -2.6179938779914944]  # [0, 5pi/6, pi, -5pi/6] rad
  object_mass: 0.3                     # gripped object [kg], held from the start of phase 2 (t = 3 s: the lift)
  object_width: 0.010                  # d1: gripper spacing at pick-up [m]
  # Printed in Table II but used by nothing in the paper; kept for the record.
  unexplained: {zeta: 0.35, d2: 0.147}

friction:
  # Eq. 15: T_f = b |D^eta q|^mu D^eta q. b printed "110", read as N*mm*s^eta.
  b: [0.110, 0.110, 0.110, 0.110]      # [N m s^eta]
  mu: [0.4, 0.4, 0.4, 0.4]             # [-]
  eta: 0.65                            # fractional order of the viscoelastic term [-]

gains:
  # Table III.
  scheme1:
    beta: [5.0, 4.0, 4.0, 3.0]
    lambda: [0.04, 0.05, 0.03, 0.05]
    K: [4.0, 4.0, 5.0, 5.0]
    zeta1: 0.8
    epsilon: 0.05
    Upsilon: [1.2, 1.6, 0.8, 1.4]
  scheme2:
    beta: [4.0, 5.0, 3.5, 3.0]
    gamma: [0.1, 0.25, 0.2, 0.3]
    K: [5.0, 4.0, 6.0, 5.0]
    zeta2: 3
    epsilon: 0.05
    Upsilon: [1.4, 1.2, 1.7, 0.9]

controller:
  alpha: 0.95                          # fractional order of the sliding surface, (0, 1)
  torque_limit: [5.0, 5.0, 5.0, 5.0]   # |T_i| saturation [N m]
  # Reading of eq. 54 (a deviation from the paper's letter; docs/paper_readings.md):
  # torque_space: U_hat_dot = Gamma M(q) D^(1-alpha) (s_dot + c beta s), Gamma = diag(g / Upsilon)
  adaptation: torque_space
  adaptation_gain: 4000.0              # g [1/s^2], (0, 1e6]: the s-loop gain M^-1 Gamma M has Gamma's eigenvalues
  torque_integral_gain: 1.0            # c of the torque_space readings [-], [0, 50]; stable in the boundary layer for c < 1 + K/(eps beta)
  integral_gain: 1.0                   # c of derivative_integral: U_hat_dot = Ups^-1 M^-1 (D^(2-alpha) s + c beta s); > 1 loses stability at alpha 0.8
  switching: sat                       # sgn(s) -> sat(s/eps) (Table III) or smooth: s/(|s| + eps), C^1

trajectory:
  # Sec. 6.1 path, SI. Times in s.
  gripper_start: [[-0.080, 0.070], [0.080, 0.070]]
  gripper_pick: [[-0.060, 0.150], [-0.050, 0.150]]
  obstacle_centre: [0.0, 0.150]
  arc_radius: 0.055
  arc_angle_deg: 45.0                  # "half-quarter of a circle", clockwise over the top
  t_phase1: 2.0                        # phase 1 motion: grippers to the pick points
  t_grasp: 1.0                         # hold while grasping; the arms take the weight at its end (phase 2 start)
  t_phase2: 2.0                        # phase 2 motion: object along the arc
  t_hold: 5.0                          # final hold: the faults' transients decay

faults:
  # Eq. 16, 63, 64: applied torque T_i + eta_i(t) phi_i, eta_i = 1 - exp(-a_i (t - t_f)).
  # The paper's "eta = diag(1.5, 0, 1.2, 0)" are the evolution rates a_i.
  # phi1 is scaled by kappa (paper: 1e3, from another unit system; see docs).
  - {kind: paper_phi1, joint: 1, onset: 4.0, rate: 1.5, kappa: 0.01}     # kappa [N m]
  - {kind: loss_of_effectiveness, joint: 3, onset: 4.5, rate: 1.2, loss: 0.8}   # motor 3 keeps 20 %

disturbance:
  # Bounded disturbance D(t) = amplitude * sin(2 pi f t + phase), per joint.
  amplitude: [0.0, 0.0, 0.0, 0.0]   # [N m]; the paper simulates none (config/disturbed.yaml adds one)
  frequency: [0.5, 0.7, 0.6, 0.8]           # [Hz]

sim:
  dt: 0.001                            # control and plant step [s]
