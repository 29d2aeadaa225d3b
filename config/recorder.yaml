# MCAP recorder (ROS 2 parameter file, node recorder). Writes a rosbag2-layout bag (MCAP +
# metadata.yaml) that `ros2 bag play` and rosbags read.
/**/recorder:
  ros__parameters:
    # Topics to record. Relative names resolve in the node's namespace and remaps apply; each
    # topic's type is discovered from its publishers.
    topics: [measurement, command, reference, ground_truth, controller_state, plant_state, /clock]
    output_dir: ""              # bag directory to create (must not exist);
                                # "" = bags/<YYYY_MM_DD-HH_MM_SS> in the working directory
    discovery_timeout: 5.0      # s to wait for all topics' publishers before warning about the
                                # missing ones (a topic that appears later is still recorded)
    queue_depth: 1000           # keep-last depth of a best-effort subscription (a reliable one
                                # keeps all: it drops nothing it has not handed over)
    drain_quiet: 3.5            # s: on stop, a topic whose publisher is idle has delivered all it
                                # sent once quiet this long (> Fast DDS' 3 s heartbeat: repairs)
    drain_timeout: 8.0          # s: on stop, give up waiting for the topics after this long and
                                # report the ones not drained
    chunk_size: 262144          # bytes per MCAP chunk; a crash loses at most the chunk in progress
    flush_period: 1.0           # s (steady time): also close the chunk in progress this often,
                                # so a crash loses at most this much; 0 disables
    progress_period: 5.0        # s (steady time) between message-count log lines; 0 disables
    exit_on_stop: true          # exit (code 0) shortly after ~/stop has finalised the bag
