"""The first run after set-up is fast, and a compile never happens silently.

* ``escort_sim.jit_notice`` (a numba extension entry point of the installed package) prints one
  line when an ``escort_sim`` kernel compiles, none on a cache hit or for other code.
* On a clean numba cache (``NUMBA_CACHE_DIR`` in a temp dir), ``python -m escort_sim.warmup``
  (what ``./setup.sh`` runs) compiles every kernel; the first ``escort-eval`` after it compiles
  nothing (no notice line) and takes at most 5 s (slow: the cold compile takes about a minute).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
NOTICE = "escort-teams: compiling the numba kernels"


def _env(cache_dir: Path, threads: str | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env.pop("NUMBA_NUM_THREADS", None)
    if threads is not None:
        env["NUMBA_NUM_THREADS"] = threads
    return env


def _run(args, cache_dir: Path, timeout: float, threads: str | None = None):
    t0 = time.monotonic()
    res = subprocess.run(args, cwd=REPO, env=_env(cache_dir, threads), capture_output=True, text=True,
                         timeout=timeout)
    return res, time.monotonic() - t0


def test_entry_point_is_registered():
    from importlib.metadata import entry_points

    eps = entry_points(group="numba_extensions", name="init")
    assert "escort_sim.jit_notice:init" in {ep.value for ep in eps}, \
        "pip install -e . (setup.sh) registers the numba extension entry point"


def test_notice_once_on_a_cold_compile_and_never_on_a_cache_hit(tmp_path):
    code = ("import numba\n"
            "from escort_sim.geometry import wrap_coord, min_image\n"
            "wrap_coord(1.5, 1.0); min_image(0.7, 1.0)\n"
            "@numba.njit\n"
            "def not_ours(x):\n    return x + 1\n"
            "not_ours(1)\n")
    cold, _ = _run([sys.executable, "-c", code], tmp_path, 120)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.count(NOTICE) == 1, cold.stderr  # two kernels compiled, one line
    assert str(tmp_path) in cold.stderr  # says where the cache is
    warm, _ = _run([sys.executable, "-c", code], tmp_path, 120)
    assert warm.returncode == 0, warm.stderr
    assert NOTICE not in warm.stderr, warm.stderr  # loaded from the cache: silent
    other, _ = _run([sys.executable, "-c", code.split("from escort_sim")[0] + code.split("min_image(0.7, 1.0)\n")[1]],
                    tmp_path / "other", 120)
    assert other.returncode == 0 and NOTICE not in other.stderr  # only escort_sim code triggers it


@pytest.mark.slow
def test_first_escort_eval_after_warmup_is_fast(tmp_path):
    # a 1-thread warm-up must still cover the multi-threaded runs after it (both step kernels)
    warm, warm_s = _run([sys.executable, "-m", "escort_sim.warmup"], tmp_path, 600, threads="1")
    assert warm.returncode == 0, warm.stderr
    assert "compiled (the cache was cold)" in warm.stdout, warm.stdout
    assert NOTICE not in warm.stderr  # the warm-up prints its own summary instead
    for args in (["--controller", "static", "--escorts", "3", "--obstacles", "50"],
                 ["--controller", "interceptor", "--escorts", "3", "--obstacles", "50"],
                 ["--controller", str(REPO / "models" / "escorts3_obs50.pt"), "--escorts", "3", "--obstacles", "50"]):
        res, secs = _run([str(BIN / "escort-eval"), *args, "--episodes", "2", "--seed", "1", "--no-progress"],
                         tmp_path, 300)
        assert res.returncode == 0, res.stderr
        assert NOTICE not in res.stderr, f"escort-eval {args} compiled after the warm-up:\n{res.stderr}"
        if args[1] == "static":
            assert secs <= 5.0, f"first escort-eval after the warm-up took {secs:.1f} s (target <= 5 s; " \
                                f"warm-up took {warm_s:.0f} s)"
