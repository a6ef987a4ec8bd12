<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ballplate_record</name>
  <version>0.1.0</version>
  <description>Recording every run to MCAP (ros2msg schemas, cdr, rosbag2 metadata), replay, and offline analysis of recorded runs.</description>
  <maintainer email="dev@ballplate.invalid">ballplate developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ballplate_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>std_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
