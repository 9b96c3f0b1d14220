<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xy_stage_sim</name>
  <version>0.1.0</version>
  <description>Plant core of a two-axis PMSM-driven X-Y stage (Eq. 1-6, stick-slip friction) and the stage node.</description>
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

  <exec_depend>stage_contract</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
