<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_arbiter</name>
  <version>0.1.0</version>
  <description>CoTO-PPO (Algorithm 1): per control step, the policy's and the trajectory optimizer's actions are shadow-simulated and the better one executed. Pure core with the in-process trainer, and the arbiter node.</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>  <!-- its configuration dataclasses: options, loader, flags -->
  <depend>rclpy</depend>
  <exec_depend>coto_ros</exec_depend>  <!-- the shared main() of its node -->
  <depend>coto_interfaces</depend>
  <depend>coto_sim</depend>
  <depend>visualization_msgs</depend>
  <depend>coto_planner</depend>
  <depend>coto_learner</depend>
  <depend>std_msgs</depend>
  <depend>nav_msgs</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
