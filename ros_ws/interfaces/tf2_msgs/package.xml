<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.1.0</version>
  <description>
    tf2_msgs/msg/TFMessage only, built from its interface definition by ./setup.sh because no
    tf2_msgs wheel exists. The definition is the upstream Jazzy one, so the generated type hash
    equals the official RIHS01 hash (tests/test_tf.py checks it) and messages interoperate with
    any ROS 2 Jazzy tf2 / RViz / Foxglove. A real ROS install brings its own tf2_msgs: this
    folder is COLCON_IGNOREd so it never overlays it.
  </description>
  <maintainer email="escort-teams@example.com">escort-teams</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
