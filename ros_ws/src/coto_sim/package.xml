<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_sim</name>
  <version>0.1.0</version>
  <description>CarFlagRun: the PyBullet racecar environment of CoTO-PPO (Gymnasium core with shadow simulation) and its ROS 2 node.</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>  <!-- its configuration dataclasses: options, loader, flags -->
  <depend>rclpy</depend>
  <exec_depend>coto_ros</exec_depend>  <!-- the shared main() of its node -->
  <depend>coto_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>tf2_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>rcl_interfaces</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pybullet and gymnasium have no rosdep keys on every distro; they come from pip (requirements.txt). -->
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
