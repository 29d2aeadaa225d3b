# LQG position controller with friction compensation (ROS 2 parameter file, node controller).
# Read by the controller node and by emps_evaluate. SI units; torques on the screw (N m).
/**/controller:
  ros__parameters:
    sample_period: 0.001            # s, controller sample period (the design also works at 0.0005)
    design_delay: 0.001             # s, computational delay the design models: the command
                                    # computed at a sample acts this much later (0 ... one
                                    # sample); plant.yaml's amplifier.command_delay is the
                                    # plant's own, so a mismatch can be studied
    compensation: injected          # none | linear | injected | feedforward | switched
    disturbance_bandwidth_scale: 1.0  # multiplies the disturbance mode's continuous-time pole
                                      # (1.0 nominal, 0.5 = the paper's reduced case, figs. 17-18)
    design_model_file: ""           # plant parameter file of the design model; "" = config/plant.yaml
    lqr:                            # Bryson's rule: weight = 1 / tolerance^2 of each quantity;
                                    # tuned for the margins with one sample of delay beyond
                                    # design_delay (emps_design_report) and a stable loop while
                                    # the screw sticks (a loose twist makes the motor chatter
                                    # against a stuck screw)
      position_tolerance: 2.0e-5    # m, carriage position error
      twist_tolerance: 0.005        # rad, coupling twist
      motor_velocity_tolerance: 5.0   # rad/s
      screw_velocity_tolerance: 5.0   # rad/s
      torque_tolerance: 0.01        # N m, motor torque
      control_tolerance: 2.0        # V, servo voltage: a loop slow enough for the delay
    lqe:                            # Kalman filter noise model (standard deviations per sample)
      motor_torque_noise: 1.0e-2    # N m, at the motor torque, where the command enters: 5x
                                    # the current loop's ripple, as loop transfer recovery at
                                    # the plant input (the paper's LQG/LTR): it brings the
                                    # loop's margins near the LQR loop's
      load_torque_noise: 2.0e-3     # N m, unmodelled load torque
      disturbance_noise: 1.2        # N m/s, rate of change of the friction disturbance
      tacho_noise: 0.21             # rad/s, the plant's tacho: sqrt(4 mV^2 + (0.305 mV)^2 / 12)
                                    # / 19.1 mV s/rad (plant.yaml tacho.*; tested to agree)
      encoder_noise: 3.6e-7         # m, encoder quantisation: 1.25 um / sqrt(12)
    friction_model:                 # nonlinear friction model (section 3.2)
      ms_pos_init: 0.043            # N m, initial M_S+ (> 0)
      ms_neg_init: -0.046           # N m, initial M_S- (< 0)
      deadband_counts: 1            # |error| <= this many counts gives M_frs = 0 at standstill;
                                    # 0 = zero only at zero counts, where the relay of the
                                    # model makes injected hunt; 1 = "zero within the
                                    # resolution" read as +-1 count (see README, hunting)
      adaptation_window: 0.02       # m/s, |reference velocity| below which adaptation may run
      adaptation_time_constant: 0.005  # s, lag filter that averages x_ed during deceleration
      enable: true                  # friction model input `enable`
      adapt: false                  # friction model input `adapt`
    # -- the node: input validation and resynchronisation (the offline tools ignore these) --
    limits:                         # a message beyond these is rejected and counted
      travel: 0.5                   # m, |reference position|
      measured_position: 1.0        # m, |measured carriage position|
      max_motor_velocity: 1000.0    # rad/s, |measured motor velocity|
      max_velocity: 2.0             # m/s, |reference velocity|
      max_acceleration: 100.0       # m/s^2, |reference acceleration|
      max_jerk: 1000.0              # m/s^3, |reference jerk| = |a1 - a0| / Ts of its two points
                                    # (5x the profiles' 200 m/s^3)
      max_prediction_samples: 20    # missing/invalid samples bridged by prediction-only
                                    # observer steps; more in a row give 0 V until resync
    autoactivate: true              # configure and activate at start (lifecycle node); false:
                                    # unconfigured until `ros2 lifecycle set`
    resync:
      keep_adapted: true            # keep the adapted M_S+- over a plant reset or restart
