"""The whole coto graph, as nav2_bringup holds nav2's.

* :mod:`coto_bringup.graph` - a graph configuration (``config/graph*.yaml``: one ``graph:`` section and a ROS 2
  params block per node type) and the plan that turns it into ``ros2 run`` processes (``scripts/launch_graph.sh``
  starts them; ``launch/graph.launch.py`` does the same with ``ros2 launch`` on a full ROS 2 install).
* :mod:`coto_bringup.check` - a lock-step graph's episodes beside the in-process evaluation of the same seeds and
  configuration, with every degraded step that made them differ (``make demo`` prints it).

Configurations: ``graph.yaml`` (the main job: the controller that is best on the test set), ``graph-paper.yaml``
(the paper's configuration, for Table 1 and its checks), ``graph-train.yaml`` (CoTO-PPO trained in the graph),
``docker.yaml`` (the containers of docker/compose.yaml).
"""
