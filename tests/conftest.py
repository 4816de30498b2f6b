"""Shared test setup.

ROS 2 comes from PyPI wheels: the ament index lives in the venv prefix, so point
``AMENT_PREFIX_PATH`` there (and pick the middleware) before anything imports rclpy.
rclpy is imported only inside fixtures so pure-numerical tests never pay for it.
"""

from __future__ import annotations

import itertools
import os
import sys

import pytest

from escort_msgs_py.ros_env import ensure_ros_environment  # noqa: E402 (imports no rclpy)

ensure_ros_environment()

# Domain ids 1..200 (the ROS 2 safe range is 0..232 on Linux; 0 is the default, avoid it so a
# test never talks to a stray node). Start from the pid so parallel pytest processes on one
# host are unlikely to collide, then step per test within a process.
_DOMAIN_LO, _DOMAIN_HI = 1, 200
_domain_counter = itertools.count()


def next_domain_id() -> int:
    """A ROS domain id in 1..200, different for each call in this process."""
    span = _DOMAIN_HI - _DOMAIN_LO + 1
    return _DOMAIN_LO + (os.getpid() * 7 + next(_domain_counter)) % span


@pytest.fixture
def ros_domain_id() -> int:
    """A fresh domain id for this test (also usable as ROS_DOMAIN_ID for spawned processes)."""
    return next_domain_id()


@pytest.fixture
def isolated_ros_env(monkeypatch: pytest.MonkeyPatch):
    """Turn automatic DDS discovery off (ROS_AUTOMATIC_DISCOVERY_RANGE=OFF) for in-process
    tests: nodes sharing one rclpy Context still talk to each other, but nothing else on the
    host or network is discovered. Read when a context is initialised, so it must be set
    before ``rclpy.init`` (``ros_context`` depends on it). Not for tests that spawn processes:
    those should use LOCALHOST and a unique ``ros_domain_id``."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    yield


@pytest.fixture
def ros_context(isolated_ros_env, ros_domain_id):
    """A private, initialised rclpy Context on a unique domain; shut down afterwards.

    Usage::

        node = rclpy.create_node("t", context=ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
    """
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)  # not a context manager on Jazzy
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def ros_subprocess_env(ros_domain_id) -> dict[str, str]:
    """Environment for tests that spawn ROS processes (nodes, launcher): this host only,
    a unique domain id, and the venv's ament prefix."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(ros_domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        AMENT_PREFIX_PATH=os.environ.get("AMENT_PREFIX_PATH", sys.prefix),
        RMW_IMPLEMENTATION=os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp"),
        PYTHONUNBUFFERED="1",
    )
    env.pop("ROS_STATIC_PEERS", None)
    return env
