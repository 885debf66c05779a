<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_cli</name>
  <version>0.1.0</version>
  <description>The `coto` command line: train, evaluate and report on CoTO-PPO, in process (no middleware).</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>  <!-- its configuration dataclasses: options, loader, flags -->
  <exec_depend>coto_sim</exec_depend>
  <exec_depend>coto_planner</exec_depend>
  <exec_depend>coto_learner</exec_depend>
  <exec_depend>coto_bag</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
