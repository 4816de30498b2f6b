"""The ROS 2 contract between the simulator node and the escort nodes.

Topic and node names, frame ids (:mod:`.topics`), QoS profiles (:mod:`.qos`), numpy <-> message
conversion (:mod:`.convert`) and the JSON event stream (:mod:`.events`).  Every function here
is pure: messages are built and read without ``rclpy.init()`` or a ROS graph.  No topic string
is spelled anywhere else in the project.

Importing the package sets up the ROS environment variables (see :mod:`.ros_env`); the
submodules are imported on demand (``from escort_msgs_py import topics, qos, convert, events``).
"""

from escort_msgs_py.ros_env import ensure_ros_environment

ensure_ros_environment()

__all__ = ["ensure_ros_environment"]
