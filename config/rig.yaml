# The EMPS identification benchmark rig (ROS 2 parameter file, node rig), read by
# emps_rig_replay (emps_control/rig.py): the values. What each parameter means, its unit and its
# rules are in the schema (emps_control/schema/rig.yaml, doc/parameters.md); the comments here
# give the sources. A real rigid ball-screw drive, everything on the load side in m, kg, N.
# Sources: /work/shared/data/emps_benchmark/README.md and params.json (Janot, Gautier, Brunot
# 2019, "Data Set and Reference Models of EMPS"). Parameter files written by `emps_identify
# --write-params --units load` (keys rig.* under plant_sim, the break-away levels under
# controller) override the rig.* values with `--params FILE`.
/**/rig:
  ros__parameters:
    rig:
      mass: 95.1089               # [params.json published_IDIM_LS_symmetric.M_kg]
      viscous: 203.5034           # [params.json .Fv_Ns_per_m]
      coulomb_pos: 20.3935        # [params.json .Fc_N, symmetric model]
      coulomb_neg: 20.3935        # [same value: symmetric model]
      offset: -3.1648             # [params.json .offset_N]
    drive:
      gain: 35.15065188248547     # [params.json stored_in_mat.gtau_N_per_V]
      saturation: 10.0            # [params.json controller_structure.saturation_V]
      sample_period: 0.001        # dSPACE at 1 kHz [params.json controller_structure.dt_s]
      encoder_resolution: 5.0e-8  # 0.05 um, the position quantum of DATA_EMPS [README]
    controller:                   # the rig's own cascaded P/P controller [README, params.json]
      kp: 160.18                  # [params.json stored_in_mat.kp_per_s]
      kv: 243.45                  # [params.json stored_in_mat.kv_V_per_m_per_s]
      delay_samples: 1            # as the benchmark's simulation [params.json
                                  # one_sample_delay_before_saturation]
    simulator:                    # mapping of the rigid rig onto our two-mass PlantSimulator
      motor_mass_fraction: 0.01
      coupling_resonance_hz: 5000.0  # 10x the 500 Hz Nyquist: rigid below it
      coupling_damping_ratio: 0.7    # the mode decays within 0.05 ms
      current_loop_time_constant: 1.0e-5  # the force follows vir at once
      internal_steps: 10
    observer:
      force_noise: 1.0
      disturbance_noise: 300.0    # integrator disturbance mode at ~47 Hz
      encoder_noise: 1.443e-8     # quantisation 0.05 um / sqrt(12)
      input_delay_samples: 0      # the IDIM fit of DATA_EMPS is best with no extra delay (lag
                                  # scan, see rig.py)
      phase_min_velocity: 0.01
      phase_max_acceleration: 1.0e-3
      phase_settle: 0.1
      phase_end_margin: 0.01
    lqg:                          # our LQG controller on the simulated rig (emps_rig_replay --lqg)
      disturbance_bandwidth_scale: 1.0
      design_delay: 0.0           # the rig simulator applies our command over the sample
      lqr:                        # Bryson's rule on load-side quantities (rad = m at i = 1 m/rad)
        position_tolerance: 1.0e-4     # ~25 Hz position loop, near the rig's own 20 Hz
        twist_tolerance: 1.0e-3        # m, coupling twist of the stiff mapping
        motor_velocity_tolerance: 1.0  # m/s
        screw_velocity_tolerance: 1.0  # m/s
        torque_tolerance: 300.0        # N, motor force
        control_tolerance: 10.0        # V, the drive range
      lqe:
        motor_torque_noise: 0.5        # N, force ripple
        load_torque_noise: 0.5         # N, unmodelled load force
        disturbance_noise: 300.0       # N/s, rate of the friction disturbance
        tacho_noise: 1000.0            # m/s: the rig has no tacho; this makes the design ignore
                                       # it (and the replay feeds the observer's own prediction)
        encoder_noise: 1.443e-8        # m, 0.05 um / sqrt(12)
      friction_model:             # break-away levels: the rig's Coulomb levels (or --params')
        deadband_counts: 0
        adaptation_window: 0.02        # m/s
        adaptation_time_constant: 0.005  # s
        enable: true
        adapt: false
