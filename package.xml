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
  <exec_depend>builtin_interfaces</exec_depend>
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
  <exec_depend version_gte="1.11">python3-scipy</exec_depend>
  <exec_depend version_gte="4.66">python3-tqdm</exec_depend>
  <exec_depend version_gte="3.6">python3-matplotlib</exec_depend>
  <!-- Not in Ubuntu 24.04's apt: rosdep's pip keys (rosdep runs `pip install -U` for them;
       on Ubuntu 24.04 only with PIP_BREAK_SYSTEM_PACKAGES=1, README "On a real robot").
       python3-pytorch-pip installs torch and torchvision. The floors are checked by the
       pip step (requirements-robot.txt), not by rosdep. -->
  <exec_depend version_gte="1.4">python-deap-pip</exec_depend>
  <exec_depend version_gte="2.3">python3-pytorch-pip</exec_depend>
  <exec_depend version_gte="0.10.9">python3-rosbags-pip</exec_depend>
  <exec_depend version_gte="1.31.1">python3-onnxruntime-pip</exec_depend>
  <!-- open_clip_torch, safetensors, onnx and openvino have no rosdep key in rosdistro (a key
       is added there by a pull request to rosdep/python.yaml, not here): they are the pip
       step, `pip install -r requirements-robot.txt`, with their floors. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
