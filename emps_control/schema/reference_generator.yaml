# Parameter schema of the reference_generator node (generate_parameter_library's YAML shape).
# The values are in config/reference.yaml; doc/parameters.md is generated from this file.
# "(check: name)" marks a relation to other parameters, checked in code by that named check.
reference_generator:
  profile: {type: string, read_only: false,
    description: "Reference profile; the reversal is the harder test (-)",
    validation: {one_of<>: [[unidirectional, reversal, standstill]]}}
  distance: {type: double, read_only: false,
    description: "Travel; for reversal the forward travel up to the velocity sign change; at least what accelerating to peak_velocity and stopping or reversing takes (m) (check: distance_reaches_peak_velocity)",
    validation: {gt<>: [0.0], lt_eq<>: [10.0]}}
  peak_velocity: {type: double, read_only: false,
    description: "Cruise speed of the carriage (m/s)", validation: {gt<>: [0.0], lt_eq<>: [10.0]}}
  peak_acceleration: {type: double, read_only: false,
    description: "Acceleration plateau, at most what the drive of config/plant.yaml reaches (m/s^2) (check: acceleration_within_drive)",
    validation: {gt<>: [0.0]}}
  jerk: {type: double, read_only: false,
    description: "Jerk bound (m/s^3)", validation: {gt<>: [0.0], lt_eq<>: [1.0e+6]}}
  dwell_before: {type: double, read_only: false,
    description: "Rest before the motion (s)", validation: {bounds<>: [0.0, 3600.0]}}
  dwell_after: {type: double, read_only: false,
    description: "Rest after the motion (s)", validation: {bounds<>: [0.0, 3600.0]}}
  sample_period: {type: double, read_only: true,
    description: "Control period: the reference's second point is this much later, the published jerk is the mean over it, and the sample index is stamp / sample_period (s)",
    validation: {bounds<>: [1.0e-6, 1.0]}}
  standstill_duration: {type: double, read_only: false,
    description: "Length of the standstill profile (s)", validation: {gt<>: [0.0], lt_eq<>: [3600.0]}}
  autostart: {type: bool, read_only: false,
    description: "Start the profile at the first measurement (and again after a plant reset); false: wait for ~/start (bool)"}
