<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>emps_control</name>
  <version>0.1.0</version>
  <description>
    Simulated electro-mechanical positioning system (EMPS) plant and its observer-based state
    controller with friction compensation, as ROS 2 nodes plus offline evaluation and
    identification tools.
  </description>
  <maintainer email="emps@example.com">emps_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 packages -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- for the files in launch/ -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python libraries (rosdep keys from rosdistro rosdep/python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- rosdistro has no key yet for python-control (PyPI "control") nor for the mcap
       libraries (PyPI "mcap" and "mcap-ros2-support"). These two keys follow rosdistro's
       "python3-<name>-pip" convention; until they are added there (python3-mcap-pip mapping
       to pip packages [mcap, mcap-ros2-support]) or to a local rosdep source, `rosdep install`
       will not resolve them. requirements.txt pins the exact PyPI versions. -->
  <exec_depend>python3-control-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
