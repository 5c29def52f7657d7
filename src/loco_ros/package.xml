<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>loco_ros</name>
  <version>0.1.0</version>
  <description>ROS-side code shared by the locomotive wheel-slip nodes: node helpers, QoS profiles, the intra-process bus, the recorder and the component container.</description>
  <maintainer email="maintainers@loco-slip.dev">loco-slip maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>loco_msgs</exec_depend>
  <exec_depend>loco_core</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
