# MCAP recorder (ROS 2 parameter file, node recorder): the values. What each parameter means,
# its unit and its rules are in the schema (emps_control/schema/recorder.yaml,
# doc/parameters.md). Writes a rosbag2-layout bag (MCAP + metadata.yaml) that `ros2 bag play`
# and rosbags read.
/**/recorder:
  ros__parameters:
    topics: [measurement, command, reference, ground_truth, controller_state, plant_state, /clock]
    output_dir: ""
    discovery_timeout: 5.0
    queue_depth: 1000
    drain_quiet: 3.5            # > Fast DDS' 3 s heartbeat: repairs still arrive
    drain_timeout: 8.0
    chunk_size: 262144
    flush_period: 1.0
    progress_period: 5.0
    exit_on_stop: true
