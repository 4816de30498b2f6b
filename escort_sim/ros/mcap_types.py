"""ROS message types for MCAP: type names, message classes, rosbag2's ``ros2msg`` schema text
(the type's ``.msg`` text plus every dependency after an 80-``=`` delimiter and a
``MSG: pkg/Type`` line, exactly as rosbag2's ``LocalMessageDefinitionSource`` builds it) and the
``RIHS01`` type hash from the installed type description. Needs the message packages, no node."""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from functools import lru_cache

from escort_sim.ros.mcap_layout import DELIMITER, RecordingError


def type_name_of(msg_class: type) -> str:
    """``sensor_msgs.msg.LaserScan`` class -> ``"sensor_msgs/msg/LaserScan"``."""
    module = msg_class.__module__.split(".")
    if len(module) < 2:
        raise ValueError(f"{msg_class!r} is not a ROS 2 message class")
    return f"{module[0]}/{module[1]}/{msg_class.__name__}"


def _split_type(name: str, package_context: str | None = None) -> tuple[str, str, str]:
    parts = name.split("/")
    if len(parts) == 1 and package_context:
        return package_context, "msg", parts[0]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"invalid ROS type name {name!r}")


@lru_cache(maxsize=None)
def message_class(type_name: str) -> type:
    """``"sensor_msgs/msg/LaserScan"`` (or ``sensor_msgs/LaserScan``) -> the message class."""
    pkg, ns, name = _split_type(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise RecordingError(f"message type {type_name!r} is not installed in this Python "
                             f"environment ({exc})") from exc


@lru_cache(maxsize=None)
def _share_dir(package: str) -> str:
    try:
        from ament_index_python.packages import get_package_share_directory

        return get_package_share_directory(package)
    except Exception:
        for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep)):
            cand = os.path.join(prefix, "share", package)
            if os.path.isdir(cand):
                return cand
    raise FileNotFoundError(f"share directory of ROS package {package!r} not found")


def _msg_file(type_name: str, ext: str) -> str:
    pkg, ns, name = _split_type(type_name)
    return os.path.join(_share_dir(pkg), ns, name + ext)


_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        tp = match.group(1)
        if tp in _PRIMITIVES:
            continue
        deps.add(tp if "/" in tp else f"{package}/{tp}")
    return sorted(deps)  # std::set order, as rosbag2


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """Full ``ros2msg`` definition of ``type_name`` as rosbag2 writes it into MCAP schemas."""
    seen: set[str] = set()

    def load(name: str) -> tuple[str, str]:
        pkg, ns, tname = _split_type(name)
        path = os.path.join(_share_dir(pkg), ns, tname + ".msg")
        with open(path, encoding="utf-8") as fh:
            return fh.read(), pkg

    def rec(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {type_name} nests too deeply")
        text, pkg = load(name)
        out = text
        for dep in _msg_dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + "\nMSG: " + dep + "\n" + rec(dep, depth - 1)
        return out

    return rec(type_name, 50)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str | None:
    """The ``RIHS01_...`` hash of ``type_name`` from its installed type description (or None)."""
    try:
        with open(_msg_file(type_name, ".json"), encoding="utf-8") as fh:
            data = json.load(fh)
        pkg, ns, name = _split_type(type_name)
        full = f"{pkg}/{ns}/{name}"
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == full:
                return str(entry["hash_string"])
    except Exception:
        return None
    return None
