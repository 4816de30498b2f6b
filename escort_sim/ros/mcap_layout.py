"""The escort MCAP layout: the constants every reader and writer shares (rosbag2's ``ros2``
profile, ``ros2msg`` schemas, ``cdr`` messages; docs/recording.md), the command log's entry
format (:func:`command_json`) and :class:`RecordingError`."""

from __future__ import annotations

import json
import math

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DELIMITER = "=" * 80

#: Topic of the recorder-only command log (std_msgs/String, one JSON object per received
#: command: :func:`command_json`).
COMMAND_LOG_TOPIC = "/escort_sim/command_log"


def _json_num(x: float) -> str:
    x = float(x)
    return repr(x) if math.isfinite(x) else "null"  # JSON has no NaN/inf; repr is json's float form


_STATUS_JSON: dict[str, str] = {}


def command_json(escort_id: int, step_applied: int, recv_time_ns: int, vx: float, vy: float, status: str) -> str:
    """One command-log entry, exactly ``json.dumps({...}, separators=(",", ":"))`` of
    ``{"escort", "step", "recv_time_ns", "vx", "vy", "status"}`` (tests/test_mcap_recorder.py),
    formatted directly: a few times cheaper, and it runs three times a step."""
    st = _STATUS_JSON.get(status)
    if st is None:
        st = json.dumps(str(status))
        if len(_STATUS_JSON) < 64:  # the node's few status words
            _STATUS_JSON[status] = st
    return (f'{{"escort":{int(escort_id)},"step":{int(step_applied)},"recv_time_ns":{int(recv_time_ns)},'
            f'"vx":{_json_num(vx)},"vy":{_json_num(vy)},"status":{st}}}')


#: Metadata record names.
META_CONFIG = "escort_config"
META_VERSIONS = "escort_versions"


class RecordingError(Exception):
    """A file is not a usable escort recording (the message says why and what to do)."""


class UsageError(Exception):
    """Bad command-line arguments of a recording tool (exit code 2; the message says which)."""
