# Parameter schema of the plant_sim node (generate_parameter_library's YAML shape). The values
# are in config/plant.yaml; doc/parameters.md is generated from this file (emps_parameter_doc).
# "(check: name)" marks a relation to other parameters, checked in code by that named check.
plant_sim:
  sample_period: {type: double, read_only: true,
    description: "Sample period of the plant, its sensors and /clock (s); must equal the controller's and be a whole number of nanoseconds (the node refuses to start otherwise)",
    validation: {bounds<>: [1.0e-6, 1.0]}}
  internal_step: {type: double, read_only: true,
    description: "Exact-discretisation step inside a sample (s); must divide sample_period into whole steps (check: internal_step_divides_sample_period)",
    validation: {bounds<>: [1.0e-9, 1.0]}}
  seed: {type: int, read_only: true,
    description: "Seed of the tacho noise generator (-)",
    validation: {bounds<>: [0, 2147483647]}}
  amplifier:
    gain: {type: double, read_only: true,
      description: "Motor torque per servo voltage (N m/V)", validation: {gt<>: [0.0]}}
    saturation: {type: double, read_only: true,
      description: "Servo amplifier input range, +- (V)", validation: {gt<>: [0.0]}}
    current_loop_time_constant: {type: double, read_only: true,
      description: "First-order lag of the current loop (s)", validation: {gt<>: [0.0]}}
    command_delay: {type: double, read_only: true,
      description: "Delay from a sample instant until the command computed from it acts: whole internal steps, at most 4 samples (s) (check: command_delay_in_whole_steps); realtime timing needs at least one sample (the node refuses to start otherwise)",
      validation: {gt_eq<>: [0.0]}}
  motor:
    inertia: {type: double, read_only: true,
      description: "Motor rotor inertia with tachometer (kg m^2)", validation: {gt<>: [0.0]}}
  coupling:
    stiffness: {type: double, read_only: true,
      description: "Torsional stiffness of the motor-screw coupling (N m/rad)", validation: {gt<>: [0.0]}}
    damping: {type: double, read_only: true,
      description: "Damping of the coupling (N m s/rad)", validation: {gt_eq<>: [0.0]}}
  screw:
    inertia: {type: double, read_only: true,
      description: "Ball screw inertia (kg m^2)", validation: {gt<>: [0.0]}}
    lead: {type: double, read_only: true,
      description: "Ball screw lead; i = lead / 2 pi (m/rev)", validation: {gt<>: [0.0]}}
  carriage:
    mass: {type: double, read_only: true,
      description: "Carriage mass with load (kg)", validation: {gt<>: [0.0]}}
  friction:
    coulomb_pos: {type: double, read_only: true,
      description: "Load-side Coulomb friction for positive velocity, magnitude (N m)", validation: {gt_eq<>: [0.0]}}
    coulomb_neg: {type: double, read_only: true,
      description: "Load-side Coulomb friction for negative velocity, magnitude (N m)", validation: {gt_eq<>: [0.0]}}
    breakaway_pos: {type: double, read_only: true,
      description: "Static (break-away) torque in positive direction, >= coulomb_pos (N m) (check: breakaway_at_least_coulomb)",
      validation: {gt_eq<>: [0.0]}}
    breakaway_neg: {type: double, read_only: true,
      description: "Static (break-away) torque in negative direction, magnitude, >= coulomb_neg (N m) (check: breakaway_at_least_coulomb)",
      validation: {gt_eq<>: [0.0]}}
    viscous: {type: double, read_only: true,
      description: "Viscous friction coefficient (N m s/rad)", validation: {gt_eq<>: [0.0]}}
    stribeck_velocity: {type: double, read_only: true,
      description: "Stribeck decay velocity; 0 disables the Stribeck curve (rad/s)", validation: {gt_eq<>: [0.0]}}
  friction_wheel:
    engaged: {type: bool, read_only: true,
      description: "Whether the friction wheel adds its friction (bool)"}
    coulomb: {type: double, read_only: true,
      description: "Coulomb friction the wheel adds to both levels (N m)", validation: {gt_eq<>: [0.0]}}
    breakaway: {type: double, read_only: true,
      description: "Break-away torque the wheel adds to both directions (N m)", validation: {gt_eq<>: [0.0]}}
    viscous: {type: double, read_only: true,
      description: "Viscous friction the wheel adds (N m s/rad)", validation: {gt_eq<>: [0.0]}}
  tacho:
    gain: {type: double, read_only: true,
      description: "Tachometer gain; its voltage is converted back to rad/s with it at the plant interface (V s/rad)",
      validation: {gt<>: [0.0]}}
    noise_std: {type: double, read_only: true,
      description: "White noise of the tacho voltage, standard deviation; 0 = ideal sensor (V)", validation: {gt_eq<>: [0.0]}}
    offset: {type: double, read_only: true,
      description: "Constant tacho offset voltage (V)"}
    adc_bits: {type: int, read_only: true,
      description: "Bits of the drive's tacho converter; 0 = not quantised (-)", validation: {bounds<>: [0, 32]}}
    adc_range: {type: double, read_only: true,
      description: "Input range +- of the tacho converter (V)", validation: {gt<>: [0.0]}}
  encoder:
    resolution: {type: double, read_only: true,
      description: "Encoder resolution at the carriage (m/count)", validation: {gt<>: [0.0]}}
  timing_mode: {type: string, read_only: true,
    description: "lockstep: step when the command of the published sample arrives; realtime: step on a wall-clock timer at the sample period (-)",
    validation: {one_of<>: [[lockstep, realtime]]}}
  lockstep_timeout: {type: double, read_only: false,
    description: "Wall time to wait for a command in lockstep; then the last command is held and a miss counted (s)",
    validation: {bounds<>: [1.0e-3, 3600.0]}}
  command_timeout: {type: double, read_only: false,
    description: "Time without a valid command after which the watchdog commands u_servo = 0 V (zero motor torque) until a command answers the current sample: wall time in realtime, sim time of missed samples in lockstep (s)",
    validation: {bounds<>: [1.0e-4, 3600.0]}}
  stall_timeout: {type: double, read_only: true,
    description: "Realtime: a main loop that has not passed for this long (blocked in the middleware, say) ends the process with its stacks logged and exit code 1; 0 disables (s of wall time)",
    validation: {bounds<>: [0.0, 60.0]}}
  autoactivate: {type: bool, read_only: true,
    description: "Configure and activate at start, so that `ros2 run` and the launch file give a working node; false: wait for `ros2 lifecycle set` (bool)"}
  autostart: {type: bool, read_only: true,
    description: "Start stepping once the loop is closed (a controller is connected); false: wait for ~/start (bool)"}
  publish_clock: {type: bool, read_only: true,
    description: "Publish the sim time on /clock; remap /clock per drive (bool)"}
  disturbance:
    step_force: {type: double, read_only: false,
      description: "Load force F_l on the carriage from step_time on; > 0 pushes it towards negative x; |F_l| at most 4 times what the full motor torque holds (N) (check: step_force_within_drive)"}
    step_time: {type: double, read_only: false,
      description: "Sim time at which the load force steps to step_force (s)", validation: {gt_eq<>: [0.0]}}
  fault:
    drop_measurement_fraction: {type: double, read_only: false,
      description: "Fault injection: fraction of samples whose measurement is not published (seeded; the plant steps on with the held command, in lockstep without waiting; at 1.0 it would never return to the executor) (-)",
      validation: {bounds<>: [0.0, 0.9]}}
    seed: {type: int, read_only: true,
      description: "Seed of the lost-measurement pattern, as scenario.measurement_drops (-)",
      validation: {bounds<>: [0, 2147483647]}}
