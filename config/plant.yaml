# EMPS plant parameters (ROS 2 parameter file, node plant_sim).
# The one source of truth for the simulated drive: read by the plant_sim node, the controller
# (as its design model, see controller.yaml `design_model_file`), emps_plant_report and
# emps_evaluate. All quantities in SI units; torques are on the screw/motor shaft (N m),
# angles in rad. Figures the paper gives are marked [paper]; the others are chosen to be
# plausible for a small DC servo with a preloaded 4 mm ball screw and consistent with them.
/**/plant_sim:
  ros__parameters:
    sample_period: 0.001          # s, controller/plant sample period [paper: digital LQG at 1 kHz class]
    internal_step: 0.0001         # s, exact-discretisation step inside a sample; must divide sample_period
    seed: 0                       # seed of the tacho noise generator (deterministic runs)
    amplifier:
      gain: 0.01575               # N m/V, motor torque per servo voltage: 0.1575 N m at 10 V [paper]
      saturation: 10.0            # V, servo amplifier input range +-10 V [paper]
      current_loop_time_constant: 0.0005  # s, first-order lag of the current loop (~320 Hz bandwidth)
      command_delay: 0.001        # s from a sample instant until the command computed from it
                                  # acts (0 ... sample_period, whole internal steps). One full
                                  # sample: a digital drive that writes its output at the next
                                  # tick, which is also what gives a ROS loop a whole sample
                                  # to answer.
    motor:
      inertia: 3.0e-5             # kg m^2, DC motor rotor with tachometer (typical 150 W servo motor)
    coupling:
      stiffness: 5.6              # N m/rad, elastomer coupling; gives the ~100 Hz resonance [paper]
      damping: 9.0e-4             # N m s/rad, about 5 % modal damping of that resonance
    screw:
      inertia: 2.5e-5             # kg m^2, 16 mm steel ball screw of ~0.5 m
      lead: 0.004                 # m/rev, i = lead / (2 pi) = 0.637 mm/rad
    carriage:
      mass: 5.0                   # kg, carriage with load (adds m i^2 = 2.0e-6 kg m^2)
    friction:                     # load-side (screw) friction, dominant Coulomb + viscous [paper fig. 2]
      coulomb_pos: 0.036          # N m, Coulomb level for positive velocity (magnitude)
      coulomb_neg: 0.038          # N m, Coulomb level for negative velocity (magnitude)
      breakaway_pos: 0.043        # N m, static (break-away) torque in positive direction, >= coulomb_pos
      breakaway_neg: 0.046        # N m, static torque in negative direction: ~30 % of 0.1575 N m [paper]
      viscous: 8.0e-5             # N m s/rad, 6.3 mN m at 0.05 m/s carriage speed
      stribeck_velocity: 0.0      # rad/s, Stribeck decay velocity; 0 disables the Stribeck curve
    friction_wheel:               # extra load-side friction the rig's friction wheel adds [paper]
      engaged: false
      coulomb: 0.010              # N m added to both Coulomb levels
      breakaway: 0.012            # N m added to both break-away torques
      viscous: 2.0e-5             # N m s/rad added to the viscous coefficient
    tacho:
      gain: 0.0191                # V s/rad, DC tachometer, 2 V per 1000 rpm; its voltage is
                                  # converted back to rad/s with this gain at the plant interface
      noise_std: 0.004            # V, white noise of the tacho voltage: 4 mV RMS, commutator
                                  # ripple and pick-up of a small DC tacho sampled at 1 kHz
                                  # (0.21 rad/s = 2 rpm at the motor); 0 = ideal sensor
      offset: 0.0                 # V, constant tacho offset voltage
      adc_bits: 16                # bits of the drive's tacho converter (0 = not quantised)
      adc_range: 10.0             # V, its input range +-: one step is 0.305 mV = 0.016 rad/s
    encoder:
      resolution: 1.25e-6         # m per count at the carriage [paper]
    # -- the node: timing, watchdog, start, injected load and faults (not physics: the
    #    offline tools read the drive's parameters above and ignore these) --
    timing_mode: lockstep         # lockstep: step when the published sample's command arrives;
                                  # realtime: step on a wall-clock timer at sample_period
    lockstep_timeout: 1.0         # s of wall time to wait for a command in lockstep; then the
                                  # last command is held and a miss counted
    command_timeout: 0.005        # s without a valid command, then the watchdog commands 0 V
                                  # (zero torque): wall time in realtime, missed samples' sim
                                  # time in lockstep
    stall_timeout: 5.0            # s of wall time, realtime: a main loop stalled this long (e.g.
                                  # blocked in the middleware) ends the process (exit 1, stacks
                                  # logged): no plant, no torque; 0 disables
    autoactivate: true            # configure and activate at start (lifecycle node); false:
                                  # unconfigured until `ros2 lifecycle set`
    autostart: true               # when active, start stepping once a controller is connected; false: ~/start
    publish_clock: true           # publish the sim time on /clock (remap /clock per drive)
    disturbance:                  # load force on the carriage, for the disturbance-step test
      step_force: 0.0             # N, F_l from step_time on; > 0 pushes towards negative x
      step_time: 0.0              # s of sim time
    fault:                        # fault injection, for the reliability tests
      drop_measurement_fraction: 0.0  # fraction of samples whose measurement is not published
      seed: 0                     # seed of that pattern
