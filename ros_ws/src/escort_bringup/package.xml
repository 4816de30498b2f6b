<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>escort_bringup</name>
  <version>0.1.0</version>
  <description>
    Bringup for the distributed defensive-escort system: `ros2 run escort_bringup escort_sim`,
    `ros2 run escort_bringup escort_agent --id K --policy PATH.pt`, and
    `ros2 launch escort_bringup escort.launch.py escorts:=3`. The nodes themselves live in the
    escort-teams Python project (escort_sim, escort_agent, escort_msgs_py), which must be
    importable by the ROS Python interpreter (pip install -e /path/to/the/repo), which must be
    Python 3.11 (the project's requires-python; e.g. the venv made by setup.sh, whose PyPI ROS
    wheels colcon can build this package with).
  </description>
  <maintainer email="escort-teams@example.com">escort-teams</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
