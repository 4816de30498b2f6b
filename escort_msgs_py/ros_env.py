"""Make the ROS 2 environment usable from the venv without a sourced ROS install.

The ROS 2 Jazzy PyPI wheels install everything (libraries, ``share/ament_index``, Python
packages) into the venv prefix ``sys.prefix``; nothing sets the variables a sourced
``setup.bash`` would.  :func:`ensure_ros_environment` fills in the two that matter:

``AMENT_PREFIX_PATH`` (set to ``sys.prefix``, or ``sys.prefix`` appended to existing entries)
    Checked on this venv (rclpy 7.1.6, rmw_fastrtps_cpp 8.4.3): without it ``rclpy.init()``,
    node creation, publishers, subscriptions, message exchange, type support and
    ``serialize_message`` all still work, because the C layers find their libraries through
    ``LD_LIBRARY_PATH`` (see below) and no ROS library links ``ament_index_cpp``.  What breaks
    is everything that looks things up in the ament resource index through
    ``ament_index_python``: ``rclpy.utilities.get_available_rmw_implementations()`` and
    ``ament_index_python.get_package_share_directory()`` raise
    ``OSError: Environment variable 'AMENT_PREFIX_PATH' is not set or empty``; so would the
    ``ros2`` CLI, ``launch`` / ``launch_ros`` (package share lookups), ``rosidl_runtime_py``
    interface-path lookups and rosbag2, were they installed.  It is read on every lookup, so
    setting it after ``import rclpy`` is still effective.

``RMW_IMPLEMENTATION`` (default ``rmw_fastrtps_cpp``)
    The only RMW installed here is Fast DDS (also rmw_implementation's compiled-in default);
    pinning it makes the choice explicit and identical in every process of a run.  It is
    read when the first context is initialised (``rclpy.init``), so it must be set before.

Not handled here, and not fixable from Python after start-up: ``LD_LIBRARY_PATH``.  The
``ros_wheels_bootstrapper.pth`` file in site-packages re-executes the interpreter once at
start-up (``os.execve`` with ``_ROS_WHEELS_BOOTSTRAP_COMPLETE=1``) with the wheels' ``*.libs``
folders and ``<prefix>/lib`` on ``LD_LIBRARY_PATH``; the dynamic loader reads that variable only
at process start.  Running Python with ``-S`` (no site processing) therefore makes
``import rclpy`` fail with ``ImportError: librcl_action.so: cannot open shared object file``.
"""

from __future__ import annotations

import os
import sys
from typing import MutableMapping

DEFAULT_RMW_IMPLEMENTATION = "rmw_fastrtps_cpp"


def _same_path(a: str, b: str) -> bool:
    try:
        return os.path.realpath(a) == os.path.realpath(b)
    except OSError:  # pragma: no cover - defensive
        return a == b


def ensure_ros_environment(env: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Set ``AMENT_PREFIX_PATH`` and ``RMW_IMPLEMENTATION`` in ``env`` (default: this process's
    ``os.environ``; a launcher passes its children's environment); idempotent.

    ``AMENT_PREFIX_PATH`` gets ``sys.prefix`` (appended, existing entries keep precedence, when
    it already lists other prefixes but not this one).  ``RMW_IMPLEMENTATION`` is set to
    ``rmw_fastrtps_cpp`` only when unset or empty.  Call before ``rclpy.init()`` (importing
    ``escort_msgs_py`` does).  Returns the variables it changed (empty when nothing changed).
    """
    env = os.environ if env is None else env
    changed: dict[str, str] = {}
    prefix = sys.prefix
    current = env.get("AMENT_PREFIX_PATH", "")
    parts = [p for p in current.split(os.pathsep) if p]
    if not any(_same_path(p, prefix) for p in parts):
        parts.append(prefix)
        value = os.pathsep.join(parts)
        env["AMENT_PREFIX_PATH"] = value
        changed["AMENT_PREFIX_PATH"] = value
    if not env.get("RMW_IMPLEMENTATION"):
        env["RMW_IMPLEMENTATION"] = DEFAULT_RMW_IMPLEMENTATION
        changed["RMW_IMPLEMENTATION"] = DEFAULT_RMW_IMPLEMENTATION
    return changed
