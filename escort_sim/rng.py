"""Per-environment random numbers inside numba kernels: splitmix64 over a uint64 state.

Each env owns one uint64 state; a kernel advances it in a fixed order, so a trajectory depends
only on the episode seed, never on the batch size or the thread count. ``episode_state(seed, j)``
derives the state of episode ``j`` of a run with base seed ``seed``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TWO_PI = 2.0 * math.pi
_INV_2_53 = 1.0 / 9007199254740992.0


@nb.njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@nb.njit(cache=True, inline="always")
def next_u64(state, i):
    """Advance ``state[i]`` (uint64 array) and return the next 64-bit output."""
    s = state[i] + _GOLDEN
    state[i] = s
    return _mix(s)


@nb.njit(cache=True, inline="always")
def uniform(state, i):
    """Uniform float64 in [0, 1)."""
    return float(next_u64(state, i) >> np.uint64(11)) * _INV_2_53


@nb.njit(cache=True, inline="always")
def normal(state, i):
    """Standard normal (Box-Muller, one output per call; the second is discarded for simplicity)."""
    u1 = uniform(state, i)
    u2 = uniform(state, i)
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(_TWO_PI * u2)


def episode_state(seed: int, episode: int) -> np.uint64:
    """Initial RNG state of episode ``episode`` of a run seeded ``seed`` (pure function)."""
    with np.errstate(over="ignore"):
        a = np.uint64(seed & 0xFFFFFFFFFFFFFFFF)
        b = np.uint64(episode & 0xFFFFFFFFFFFFFFFF)
        z = _mix_np(a * _GOLDEN + np.uint64(0x632BE59BD9B4E019))
        return _mix_np(z ^ (b * _M2 + _GOLDEN))


def _mix_np(z: np.uint64) -> np.uint64:
    with np.errstate(over="ignore"):
        z = np.uint64(z)
        z = (z ^ (z >> np.uint64(30))) * _M1
        z = (z ^ (z >> np.uint64(27))) * _M2
        return z ^ (z >> np.uint64(31))
