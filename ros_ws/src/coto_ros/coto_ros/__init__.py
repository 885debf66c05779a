"""The ROS 2 plumbing every coto node shares (the cores of the other packages never import it, but for its pure
module :mod:`coto_ros.processes`, the argv and process of a node). The configuration dataclasses it declares as
ROS parameters are stated with :mod:`coto_config`.

* :mod:`coto_ros.processes` - pure Python: the ``ros2 run`` argv of a node (namespace, remaps, params file,
  ``-p`` values) and ``NodeProcess`` (start, interrupt then SIGKILL, kill, log, restart) for the graph's plan,
  the tests and the benchmarks.
* :mod:`coto_ros.parameters` - ``declare_config(node, ConfigClass)``: every field a ROS parameter with its
  full descriptor, the configuration built from them, and run-time changes applied or refused.

* :mod:`coto_ros.publishing` - ``reaches_anyone(publisher)``: whether a message published now would reach
  anyone (a latched topic always, a volatile one only while subscribed); what nobody would get is not built.
* :mod:`coto_ros.node_main` - one ``main()`` for every node: init (a bad params file is one line, exit 2), build,
  refuse unknown parameter names, spin until shut down, exit cleanly; for the recorder and the replay, signals
  that only set a stop flag, their own loop and an error that still lets them finish (one line, exit 1).
* :mod:`coto_ros.background_node` - a node spinning in a thread of its own, in its own context: the other
  side of the graph's topics and services for tests, benchmarks and notebooks.
"""
