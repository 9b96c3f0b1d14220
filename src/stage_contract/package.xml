<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>stage_contract</name>
  <version>0.1.0</version>
  <description>The xy-stage contract in code: the topic table (name, type, QoS as plain data), stamps, parameter schemas, QoS profiles and the numba kernel cache.</description>
  <maintainer email="dev@xy-stage.invalid">xy-stage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>stage_interfaces</exec_depend>

  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
