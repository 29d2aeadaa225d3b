# Reference profile generator (ROS 2 parameter file, node reference_generator): the values.
# What each parameter means, its unit and its rules are in the schema
# (emps_control/schema/reference_generator.yaml, doc/parameters.md); the comments here say why.
# Defaults for the carriage reference of the paper's figs. 4 (unidirectional) and 5
# (reversal), and the rest reference of the disturbance test. Sizing: ball screw lead 4 mm
# (i = 6.366e-4 m/rad), ~5.7e-5 kg m^2 at the motor, 0.1575 N m peak motor torque, friction up
# to ~0.047 N m, so the drive can accelerate the carriage by about
# (0.1575 - 0.047) / 5.7e-5 * 6.366e-4 = 1.23 m/s^2; the profiles use most of that ("make
# full use of the servo amplifier ranges", paper section 3) with some margin.
/**/reference_generator:
  ros__parameters:
    profile: reversal           # the harder test [paper fig. 5]
    distance: 0.01              # well over the 2.75 mm accelerating and reversing take
    peak_velocity: 0.05         # 78.5 rad/s at the motor
    peak_acceleration: 1.0      # ~80 % of the drive's 1.23 m/s^2
    jerk: 200.0                 # bounded jerk spares the ~100 Hz resonance; 5 ms phases
    dwell_before: 0.05          # the loop starts settled
    dwell_after: 0.7            # its last 300 ms give the residual
    sample_period: 0.001        # the control period
    standstill_duration: 0.5
    autostart: true
