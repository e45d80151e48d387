# myRIO-1900 bridge of the two-Magician dual-arm rig (DESIGN §8).
#
#   ros2 run dar_aifo myrio_bridge --ros-args --params-file config/hardware.yaml
#   (here: .venv/bin/myrio_bridge --ros-args --params-file config/hardware.yaml)
#
# The same file gives the calibration to the emulator (dar-myrio-emulator
# --config config/hardware.yaml), so the two ends agree. The values in the
# calibration and torque_map sections are PLACEHOLDERS until the rig is
# calibrated: docs/hardware_bringup.md §4-5 says how to measure each one.
# Every parameter is declared with a description and range by the node
# (`ros2 param describe /myrio_bridge <name>`); unknown names are refused.
myrio_bridge:
  ros__parameters:
    # ---- link (docs/myrio_protocol.md)
    port: /dev/ttyUSB0          # device path, pty path or pyserial URL (loop://)
    baud: 921600                # §9: 921600 recommended, 460800 the minimum for 1 kHz
    exclusive: true             # lock the port (TIOCEXCL) against a second bridge
    state_rate_hz: 1000         # requested STATE rate (the myRIO may adjust it)
    watchdog_ms: 50             # requested myRIO command watchdog (it may only lower it)
    pwm_freq_hz: 20000
    stale_ms: 20.0              # no fresh STATE this long: joint_states withheld, outputs disabled
    link_timeout_ms: 500.0      # no valid frame this long: link lost, re-handshake
    handshake_timeout_ms: 2000.0
    command_timeout_ms: 50.0    # an /dar/effort_applied older than this disables the outputs
    reconnect_initial_s: 0.05   # back-off after a failed open / lost port, doubling ...
    reconnect_max_s: 2.0        # ... up to this
    # ---- enable / e-stop (settable at runtime: ros2 param set /myrio_bridge enabled true)
    rt_priority: 50             # SCHED_FIFO priority of the bridge's threads (0: normal scheduler;
                                # needs CAP_SYS_NICE or an rtprio limit, else a warning)
    enabled: false              # drive the motors; a false -> true edge also clears latches
    min_subscribers: 0          # joint_states readers to wait for before enabled drives (dar-sim: 3)
    estop: false                # latch the myRIO's e-stop (clear: estop false, then enabled false -> true)
    rearm_after_watchdog: true  # clear a WATCHDOG latch by itself while enabled
    torque_limit: [0.5, 0.5, 0.5, 0.5]   # |τ| per joint, convention A [N m]; bring-up value,
                                         # raise towards the controller's 5 N m once calibrated
    # ---- feedback (the paper's rig low-pass filters its feedback, Sec. 6.2)
    feedback_filter: observer   # observer: α-β-γ tracker predicting with the nominal model under
                                # the applied torque (default); tracking: the same without the
                                # model; lowpass: the Butterworths below (lag 4.5 ms at 50 Hz)
    observer_time_constant_ms: 20.0  # observer memory
    tracking_time_constant_ms: 6.0   # model-free tracker memory; 4.5 more robust to delay, 8 smoother
    params_file: ""             # scenario whose robot section is the observer's model ('' = paper.yaml)
    position_cutoff_hz: 50.0    # lowpass: 2nd-order Butterworth on q; 0 = off: raw 4096-count
                                # steps make the controller chatter (docs/hardware_bringup.md)
    velocity_cutoff_hz: 50.0    # lowpass: on the backward-difference velocity; 0 = off
    # ---- diagnostics
    status_rate_hz: 10.0        # /dar/bridge_status
    log_period_s: 5.0           # one summary log line this often (state changes at once)

    # ---- calibration: counts -> convention-A angles (dar_control/hardware/bridge_core.py)
    #   φ_i = 2π counts_i / (counts_per_rev_i · gear_ratio_i)
    #   J_i = encoder_sign_i · φ_i + zero_offset_i         (Magician joint angle)
    #   magician: q1 = π/2 − J(ch0), q1 + q2 = J(ch1); q3 = π/2 − J(ch2), q3 + q4 = J(ch3)
    #   direct:   q_i = J_i
    # Arm 2 faces arm 1 (mirrored), hence its signs −1 and the π on channel 3;
    # with these values both arms read the same counts at q(0).
    calibration:
      counts_per_rev: [4096, 4096, 4096, 4096]   # after ×4 quadrature decoding
      gear_ratio: [1.0, 1.0, 1.0, 1.0]           # encoder turns per joint turn
      encoder_sign: [1.0, 1.0, -1.0, -1.0]
      zero_offset: [0.0, 0.0, 0.0, 3.141592653589793]   # J at count 0 [rad]
      joint_mapping: magician
      calibrated_on: ""         # date / who / how (free text, kept with recordings)

    # ---- torque -> PWM, per channel (the paper's PWM -> speed -> torque blocks)
    #   τ_m = τ + friction_offset · sat(ω / friction_velocity_band)
    #   x   = τ_m / torque_per_duty + back_emf · ω
    #   d   = x + deadband · sat(x / deadband_blend);  duty = pwm_sign · clip(d, ±duty_limit)
    # τ, ω at the channel's joint shaft (positive where counts increase).
    torque_map:
      torque_per_duty: [6.0, 6.0, 6.0, 6.0]   # joint torque at 100 % duty, at stall [N m]
      deadband: [0.03, 0.03, 0.03, 0.03]      # duty that just starts the motor [fraction]
      deadband_blend: 0.005                   # |x| below which the deadband step is ramped [fraction]
      friction_offset: [0.0, 0.0, 0.0, 0.0]   # Coulomb friction feed-forward [N m]
      friction_velocity_band: 0.05            # [rad/s]
      back_emf: [0.0, 0.0, 0.0, 0.0]          # duty per rad/s (= 1 / no-load speed at 100 %)
      pwm_sign: [1.0, 1.0, 1.0, 1.0]          # −1 where positive duty turns counts negative
      duty_limit: [0.3, 0.3, 0.3, 0.3]        # bring-up value; 1.0 once calibrated
