<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_planner</name>
  <version>0.1.0</version>
  <description>CoTO-PPO trajectory optimizer: a CasADi kinematic-bicycle direct-collocation planner (built once, warm-started), the TO-only CarFlagRun controller, and the ROS 2 plan service node.</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>  <!-- its configuration dataclasses: options, loader, flags -->
  <depend>rclpy</depend>
  <exec_depend>coto_ros</exec_depend>  <!-- the shared main() of its node -->
  <depend>coto_interfaces</depend>
  <depend>coto_sim</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>rcl_interfaces</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- CasADi (with its IPOPT and fatrop plugins) has no rosdep key on every distro; it comes from pip (requirements.txt). -->
  <exec_depend>python3-casadi-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
