<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>agile_nav</name>
  <version>0.1.0</version>
  <description>Agile and safe autonomous navigation for quadruped robots that respects omnidirectional
    motion anisotropy: kinodynamic LazyPRM* search with yaw-aware OBVP edges, nonlinear trajectory
    optimization with an elliptical body-frame velocity constraint, NMPC + whole-body control, and a
    MuJoCo simulator of an A1-class quadruped.</description>
  <maintainer email="dev@agile-nav.invalid">agile_nav developers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- /tf, /tf_static; with the PyPI wheels scripts/setup.sh builds tf2_msgs itself -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Not in rosdep's default keys; installed with pip (see requirements.txt): mujoco, pin, casadi,
       proxsuite, kiss-icp, rosbags, nlopt, ompl. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
