<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cogol_bringup</name>
  <version>0.1.0</version>
  <description>cogol-ros bringup: the node stack (sim, feed, belief, policy, recorder) from one description, its launch file and the demo.</description>
  <maintainer email="cogol-ros@example.org">cogol-ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>sim_node</exec_depend>
  <exec_depend>policy_node</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
