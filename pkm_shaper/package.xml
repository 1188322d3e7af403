<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pkm_shaper</name>
  <version>0.1.0</version>
  <description>Modal analysis, input-shaper design, shaping filter and reference planning for the planar five-bar, and the shaper node.</description>
  <maintainer email="pkm-maintainers@example.com">PKM maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pkm_msgs_py</exec_depend>
  <exec_depend>pkm_controller</exec_depend>
  <exec_depend>pkm_plant</exec_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
