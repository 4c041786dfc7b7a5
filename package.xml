<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>backlash_control</name>
  <version>0.1.0</version>
  <description>
    Servo testbench (motor, gear with backlash, elastic shaft, load) under the speed control method of
    Odai and Hori (2000): gear torque observer, gear torque compensator with gain Kpf, and a CDM-designed
    two-degree-of-freedom PID.
  </description>
  <maintainer email="maintainers@users.noreply.example">backlash_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every module the package imports at run time, as a rosdep key for Jazzy (the test
       test/test_package_xml.py checks that imports and keys agree, and rosdep resolves them). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>canopen-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- the compiled batch path of robust studies (core/batch.py) -->
  <exec_depend>python3-numba</exec_depend>
  <!-- The mcap library (bag repair) has no key of its own; mcap-ros2-support depends on it. -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- launch/testbench.launch.py, and the ros2 launch command that runs it -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- The live view (the foxglove option of run) needs foxglove-sdk, which has no rosdep key for Jazzy:
       pip install foxglove-sdk (README, "On a ROS 2 install"); without it only that option fails. -->
  <!-- Dask (robust studies on a local or remote cluster) has no rosdep key either:
       pip install "dask[distributed]"; without it only robust on workers (not workers 0) fails. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python-control-pip</test_depend>
  <test_depend>python3-websockets</test_depend>
  <!-- import-linter and grimp (test/test_architecture.py) have no rosdep key: they come from
       requirements-test.txt (pip); without them that test module is skipped and says why. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
