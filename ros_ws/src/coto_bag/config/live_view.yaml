# Parameters of the coto_bag `live_view` node (Foxglove WebSocket server), with their defaults:
#   ros2 run coto_bag live_view --ros-args --params-file <this file>
# then in Foxglove: Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765
/**:
  ros__parameters:
    # address the WebSocket server binds to (127.0.0.1: this machine only)
    host: 127.0.0.1
    # TCP port of the WebSocket server (0: any free port, logged at start)
    port: 8765
    # serve the topics whose full name matches this regular expression
    include_regex: '.*'
    # and not this one (empty: exclude nothing)
    exclude_regex: '^/rosout$|^/parameter_events$'
    # how often to look for new topics [s]
    topic_polling_interval_s: 1.0
    # depth of each subscription queue
    qos_depth: 10
