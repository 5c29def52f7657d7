<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>loco_pcc_bridge</name>
  <version>0.1.0</version>
  <description>PCC bridge: TRDP-format process-data telegrams over UDP between the locomotive's power converter cubicle and the ROS 2 graph.</description>
  <maintainer email="maintainers@loco-slip.dev">loco-slip maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>loco_core</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
