<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xy_stage_drive</name>
  <version>0.1.0</version>
  <description>Drives behind the stage contract: the UDP drive protocol, a drive emulator, the bridge node to a real drive, the conformance suite and a fault-injecting proxy.</description>
  <maintainer email="dev@xy-stage.invalid">xy-stage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>stage_interfaces</exec_depend>
  <exec_depend>stage_contract</exec_depend>
  <exec_depend>xy_stage_sim</exec_depend>
  <exec_depend>xy_stage_analysis</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
