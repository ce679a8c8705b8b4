<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ego_pose_estimator</name>
  <version>0.1.0</version>
  <description>Head-mounted fisheye images to 15 joint heatmaps and a local 3D pose (Mo2Cap2 convention).</description>
  <maintainer email="maintainers@egomocap.invalid">egomocap maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ego_msgs_py</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- torch (2.13.0, CPU), onnx and onnxruntime (ONNX model files) come from pip with the project's
       constraints.txt: rosdep has no pinned torch key and no onnxruntime one. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
