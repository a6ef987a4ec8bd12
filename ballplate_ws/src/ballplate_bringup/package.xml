<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ballplate_bringup</name>
  <version>0.1.0</version>
  <description>What composes the other packages: the graph descriptions, the headless experiment runner, the viewer (the Foxglove bridge of sim.sh --view), the emulated plant (XM430 emulator coupled to the simulated plate), the sweep tool (studies on Dask), and the tests of the tracker on rendered frames.</description>
  <maintainer email="dev@ballplate.invalid">ballplate developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ballplate_common</exec_depend>
  <exec_depend>ballplate_control</exec_depend>
  <exec_depend>ballplate_driver</exec_depend>
  <exec_depend>ballplate_record</exec_depend>
  <exec_depend>ballplate_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <exec_depend>python3-distributed-pip</exec_depend>
  <exec_depend>python3-pyarrow-pip</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>ballplate_vision</test_depend>
  <test_depend>python3-opencv</test_depend>
  <test_depend>diagnostic_msgs</test_depend>
  <test_depend>sensor_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
