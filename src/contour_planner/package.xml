<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>contour_planner</name>
  <version>0.1.0</version>
  <description>The Table 1 reference contours with their feed profile, and the planner node that streams them.</description>
  <maintainer email="dev@xy-stage.invalid">xy-stage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <!-- ruckig (the approach's jerk-limited profile): the PyPI wheel, pinned in requirements.txt -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>stage_interfaces</exec_depend>

  <exec_depend>stage_contract</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
