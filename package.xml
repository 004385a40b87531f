<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clip_state_recognition</name>
  <version>0.1.0</version>
  <description>
    Binary state recognition (door open, light on, water running, ...) from a camera with a
    pre-trained CLIP model, prompt weights found offline by black-box optimisation.
  </description>
  <maintainer email="maintainers@clip-state-recognition.invalid">clip_state_recognition maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Floors: the versions Ubuntu 24.04 (Jazzy's platform) ships, which the test suite
       passes with (make test-robot-stack). OpenCV 4.6 has no IMREAD_COLOR_RGB: the decoder
       does not need it. -->
  <exec_depend version_gte="1.26">python3-numpy</exec_depend>
  <exec_depend version_gte="4.6">python3-opencv</exec_depend>
  <exec_depend version_gte="6.0">python3-yaml</exec_depend>
  <exec_depend version_gte="1.4">python3-deap</exec_depend>
  <exec_depend version_gte="1.11">python3-scipy</exec_depend>
  <exec_depend version_gte="4.66">python3-tqdm</exec_depend>
  <exec_depend version_gte="3.6">python3-matplotlib</exec_depend>
  <!-- torch, open_clip_torch, safetensors and rosbags have no rosdep keys:
       requirements-robot.txt (with their floors). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
