# LQG position controller with friction compensation (ROS 2 parameter file, node controller):
# the values, read by the controller node and by emps_evaluate. What each parameter means, its
# unit and its rules are in the schema (emps_control/schema/controller.yaml,
# doc/parameters.md); the comments here say why a value was chosen.
/**/controller:
  ros__parameters:
    sample_period: 0.001            # the plant's (the design also works at 0.0005)
    design_delay: 0.001             # plant.yaml's amplifier.command_delay is the plant's own,
                                    # so a mismatch can be studied
    compensation: injected
    disturbance_bandwidth_scale: 1.0  # nominal; 0.5 = the paper's reduced case, figs. 17-18
    design_model_file: ""
    lqr:                            # Bryson's rule: weight = 1 / tolerance^2 of each quantity;
                                    # tuned for the margins with one sample of delay beyond
                                    # design_delay (emps_design_report) and a stable loop while
                                    # the screw sticks (a loose twist makes the motor chatter
                                    # against a stuck screw)
      position_tolerance: 2.0e-5
      twist_tolerance: 0.005
      motor_velocity_tolerance: 5.0
      screw_velocity_tolerance: 5.0
      torque_tolerance: 0.01
      control_tolerance: 2.0        # a loop slow enough for the delay
    lqe:
      motor_torque_noise: 1.0e-2    # 5x the current loop's ripple, as loop transfer recovery
                                    # at the plant input (the paper's LQG/LTR): it brings the
                                    # loop's margins near the LQR loop's
      load_torque_noise: 2.0e-3
      disturbance_noise: 1.2
      tacho_noise: 0.21             # the plant's tacho: sqrt(4 mV^2 + (0.305 mV)^2 / 12)
                                    # / 19.1 mV s/rad (plant.yaml tacho.*; tested to agree)
      encoder_noise: 3.6e-7         # encoder quantisation: 1.25 um / sqrt(12)
    friction_model:                 # nonlinear friction model (section 3.2)
      ms_pos_init: 0.043            # the plant's break-away torques
      ms_neg_init: -0.046
      deadband_counts: 1            # 0 = zero only at zero counts, where the relay of the
                                    # model makes injected hunt; 1 = "zero within the
                                    # resolution" read as +-1 count (see README, hunting)
      adaptation_window: 0.02
      adaptation_time_constant: 0.005
      enable: true
      adapt: false
    # -- the node: input validation and resynchronisation (the offline tools ignore these) --
    limits:
      travel: 0.5
      measured_position: 1.0
      max_motor_velocity: 1000.0
      max_velocity: 2.0
      max_acceleration: 100.0
      max_jerk: 1000.0              # 5x the profiles' 200 m/s^3
      max_prediction_samples: 20
    autoactivate: true
    resync:
      keep_adapted: true
