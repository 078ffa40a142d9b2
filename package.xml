<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dels3d_ros</name>
  <version>0.2.1</version>
  <description>DeLS-3D: camera localization and segmentation against a semantic 3D map, as ROS 2 nodes.</description>
  <maintainer email="dels3d@example.com">dels3d developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>dels3d_msgs</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rcl_interfaces</depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
