"""The escort MCAP layout: the constants every reader and writer shares (rosbag2's ``ros2``
profile, ``ros2msg`` schemas, ``cdr`` messages; docs/recording.md) and :class:`RecordingError`."""

from __future__ import annotations

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DELIMITER = "=" * 80

#: Topic of the recorder-only command log (std_msgs/String, one JSON object per received command).
COMMAND_LOG_TOPIC = "/escort_sim/command_log"

#: Metadata record names.
META_CONFIG = "escort_config"
META_VERSIONS = "escort_versions"


class RecordingError(Exception):
    """A file is not a usable escort recording (the message says why and what to do)."""


class UsageError(Exception):
    """Bad command-line arguments of a recording tool (exit code 2; the message says which)."""
