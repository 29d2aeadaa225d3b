# Parameter schema of the recorder node (generate_parameter_library's YAML shape). The values
# are in config/recorder.yaml; doc/parameters.md is generated from this file.
recorder:
  topics: {type: string_array, read_only: true,
    description: "Topics to record. Relative names resolve in the node's namespace and remaps apply; each type is discovered from the topic's publishers (-)",
    validation: {not_empty<>: []}}
  output_dir: {type: string, read_only: false,
    description: "Bag directory to create; must not exist. Empty: bags/<YYYY_MM_DD-HH_MM_SS> in the working directory. Changeable: ~/next_bag records into it (path)"}
  discovery_timeout: {type: double, read_only: true,
    description: "Time to wait for the publishers of all topics before warning about the missing ones; a topic whose publisher appears later is still recorded (s)",
    validation: {bounds<>: [0.0, 3600.0]}}
  queue_depth: {type: int, read_only: true,
    description: "Keep-last depth of a best-effort subscription; a reliable one keeps all (messages)",
    validation: {bounds<>: [1, 100000]}}
  drain_quiet: {type: double, read_only: true,
    description: "On stop: a topic with no new message for this long has delivered all its publishers sent (s)",
    validation: {bounds<>: [0.01, 60.0]}}
  drain_timeout: {type: double, read_only: true,
    description: "On stop: give up waiting for the topics after this long and report the ones not drained (s)",
    validation: {bounds<>: [0.0, 600.0]}}
  chunk_size: {type: int, read_only: true,
    description: "MCAP chunk size; a chunk goes to disk when full, so a crash loses at most the chunk in progress (bytes)",
    validation: {bounds<>: [1024, 67108864]}}
  flush_period: {type: double, read_only: true,
    description: "Also close the chunk in progress at least this often (steady time), so a crash loses at most this much; 0 disables (s)",
    validation: {bounds<>: [0.0, 3600.0]}}
  progress_period: {type: double, read_only: true,
    description: "Log the message counts this often (steady time); 0 disables (s)",
    validation: {bounds<>: [0.0, 3600.0]}}
  exit_on_stop: {type: bool, read_only: false,
    description: "Exit (code 0) shortly after ~/stop has finalised the bag (bool)"}
