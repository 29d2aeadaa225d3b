# Reference profile generator (ROS 2 parameter file, node reference_generator).
# Defaults for the carriage reference y_r = (position, velocity, acceleration) of the paper's
# figs. 4 (unidirectional) and 5 (reversal), and the rest reference of the disturbance test.
# SI units. Sizing: ball screw lead 4 mm (i = 6.366e-4 m/rad), ~5.7e-5 kg m^2 at the motor,
# 0.1575 N m peak motor torque, friction up to ~0.047 N m, so the drive can accelerate the
# carriage by about (0.1575 - 0.047) / 5.7e-5 * 6.366e-4 = 1.23 m/s^2; the profiles use most
# of that ("make full use of the servo amplifier ranges", paper section 3) with some margin.
/**/reference_generator:
  ros__parameters:
    # unidirectional | reversal | standstill; the reversal is the harder test [paper fig. 5]
    profile: reversal
    # m, travel; for reversal the forward travel up to the velocity sign change. Must be > 0
    # and at least what accelerating to peak_velocity and stopping/reversing takes (2.75 mm).
    distance: 0.01
    peak_velocity: 0.05         # m/s, cruise speed (78.5 rad/s at the motor)
    peak_acceleration: 1.0      # m/s^2, acceleration plateau: ~80 % of the drive's 1.23 m/s^2
    jerk: 200.0                 # m/s^3, bounded jerk spares the ~100 Hz resonance; 5 ms phases
    dwell_before: 0.05          # s, rest before the motion so the loop starts settled
    dwell_after: 0.7            # s, rest after the motion; its last 300 ms give the residual
    sample_period: 0.001        # s, control period; published jerk is the mean over one period
    standstill_duration: 0.5    # s, length of the standstill profile (disturbance-step test)
    autostart: true             # start the profile at the first measurement (and again after
                                # a plant reset); false: wait for ~/start
