"""The ROS 2 plumbing every coto node shares (the cores of the other packages never import it).

* :mod:`coto_ros.node_main` - one ``main()`` for a node: init (a bad params file is one line, exit 2), build,
  refuse unknown parameter names, spin until shut down, exit cleanly.
* :mod:`coto_ros.background_node` - a node spinning in a thread of its own, in its own context: the other
  side of the graph's topics and services for tests, benchmarks and notebooks.
"""
