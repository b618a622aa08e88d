<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>reconfig_insmc</name>
  <version>0.1.0</version>
  <description>
    Decentralized integral nested sliding mode control (INSMC) for constrained, reconfigurable
    manipulators with harmonic-drive joints: a plant simulator, one controller node per joint
    module, MCAP recording and the paper's experiments.
  </description>
  <maintainer email="maintainers@reconfig-insmc.invalid">reconfig_insmc maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages imported by the nodes, the recorder and the tools -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <!-- launch files and their actions (a full ROS 2 install; launch_ros is not on PyPI) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- Python libraries with rosdep keys -->
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!--
    Imported, but without a rosdep key (PyPI only): mcap (the MCAP reader and writer) and
    mcap-ros2-support (mcap_ros2, decoding for `info` and the analysis); rosbags for the tests;
    numba, optional (the plant's compiled scalar parts; without it the plant runs in plain Python).
    Install them with pip, at the versions pinned in constraints.txt (README, "With a ROS 2 install").
  -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
