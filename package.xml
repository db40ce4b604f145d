<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>imgp_mapping</name>
  <version>0.1.0</version>
  <description>
    Dense 2-D occupancy and uncertainty maps from laser scans of one or many robots with an
    infinite mixture of Gaussian-process experts (Kim and Kim, ACRA 2011).
  </description>
  <maintainer email="maintainers@imgp-mapping.invalid">imgp_mapping maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- threadpoolctl (optional: caps BLAS threads in the GP) comes with python3-sklearn. -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-cov</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- pytest-randomly (test order) has no rosdep key: requirements.txt installs it. -->
  <test_depend>python3-sklearn</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
