"""One line on stderr when numba starts compiling this project's kernels (a cold or stale cache).

numba caches compiled kernels next to the sources (``escort_sim/__pycache__``, or
``NUMBA_CACHE_DIR``); ``./setup.sh`` fills that cache (:mod:`escort_sim.warmup`). When the cache
is cold anyway (kernels edited, another CPU, a run before set-up) the first call of a kernel
compiles for about a minute, and without this line the program would look hung.

:func:`init` is a numba extension hook (``[project.entry-points.numba_extensions]`` in
pyproject.toml): numba calls it once per process before it compiles or loads anything, so
no module of the project has to import it. It only registers a ``numba:compile`` event
listener; a cache hit fires no such event, so a warm run prints nothing.
"""

from __future__ import annotations

import os
import sys

PACKAGE = "escort_sim"
_state = {"registered": False, "printed": False, "quiet": False, "seen": False}


def notice_text() -> str:
    """The line printed on the first compile of an ``escort_sim`` kernel in a process."""
    cache = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                                "__pycache__")
    return (f"escort-teams: compiling the numba kernels (cache {cache} is cold or stale): about a "
            "minute, once; later runs load them in about a second (./setup.sh warms the cache)")


def is_project_function(dispatcher) -> bool:
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module == PACKAGE or module.startswith(PACKAGE + ".")


def set_quiet(quiet: bool = True) -> None:
    """Suppress the line in this process (the warm-up prints its own summary)."""
    _state["quiet"] = bool(quiet)


def compile_seen() -> bool:
    """Whether any ``escort_sim`` kernel was compiled (not loaded from the cache) in this process."""
    return _state["seen"]


def _on_compile(dispatcher, stream=None) -> bool:
    """Print the notice if ``dispatcher`` is ours and nothing was printed yet; True if printed."""
    if not is_project_function(dispatcher):
        return False
    _state["seen"] = True
    if _state["printed"] or _state["quiet"]:
        return False
    _state["printed"] = True
    print(notice_text(), file=stream or sys.stderr, flush=True)
    return True


def init() -> None:
    """numba extension entry point: register the compile listener (idempotent, never raises)."""
    if _state["registered"]:
        return
    try:
        from numba.core import event
    except Exception:  # noqa: BLE001 - a notice must never break a run
        return

    class _CompileNotice(event.Listener):
        def on_start(self, ev):
            _on_compile(ev.data.get("dispatcher"))

        def on_end(self, ev):
            pass

    event.register("numba:compile", _CompileNotice())
    _state["registered"] = True
