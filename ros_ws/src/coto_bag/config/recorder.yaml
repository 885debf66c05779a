# Parameters of the coto_bag recorder (every one is also a -p override on the command line):
#   ros2 run coto_bag recorder --ros-args --params-file $(ros2 pkg prefix coto_bag)/share/coto_bag/config/recorder.yaml
# The defaults below are the node's own; see `coto_bag/recorder_node.py` for what each one does.
/**:
  ros__parameters:
    output: ''                      # .mcap file, or a rosbag2 bag directory ('' = rosbag2_<date>-<time>/)
    include_regex: '.*'             # record topics whose full name matches
    exclude_regex: ''               # ... except these
    include_hidden_topics: false
    topic_polling_interval: 0.1     # [s] new topics are subscribed within this time
    qos_depth: 100                  # keep-last depth of each subscription
    chunk_size: 262144              # [bytes]
    compression: none               # none | lz4 | zstd
    flush_interval: 1.0             # [s] a SIGKILL loses at most this much
    fsync: false
    counts_file: ''                 # JSON with the message counts per topic, written at the end
