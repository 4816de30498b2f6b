"""The metadata records a recording carries (docs/recording.md): ``escort_config`` (every dotted
config key and the config hash) and ``escort_versions`` (interpreter, platform, library versions,
the git revision and the RMW implementation). Read by ``escort-replay info``; written by
:class:`escort_sim.ros.recorder.McapRecorder`."""

from __future__ import annotations

import os
import platform
import subprocess
from typing import Any

__all__ = ["config_metadata", "versions_metadata"]


def config_metadata(cfg: Any) -> dict[str, str]:
    """``escort_config`` record: every dotted config key -> ``str(value)`` (plus the config hash)."""
    from escort_sim.config import config_hash, flatten

    out = {k: (repr(v) if isinstance(v, float) else str(v)) for k, v in flatten(cfg).items()}
    out["config_hash"] = config_hash(cfg)
    return out


def _dist_version(*names: str) -> str | None:
    from importlib import metadata

    for name in names:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return None


def _git_rev() -> str | None:
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if not os.path.isdir(os.path.join(root, ".git")):
        return None
    try:
        out = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        rev = out.stdout.strip()
        if out.returncode != 0 or not rev:
            return None
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return rev + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def versions_metadata() -> dict[str, str]:
    """``escort_versions`` record. torch is looked up by distribution metadata, not imported."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for key, names in (("numpy", ("numpy",)), ("numba", ("numba",)), ("torch", ("torch",)),
                       ("rclpy", ("rclpy", "ros-jazzy-rclpy", "ros-rclpy")), ("mcap", ("mcap",)),
                       ("escort_teams", ("escort-teams",))):
        v = _dist_version(*names)
        if v is not None:
            out[key] = v
    rev = _git_rev()
    if rev:
        out["git_rev"] = rev
    out["rmw_implementation"] = os.environ.get("RMW_IMPLEMENTATION", "")
    return out
