<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>afsmc_controller</name>
  <version>0.1.0</version>
  <description>FSMC-sgn, FSMC-sat and AFSMC axis controllers: the control-law core and the per-axis controller node.</description>
  <maintainer email="dev@xy-stage.invalid">xy-stage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>stage_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>

  <exec_depend>stage_contract</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
