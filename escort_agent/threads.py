"""The thread counts of a process that runs both torch and numba, set in the one order that holds.

numba's first ``set_num_threads`` launches its OpenMP thread pool (``numba.threading_layer()``
is ``omp`` here), and with torch imported first numba's OpenMP calls bind to the libgomp that
torch loaded: launching the pool sets that runtime's thread count to ``NUMBA_NUM_THREADS``
(2 on this machine), undoing an earlier ``torch.set_num_threads``. A "1-thread" training then
ran every torch ``parallel_for`` and oneDNN kernel on two threads (measured 2026-12-15: a second
thread busy 13 s of every 25 s), so two trainings side by side kept four threads busy on two
cores, each waiting at OpenMP barriers for a descheduled partner -- the 10-70x slowdowns
docs/training.md reported whenever a third job shared the machine. numba first, torch second.
"""

from __future__ import annotations


def set_threads(n: int) -> None:
    """Run torch on ``n`` threads and numba on ``min(n, NUMBA_NUM_THREADS)``."""
    import numba
    import torch

    numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))  # launches numba's pool
    torch.set_num_threads(int(n))
