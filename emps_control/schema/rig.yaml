# Parameter schema of the EMPS benchmark rig (config/rig.yaml, node name rig, read by
# emps_rig_replay) in generate_parameter_library's YAML shape; doc/parameters.md is generated
# from it. The rig's lqg.* parameters are the controller's of the same names (the controller
# schema's rules, checked by the LQG design) applied to the rig; they are not repeated here.
# "(check: name)" marks a relation to other parameters, checked in code by that named check.
rig:
  rig:
    mass: {type: double, read_only: true,
      description: "Moving mass M of the reference model gtau vir = M q'' + Fv q' + Fc sign(q') + offset (kg)", validation: {gt<>: [0.0]}}
    viscous: {type: double, read_only: true,
      description: "Viscous friction Fv (N s/m)", validation: {gt_eq<>: [0.0]}}
    coulomb_pos: {type: double, read_only: true,
      description: "Coulomb friction Fc for q' > 0 (N)", validation: {gt_eq<>: [0.0]}}
    coulomb_neg: {type: double, read_only: true,
      description: "Coulomb friction magnitude for q' < 0 (N)", validation: {gt_eq<>: [0.0]}}
    offset: {type: double, read_only: true,
      description: "Constant force offset; resists like a load force F_l = offset, < 0 pushes towards +q (N)"}
  drive:
    gain: {type: double, read_only: true,
      description: "gtau: motor force per drive voltage (N/V)", validation: {gt<>: [0.0]}}
    saturation: {type: double, read_only: true,
      description: "Drive voltage range +- on vir (V)", validation: {gt<>: [0.0]}}
    sample_period: {type: double, read_only: true,
      description: "Sample period of the rig's controller (s)", validation: {gt<>: [0.0]}}
    encoder_resolution: {type: double, read_only: true,
      description: "Load-side position quantum of the record (m)", validation: {gt<>: [0.0]}}
  controller:
    kp: {type: double, read_only: true,
      description: "Position gain of the rig's cascaded P/P controller (1/s)", validation: {gt<>: [0.0]}}
    kv: {type: double, read_only: true,
      description: "Velocity gain of the rig's cascaded P/P controller (V s/m)", validation: {gt<>: [0.0]}}
    delay_samples: {type: int, read_only: true,
      description: "Samples of delay on vir before the saturation; 0 = none (samples)", validation: {gt_eq<>: [0]}}
  simulator:
    motor_mass_fraction: {type: double, read_only: true,
      description: "Share of M put on the motor side of the coupling of the two-mass mapping (-)", validation: {gt<>: [0.0], lt<>: [1.0]}}
    coupling_resonance_hz: {type: double, read_only: true,
      description: "Coupling mode of the mapping, well above the Nyquist frequency so the rig stays rigid (Hz) (check: resonance_above_nyquist)",
      validation: {gt<>: [0.0]}}
    coupling_damping_ratio: {type: double, read_only: true,
      description: "Damping ratio of that mode (-)", validation: {gt<>: [0.0]}}
    current_loop_time_constant: {type: double, read_only: true,
      description: "Current-loop lag of the mapping: the force follows vir at once (s)", validation: {gt<>: [0.0]}}
    internal_steps: {type: int, read_only: true,
      description: "Exact-discretisation steps per sample (stick/slip search) (-)", validation: {gt_eq<>: [1]}}
  observer:
    force_noise: {type: double, read_only: true,
      description: "Input (force) noise per sample of the rigid observer's Kalman design (N)", validation: {gt<>: [0.0]}}
    disturbance_noise: {type: double, read_only: true,
      description: "Rate of the integrator disturbance of the rigid observer (N/s)", validation: {gt<>: [0.0]}}
    encoder_noise: {type: double, read_only: true,
      description: "Position measurement noise of the rigid observer (m)", validation: {gt<>: [0.0]}}
    input_delay_samples: {type: int, read_only: true,
      description: "Extra delay of the force before it acts in the observer (samples)", validation: {gt_eq<>: [0]}}
    phase_min_velocity: {type: double, read_only: true,
      description: "|q'_ref| above this in a constant-velocity phase (m/s)", validation: {gt<>: [0.0]}}
    phase_max_acceleration: {type: double, read_only: true,
      description: "|q''_ref| below this in a constant-velocity phase (m/s^2)", validation: {gt<>: [0.0]}}
    phase_settle: {type: double, read_only: true,
      description: "Skipped after a phase starts while the rig's loop settles (s)", validation: {gt_eq<>: [0.0]}}
    phase_end_margin: {type: double, read_only: true,
      description: "Skipped before a phase ends (s)", validation: {gt_eq<>: [0.0]}}
