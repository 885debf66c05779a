<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coto_config</name>
  <version>0.1.0</version>
  <description>The one configuration path of coto, pure Python: typed dataclass options (description, unit, range), loaded from YAML and key=value overrides, and the command-line flags derived from them. Every other coto package may import it; it imports none of them and no ROS.</description>
  <maintainer email="coto@example.com">coto developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
