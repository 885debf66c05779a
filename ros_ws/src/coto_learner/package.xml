<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_learner</name>
  <version>0.1.0</version>
  <description>PPO with Beta-distributed actions and behavioural cloning (torch core), the pure-PPO trainer on CarFlagRun, and the actor/learner ROS 2 node of CoTO-PPO.</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>coto_config</exec_depend>  <!-- its configuration dataclasses: options, loader, flags -->
  <depend>rclpy</depend>
  <exec_depend>coto_ros</exec_depend>  <!-- the shared main() of its node -->
  <depend>coto_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <!-- The trainer and the evaluation glue run on CarFlagRun; the core does not need it. -->
  <exec_depend>coto_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- torch (pinned 2.13.0, CPU), gymnasium and tensorboard come from pip (requirements.txt). -->
  <exec_depend>python3-torch-pip</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-tensorboard-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
