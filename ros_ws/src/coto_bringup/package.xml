<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_bringup</name>
  <version>0.1.0</version>
  <description>The whole coto graph: its configurations (the main job, the paper's, training in the graph, the containers'), the launch plan that turns one into processes, a launch file for a full ROS 2 install, and the check of a graph's episodes against the in-process ones.</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>
  <exec_depend>coto_ros</exec_depend>      <!-- a node's ros2 run argv (coto_ros.processes) -->
  <exec_depend>coto_sim</exec_depend>
  <exec_depend>coto_planner</exec_depend>
  <exec_depend>coto_learner</exec_depend>
  <exec_depend>coto_arbiter</exec_depend>
  <exec_depend>coto_bag</exec_depend>
  <exec_depend>launch</exec_depend>        <!-- launch/graph.launch.py, on a full ROS 2 install -->
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
