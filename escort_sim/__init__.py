"""The Payload Protection Task simulator (numba): see docs/architecture.md."""

from . import jit_cache as _jit_cache

_jit_cache.purge_if_stale()  # before any kernel loads from numba's cache (see escort_sim/jit_cache.py)
