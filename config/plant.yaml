# EMPS plant parameters (ROS 2 parameter file, node plant_sim): the values. What each parameter
# means, its unit and its rules are in the schema (emps_plant_sim/schema/plant_sim.yaml,
# doc/parameters.md); the comments here say why a value was chosen.
# The one source of truth for the simulated drive: read by the plant_sim node, the controller
# (as its design model, see controller.yaml `design_model_file`), emps_plant_report and
# emps_evaluate. Figures the paper gives are marked [paper]; the others are chosen to be
# plausible for a small DC servo with a preloaded 4 mm ball screw and consistent with them.
/**/plant_sim:
  ros__parameters:
    sample_period: 0.001          # [paper: digital LQG at 1 kHz class]
    internal_step: 0.0001         # ten exact-discretisation steps per sample
    seed: 0                       # deterministic runs
    amplifier:
      gain: 0.01575               # 0.1575 N m at 10 V [paper]
      saturation: 10.0            # +-10 V [paper]
      current_loop_time_constant: 0.0005  # ~320 Hz current-loop bandwidth
      command_delay: 0.001        # one full sample: a digital drive that writes its output at
                                  # the next tick, which is also what gives a ROS loop a whole
                                  # sample to answer
    motor:
      inertia: 3.0e-5             # typical 150 W servo motor with tachometer
    coupling:
      stiffness: 5.6              # elastomer coupling; gives the ~100 Hz resonance [paper]
      damping: 9.0e-4             # about 5 % modal damping of that resonance
    screw:
      inertia: 2.5e-5             # 16 mm steel ball screw of ~0.5 m
      lead: 0.004                 # i = 0.637 mm/rad
    carriage:
      mass: 5.0                   # carriage with load (adds m i^2 = 2.0e-6 kg m^2)
    friction:                     # dominant Coulomb + viscous [paper fig. 2]
      coulomb_pos: 0.036
      coulomb_neg: 0.038
      breakaway_pos: 0.043
      breakaway_neg: 0.046        # ~30 % of 0.1575 N m [paper]
      viscous: 8.0e-5             # 6.3 mN m at 0.05 m/s carriage speed
      stribeck_velocity: 0.0      # no Stribeck curve
    friction_wheel:               # the rig's friction wheel [paper]
      engaged: false
      coulomb: 0.010
      breakaway: 0.012
      viscous: 2.0e-5
    tacho:
      gain: 0.0191                # DC tachometer, 2 V per 1000 rpm
      noise_std: 0.004            # 4 mV RMS: commutator ripple and pick-up of a small DC tacho
                                  # sampled at 1 kHz (0.21 rad/s = 2 rpm at the motor)
      offset: 0.0
      adc_bits: 16                # one step is 0.305 mV = 0.016 rad/s
      adc_range: 10.0
    encoder:
      resolution: 1.25e-6         # [paper]
    # -- the node: timing, watchdog, start, injected load and faults (not physics: the
    #    offline tools read the drive's parameters above and ignore these) --
    timing_mode: lockstep
    lockstep_timeout: 1.0
    command_timeout: 0.005        # five samples
    stall_timeout: 5.0
    autoactivate: true
    autostart: true
    publish_clock: true
    disturbance:                  # for the disturbance-step test
      step_force: 0.0
      step_time: 0.0
    fault:                        # for the reliability tests
      drop_measurement_fraction: 0.0
      seed: 0
