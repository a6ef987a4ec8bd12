<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ballplate_sim</name>
  <version>0.1.0</version>
  <description>Nonlinear ball-on-plate plant (paper eq. 16, derived with sympy), non-ideal effects, integrator, virtual camera and the simulator node.</description>
  <maintainer email="dev@ballplate.invalid">ballplate developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ballplate_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-sympy</exec_depend>
  <exec_depend>python3-numba-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
