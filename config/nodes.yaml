# ROS 2 parameters of the dar_aifo nodes (ros2 run dar_aifo <node> --ros-args
# --params-file config/nodes.yaml). Each parameter is declared by its node
# with a description and a range (`ros2 param describe`); the scenario values
# (robot, gains, path, faults) come from config/paper.yaml via params_file.
controller:
  ros__parameters:
    mode: lockstep                 # lockstep | realtime
    params_file: ""                # scenario YAML merged over config/paper.yaml
    controller: scheme2-adaptive   # scheme1|scheme2 - robust|adaptive
    alpha: 0.95                    # fractional order of the surface, (0, 1)
    adaptation: ""                 # "" = params file's (torque_space); or derivative_integral, ... (ablation)
    integral_gain: 1.0             # [-] c of the derivative_integral reading only
    torque_limit: [5.0, 5.0, 5.0, 5.0]   # [N m]
    stale_timeout_s: 0.05          # [s] older joint states -> zero torque; an older reference is held
    reentry_s: 0.5                 # [s] shortest re-entry onto the path after a gap in the joint states
    hold_s: 0.1                    # [s] a held reference comes to rest, and back onto the path, over this
trajectory_planner:
  ros__parameters:
    mode: lockstep
    params_file: ""
    arc_angle_deg: 0.0             # 0: the scenario's (45 deg)
    rate_hz: 250.0                 # realtime reference rate [Hz]: the controller moves the latest
                                   # point to each state's stamp (4 ms: < 2.4e-7 rad)
fault_injector:
  ros__parameters:
    mode: lockstep
    params_file: ""
    faults: paper                  # paper | none | path to a fault YAML
    kappa: 0.01                    # [N m] scale of the paper's phi1
    enabled: true
plant:
  ros__parameters:
    mode: lockstep
    params_file: ""
    duration_s: 0.0                # 0: the whole path
    rate_hz: 1000.0                # realtime step rate [Hz]
    min_subscribers: 3             # controller, fault injector, recorder
    stale_timeout_s: 0.05
