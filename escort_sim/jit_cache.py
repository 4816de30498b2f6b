"""Keep numba's on-disk cache of this package's kernels in step with their sources.

numba invalidates a cached kernel when *its own* source file changes, not when a function it
calls from another file does: after an edit of ``social_force.py`` the cached ``physics`` and
``kernels`` entry points, which compiled the old force code into themselves, would keep
running it (measured: a 13 % faster social force did not show in ``EscortEnv.step`` until the
cache was cleared). So, on the package's first import, :func:`purge_if_stale` hashes the
package's top-level sources (the kernels live there; ``escort_sim/ros`` has none) and, when the
hash differs from the one stamped in the cache directory, deletes this package's cache
files there and stamps the new hash: the next call compiles afresh (with the
:mod:`escort_sim.jit_notice` line) and ``./setup.sh`` / ``python -m escort_sim.warmup`` refills
it. Costs ~1 ms per process; never raises (a read-only tree just keeps numba's own behaviour).

The cache directories are numba's: ``escort_sim/__pycache__`` (in-tree), or under
``NUMBA_CACHE_DIR`` (numba's per-source-directory subfolder) when that is set.
"""

from __future__ import annotations

import hashlib
import os

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
STAMP = "escort_sim_sources.sha256"


def sources_hash(package_dir: str = PACKAGE_DIR) -> str:
    """sha256 over the names and bytes of the package's top-level ``*.py`` files."""
    h = hashlib.sha256()
    for name in sorted(os.listdir(package_dir)):
        if name.endswith(".py"):
            h.update(name.encode())
            with open(os.path.join(package_dir, name), "rb") as fh:
                h.update(hashlib.sha256(fh.read()).digest())
    return h.hexdigest()


def cache_dir(package_dir: str = PACKAGE_DIR) -> str:
    """Where numba keeps this package's cache files: in-tree, or numba's subfolder of
    ``NUMBA_CACHE_DIR`` (``<parent name>_<sha1 of the source directory>``) when that is set."""
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return os.path.join(user, os.path.basename(package_dir) + "_"
                            + hashlib.sha1(package_dir.encode()).hexdigest())
    return os.path.join(package_dir, "__pycache__")


def purge_if_stale(package_dir: str = PACKAGE_DIR) -> bool:
    """Delete this package's numba cache files if the stamped sources hash is not the current
    one (a missing stamp counts as different), then stamp it; True if files were deleted.
    A fresh tree gets its stamp before anything compiles, so setup's warm-up is kept."""
    try:
        digest = sources_hash(package_dir)
        d = cache_dir(package_dir)
        stamp = os.path.join(d, STAMP)
        try:
            with open(stamp) as fh:
                if fh.read().strip() == digest:
                    return False
        except OSError:
            pass
        os.makedirs(d, exist_ok=True)
        modules = {name[:-3] for name in os.listdir(package_dir) if name.endswith(".py")}
        purged = False
        for name in os.listdir(d):  # <module>.<function>-<line>.py311.nbi / .<n>.nbc
            if name.endswith((".nbi", ".nbc")) and name.split(".", 1)[0] in modules:
                try:
                    os.remove(os.path.join(d, name))
                    purged = True
                except OSError:
                    pass
        tmp = f"{stamp}.{os.getpid()}"
        with open(tmp, "w") as fh:
            fh.write(digest + "\n")
        os.replace(tmp, stamp)
        return purged
    except OSError:
        return False
