"""The simulator's run summary: the markers around it on stdout (``escort-launch`` reads them)."""

from __future__ import annotations

SUMMARY_BEGIN = "=== escort-sim summary ==="
SUMMARY_END = "=== end of summary ==="
