<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_bag</name>
  <version>0.1.0</version>
  <description>Records every topic of the coto graph to MCAP exactly as rosbag2's MCAP storage plugin writes it, replays logs with their original timing, and turns a log into numbers and plots (a pure core without rclpy, plus the recorder and replay nodes).</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>  <!-- its configuration dataclasses: options, loader, flags -->
  <depend>rclpy</depend>
  <depend>coto_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <!-- Message definitions are read from share/<pkg>/msg of the AMENT_PREFIX_PATH prefixes, as rosbag2 does. -->
  <exec_depend>coto_ros</exec_depend>      <!-- the shared main() of its live_view node -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>coto_arbiter</exec_depend>  <!-- its pure arbitration rule, to check recorded decisions -->
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The MCAP libraries have no rosdep keys on every distro; they come from pip (requirements.lock). -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
