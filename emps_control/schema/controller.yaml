# Parameter schema of the controller node (generate_parameter_library's YAML shape). The values
# are in config/controller.yaml; doc/parameters.md is generated from this file.
# "(check: name)" marks a relation to other parameters, checked in code by that named check.
controller:
  sample_period: {type: double, read_only: true,
    description: "Controller sample period; must equal the plant's (s)",
    validation: {bounds<>: [1.0e-6, 1.0]}}
  design_delay: {type: double, read_only: true,
    description: "Computational delay the design models: the command computed at a sample acts this much later, at most one sample (s) (check: design_delay_within_sample)",
    validation: {bounds<>: [0.0, 1.0]}}
  compensation: {type: string, read_only: false,
    description: "Friction compensation strategy; switches bumplessly at the next sample (-)",
    validation: {one_of<>: [[none, linear, injected, feedforward, switched]]}}
  disturbance_bandwidth_scale: {type: double, read_only: false,
    description: "Multiplies the observer's disturbance-mode continuous-time pole (1 nominal, 0.5 the paper's reduced case); a change redesigns the observer and keeps its state (-)",
    validation: {bounds<>: [0.01, 20.0]}}
  design_model_file: {type: string, read_only: true,
    description: "Plant parameter file of the design model; empty = config/plant.yaml (path)"}
  lqr:
    position_tolerance: {type: double, read_only: true,
      description: "LQR (Bryson) tolerance of the carriage position error (m)", validation: {gt<>: [0.0]}}
    twist_tolerance: {type: double, read_only: true,
      description: "LQR (Bryson) tolerance of the coupling twist (rad)", validation: {gt<>: [0.0]}}
    motor_velocity_tolerance: {type: double, read_only: true,
      description: "LQR (Bryson) tolerance of the motor velocity (rad/s)", validation: {gt<>: [0.0]}}
    screw_velocity_tolerance: {type: double, read_only: true,
      description: "LQR (Bryson) tolerance of the screw velocity (rad/s)", validation: {gt<>: [0.0]}}
    torque_tolerance: {type: double, read_only: true,
      description: "LQR (Bryson) tolerance of the motor torque (N m)", validation: {gt<>: [0.0]}}
    control_tolerance: {type: double, read_only: true,
      description: "LQR (Bryson) tolerance of the servo voltage (V)", validation: {gt<>: [0.0]}}
  lqe:
    motor_torque_noise: {type: double, read_only: true,
      description: "Kalman filter noise, standard deviation per sample, at the motor torque where the command enters (N m)", validation: {gt<>: [0.0]}}
    load_torque_noise: {type: double, read_only: true,
      description: "Kalman filter noise, standard deviation per sample, of the unmodelled load torque (N m)", validation: {gt<>: [0.0]}}
    disturbance_noise: {type: double, read_only: true,
      description: "Kalman filter noise, standard deviation per sample, of the rate of change of the friction disturbance (N m/s)", validation: {gt<>: [0.0]}}
    tacho_noise: {type: double, read_only: true,
      description: "Kalman filter noise, standard deviation per sample, of the tacho measurement (rad/s)", validation: {gt<>: [0.0]}}
    encoder_noise: {type: double, read_only: true,
      description: "Kalman filter noise, standard deviation per sample, of the encoder measurement (m)", validation: {gt<>: [0.0]}}
  friction_model:
    ms_pos_init: {type: double, read_only: false,
      description: "Initial break-away torque M_S+ of the friction model, at most the design model's motor torque; applies at the next ~/reset_friction_model (N m) (check: breakaway_within_motor_torque)",
      validation: {gt_eq<>: [0.0]}}
    ms_neg_init: {type: double, read_only: false,
      description: "Initial break-away torque M_S- (negative), at least minus the design model's motor torque; applies at the next ~/reset_friction_model (N m) (check: breakaway_within_motor_torque)",
      validation: {lt_eq<>: [0.0]}}
    deadband_counts: {type: int, read_only: false,
      description: "|position error| of at most this many encoder counts gives M_frs = 0 at standstill (counts)",
      validation: {bounds<>: [0, 1000]}}
    adaptation_window: {type: double, read_only: false,
      description: "|reference velocity| below which adaptation may run (m/s)", validation: {gt<>: [0.0], lt_eq<>: [10.0]}}
    adaptation_time_constant: {type: double, read_only: true,
      description: "Lag filter that averages x_ed during deceleration (s)", validation: {gt<>: [0.0], lt_eq<>: [100.0]}}
    enable: {type: bool, read_only: false,
      description: "Friction model input enable; false zeroes M_frs (bool)"}
    adapt: {type: bool, read_only: false,
      description: "Friction model input adapt: adapt M_S+- (bool)"}
  limits:
    travel: {type: double, read_only: false,
      description: "A reference position beyond +- this is rejected and counted (m)", validation: {bounds<>: [1.0e-3, 100.0]}}
    measured_position: {type: double, read_only: false,
      description: "A measured carriage position beyond +- this is rejected and counted (m)", validation: {bounds<>: [1.0e-3, 100.0]}}
    max_motor_velocity: {type: double, read_only: false,
      description: "A measured motor velocity beyond +- this is rejected and counted (rad/s)", validation: {bounds<>: [1.0, 1.0e+5]}}
    max_velocity: {type: double, read_only: false,
      description: "A reference velocity beyond +- this is rejected and counted (m/s)", validation: {bounds<>: [1.0e-3, 100.0]}}
    max_acceleration: {type: double, read_only: false,
      description: "A reference acceleration beyond +- this is rejected and counted (m/s^2)", validation: {bounds<>: [1.0e-3, 1.0e+4]}}
    max_jerk: {type: double, read_only: false,
      description: "A reference whose jerk (a1 - a0) / Ts is beyond +- this is rejected and counted (m/s^3)", validation: {bounds<>: [1.0e-3, 1.0e+7]}}
    max_prediction_samples: {type: int, read_only: false,
      description: "Consecutive samples without a valid measurement that are bridged by prediction-only observer steps; after that the command is 0 V until a valid measurement returns (samples)",
      validation: {bounds<>: [0, 100000]}}
  autoactivate: {type: bool, read_only: true,
    description: "Configure and activate at start, so that `ros2 run` and the launch file give a working node; false: wait for `ros2 lifecycle set` (bool)"}
  resync:
    keep_adapted: {type: bool, read_only: false,
      description: "Keep the adapted M_S+- when the plant resets or restarts (bool)"}
