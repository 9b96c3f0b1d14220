<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xy_stage_analysis</name>
  <version>0.1.0</version>
  <description>Analysis without ROS: presets, the batch engine, metrics, bags, runs, resimulation, reports, sweeps and Rerun recordings of the xy-stage.</description>
  <maintainer email="dev@xy-stage.invalid">xy-stage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>stage_contract</exec_depend>
  <exec_depend>xy_stage_sim</exec_depend>
  <exec_depend>afsmc_controller</exec_depend>
  <exec_depend>contour_planner</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
