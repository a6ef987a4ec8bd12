<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ballplate_driver</name>
  <version>0.1.0</version>
  <description>Dynamixel XM430-W210-T current-mode driver with an emulated Protocol 2.0 motor bus for tests.</description>
  <maintainer email="dev@ballplate.invalid">ballplate developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ballplate_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>dynamixel_sdk</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
