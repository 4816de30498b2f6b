"""The event stream on ``/escort_sim/events``: one JSON object per ``std_msgs/String``.

Every event has ``kind`` (one of :data:`EVENT_KINDS`), ``t`` (sim time, seconds) and ``step``
(the control step it happened at), plus the kind's required fields (:data:`REQUIRED_FIELDS`);
extra fields are allowed and kept.  Values must be JSON-representable and finite (no NaN).

===================  =============================================================
kind                 required fields
===================  =============================================================
episode_start        episode
episode_end          episode, outcome, success, length, breach_time, return, n_escorts
escort_joined        escort
escort_left          escort, reason: shutdown | timeout | ambiguous | replaced
escort_suspended     escort, reason: timeout | ambiguous (it stays in the world and idles)
escort_resumed       escort (its owner answers again / its command topic is its own again)
escort_refused       escort, reason (free text, e.g. "duplicate id 2", "not an escort node (/x)")
command_rejected     escort, reason: nonfinite | clipped | late | stale | foreign | ambiguous | rate
step_timeout         missing (list of escort ids whose command did not arrive)
policy_fault         escort, reason: nonfinite | overspeed, count, consecutive (published by the
                     escort node on /escort_<k>/events, relayed by the simulator)
===================  =============================================================

Repeated events of one kind and reason (``command_rejected``, ``policy_fault``) are thinned:
:func:`thinned` says which to publish (the first :data:`MAX_EVENTS_PER_REASON`, then every 100th),
each with the running ``count``.

``return`` is a Python keyword: pass it as ``**{"return": r}`` or as ``return_=r``.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from std_msgs.msg import String

EPISODE_START = "episode_start"
EPISODE_END = "episode_end"
ESCORT_JOINED = "escort_joined"
ESCORT_LEFT = "escort_left"
ESCORT_REFUSED = "escort_refused"
COMMAND_REJECTED = "command_rejected"
STEP_TIMEOUT = "step_timeout"
ESCORT_SUSPENDED = "escort_suspended"
ESCORT_RESUMED = "escort_resumed"
POLICY_FAULT = "policy_fault"
EVENT_KINDS = (EPISODE_START, EPISODE_END, ESCORT_JOINED, ESCORT_LEFT, ESCORT_REFUSED,
               COMMAND_REJECTED, STEP_TIMEOUT, ESCORT_SUSPENDED, ESCORT_RESUMED, POLICY_FAULT)

COMMON_FIELDS = ("kind", "t", "step")
REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {
    EPISODE_START: ("episode",),
    EPISODE_END: ("episode", "outcome", "success", "length", "breach_time", "return", "n_escorts"),
    ESCORT_JOINED: ("escort",),
    ESCORT_LEFT: ("escort", "reason"),
    ESCORT_REFUSED: ("escort", "reason"),
    COMMAND_REJECTED: ("escort", "reason"),
    STEP_TIMEOUT: ("missing",),
    ESCORT_SUSPENDED: ("escort", "reason"),
    ESCORT_RESUMED: ("escort",),
    POLICY_FAULT: ("escort", "reason", "count", "consecutive"),
}

LEFT_REASONS = ("shutdown", "timeout", "ambiguous", "replaced")
SUSPEND_REASONS = ("timeout", "ambiguous")
REJECT_REASONS = ("nonfinite", "clipped", "late", "stale", "foreign", "ambiguous", "rate", "malformed")
POLICY_FAULT_REASONS = ("nonfinite", "overspeed")
REASONS: dict[str, tuple[str, ...]] = {ESCORT_LEFT: LEFT_REASONS, COMMAND_REJECTED: REJECT_REASONS,
                                       ESCORT_SUSPENDED: SUSPEND_REASONS, POLICY_FAULT: POLICY_FAULT_REASONS}

MAX_EVENTS_PER_REASON = 20
"""Events of one kind and reason per escort before they are thinned to every 100th."""


def thinned(count: int) -> bool:
    """Publish the ``count``-th repeated event (1-based)? The first :data:`MAX_EVENTS_PER_REASON`,
    then every 100th."""
    return count <= MAX_EVENTS_PER_REASON or count % 100 == 0
"""Kinds whose ``reason`` is restricted to a fixed set (``escort_refused`` takes free text)."""

_INT_FIELDS = ("step", "episode", "escort", "length", "n_escorts", "count", "consecutive")
_NUMBER_FIELDS = ("t", "breach_time", "return")


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    raise TypeError(f"event field value {value!r} of type {type(value).__name__} is not JSON-serialisable")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def validate_event(event: dict[str, Any]) -> dict[str, Any]:
    """Raise ValueError (saying which field and why) unless ``event`` is a well-formed event."""
    if not isinstance(event, dict):
        raise ValueError(f"an event must be a JSON object, got {type(event).__name__}")
    kind = event.get("kind")
    if kind not in REQUIRED_FIELDS:
        raise ValueError(f"event kind {kind!r} is unknown; expected one of {', '.join(EVENT_KINDS)}")
    missing = [f for f in COMMON_FIELDS + REQUIRED_FIELDS[kind] if f not in event]
    if missing:
        raise ValueError(f"{kind} event lacks required field(s) {', '.join(missing)}")
    for f in _INT_FIELDS:
        if f in event and not (_is_int(event[f]) and event[f] >= 0):
            raise ValueError(f"{kind} event field {f}={event[f]!r} must be an integer >= 0")
    for f in _NUMBER_FIELDS:
        if f in event and not _is_number(event[f]):
            raise ValueError(f"{kind} event field {f}={event[f]!r} must be a finite number")
    if event["t"] < 0:
        raise ValueError(f"{kind} event field t={event['t']!r} must be >= 0")
    if "success" in event and not isinstance(event["success"], bool):
        raise ValueError(f"{kind} event field success={event['success']!r} must be true or false")
    if "outcome" in event and not isinstance(event["outcome"], str):
        raise ValueError(f"{kind} event field outcome={event['outcome']!r} must be a string")
    if "reason" in event:
        allowed = REASONS.get(kind)
        if not isinstance(event["reason"], str) or (allowed is not None and event["reason"] not in allowed):
            expected = f"one of {', '.join(allowed)}" if allowed else "a string"
            raise ValueError(f"{kind} event field reason={event['reason']!r} must be {expected}")
    if "missing" in event:
        m = event["missing"]
        if not (isinstance(m, list) and all(_is_int(k) and k >= 0 for k in m)):
            raise ValueError(f"{kind} event field missing={m!r} must be a list of escort ids")
    return event


def make_event(kind: str, **fields: Any) -> str:
    """One event as compact JSON text: ``{"kind": kind, "t": ..., "step": ..., ...}``.

    ``t`` and ``step`` are required keyword fields; numpy scalars/arrays are converted;
    ``return_`` is accepted for ``return``.  Raises ValueError when the event is malformed
    (unknown kind, missing or ill-typed field, NaN)."""
    if "return_" in fields:
        if "return" in fields:
            raise ValueError("give either return or return_, not both")
        fields["return"] = fields.pop("return_")
    if "kind" in fields:
        raise ValueError("kind is the first argument, not a field")
    try:
        # Round-trip through JSON so validation sees exactly what a reader will parse.
        text = json.dumps({"kind": kind, **fields}, default=_jsonable, allow_nan=False,
                          separators=(",", ":"))
    except ValueError as exc:
        raise ValueError(f"{kind} event has a non-finite value: {exc}") from exc
    except TypeError as exc:
        raise ValueError(str(exc)) from exc
    validate_event(json.loads(text))
    return text


def parse_event(text: str | bytes | String) -> dict[str, Any]:
    """JSON text (or a ``std_msgs/String``) -> the event dict; ValueError when malformed."""
    if isinstance(text, String):
        text = text.data
    if isinstance(text, bytes):
        text = text.decode("utf-8")
    if not isinstance(text, str):
        raise ValueError(f"an event is JSON text, got {type(text).__name__}")

    def _no_constants(name: str) -> Any:
        raise ValueError(f"event JSON contains the non-finite constant {name}")

    try:
        event = json.loads(text, parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise ValueError(f"event is not valid JSON: {exc}") from exc
    return validate_event(event)


def make_event_msg(kind: str, **fields: Any) -> String:
    """:func:`make_event` wrapped in a ``std_msgs/String`` ready to publish."""
    return String(data=make_event(kind, **fields))


def event_msg(text: str) -> String:
    """Already-made event JSON text -> ``std_msgs/String``."""
    return String(data=text)
