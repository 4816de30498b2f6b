"""The policy observation: the last ``history`` LiDAR triples, normalised, oldest first.

One observation is float32 ``(H, 3 * n_beams)``; each row is ``[escorts | payload | obstacles]``
ranges divided by ``max_range``, with no return (+inf, or anything beyond range) as 1.0.
The vectorised env, the ROS escort node and evaluation all build it with these functions,
so the layout cannot drift between training and deployment.
"""

from __future__ import annotations

import numpy as np

CHANNELS = ("escorts", "payload", "obstacles")
OBS_LAYOUT = "history(oldest first) x [escorts|payload|obstacles] x beam; range/max_range, no return = 1.0"


def normalize_scans(scans: np.ndarray, max_range: float, out: np.ndarray | None = None) -> np.ndarray:
    """Ranges ``(..., 3, n_beams)`` in metres -> ``(..., 3 * n_beams)`` float32 in [0, 1].

    +inf, NaN and anything beyond ``max_range`` become 1.0 (no return); negatives become 0.
    """
    scans = np.asarray(scans)
    if scans.ndim < 2 or scans.shape[-2] != len(CHANNELS):
        raise ValueError(f"scans must have shape (..., 3, n_beams), got {scans.shape}")
    flat = scans.reshape(scans.shape[:-2] + (scans.shape[-2] * scans.shape[-1],))
    if out is None:
        out = np.empty(flat.shape, np.float32)
    np.multiply(flat, np.float32(1.0 / max_range), out=out, casting="unsafe")
    # fmin/fmax ignore NaN: NaN and +inf -> 1.0, -inf and negatives -> 0.0 (what nan_to_num +
    # clip did, in two ufunc calls instead of numpy's Python-level nan_to_num)
    np.fmin(out, np.float32(1.0), out=out)
    np.fmax(out, np.float32(0.0), out=out)
    return out


def fill_history(history: np.ndarray, frame: np.ndarray) -> None:
    """Reset: every slot of ``history (..., H, C)`` becomes ``frame (..., C)`` (the first scan)."""
    history[...] = frame[..., None, :]


def push_history(history: np.ndarray, frame: np.ndarray) -> None:
    """Shift ``history (..., H, C)`` one step older in place and append ``frame (..., C)`` last."""
    history[..., :-1, :] = history[..., 1:, :]
    history[..., -1, :] = frame


class ObservationHistory:
    """Stateful helper for one escort (the ROS node): ranges in, ``(H, 3 * n_beams)`` out."""

    def __init__(self, n_beams: int, max_range: float, history: int) -> None:
        self.n_beams, self.max_range, self.history = n_beams, max_range, history
        self._buf = np.zeros((history, len(CHANNELS) * n_beams), np.float32)
        self._started = False

    def reset(self) -> None:
        self._started = False

    def push(self, scans: np.ndarray) -> np.ndarray:
        """Add one ``(3, n_beams)`` triple of ranges (metres); returns the observation (a view)."""
        scans = np.asarray(scans, np.float32)
        if scans.shape != (len(CHANNELS), self.n_beams):
            raise ValueError(f"expected ranges of shape (3, {self.n_beams}), got {scans.shape}")
        frame = normalize_scans(scans, self.max_range)
        if self._started:
            push_history(self._buf, frame)
        else:
            fill_history(self._buf, frame)
            self._started = True
        return self._buf
