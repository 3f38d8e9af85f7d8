"""The thread policy of the compiled kernels and of BLAS: one setting for the process.

A parallel region of a compiled kernel ends when its last thread does. On an idle machine a short
region costs its synchronization (microseconds); on a machine where another process holds a core, a
thread that the scheduler took off its core holds the region up for a time slice (milliseconds). So:

* below a size of work per call (:data:`PARALLEL_WORK`, measured by ``pinflex bench threads``)
  a kernel runs on one thread;
* from it, each kernel and size (within a factor of two) keeps the time per unit of work it took on
  the process's threads and on one thread (tried in this order on its first two calls), and runs on
  the faster; every :data:`PROBE_EVERY`-th
  call it tries the other, so that it goes back to one thread when other work takes the cores and
  to the threads when they are free again (:func:`kernel_region`).

The setting (:func:`set_threads`) is the number of threads numba's parallel kernels and the BLAS
libraries use: ``PINFLEX_THREADS`` in the environment when the process starts, otherwise the cores
the process may run on (``os.sched_getaffinity``), at most numba's pool (``NUMBA_NUM_THREADS``).
A worker process given ``k`` cores calls ``set_threads(k)``. numba keeps the count per calling
thread: the setting applies to the thread that calls :func:`set_threads` (the main thread at import).
"""

from __future__ import annotations

import math
import os
import time
from contextlib import contextmanager

import numba
import numpy as np

__all__ = [
    "PARALLEL_WORK",
    "PROBE_EVERY",
    "THREADS_ENV",
    "default_threads",
    "forced_threads",
    "kernel_region",
    "set_threads",
    "threads",
]

THREADS_ENV = "PINFLEX_THREADS"
"""The environment variable that sets the process's threads when :mod:`pinflex` is imported."""

PARALLEL_WORK = {
    "segment_velocity": 10_000,
    "rows_velocity": 100_000,
    "normalwash": 10_000,
    "sections": 64,
}
"""From this much work per call a kernel may run on the process's threads (then the faster of one and
the threads, by its own timings); below it, on one.

The work is target-segment pairs for the Biot-Savart kernels (``segment_velocity``,
``rows_velocity``, ``normalwash``) and sections for the section kernels (``sections``): the sizes
from which two threads were faster than one on an idle 2-core machine (``pinflex bench threads``,
speedups at these sizes 1.09, 1.15, 1.35 and 1.65; the kernels reach 1.6, 1.8, 1.8 and 1.9 at
300,000, 1,000,000, 300,000 pairs and 512 sections). The dictionary may be changed at run time
(a machine with more cores, measured with the same command).
"""

PROBE_EVERY = 64
"""A kernel's size class tries the choice it does not make every this many calls."""

_state = {"threads": 1, "blas": None, "forced": None}
_timing: dict = {}
"""``(kernel, size class) -> [seconds per unit of work on one thread, on the threads, calls]``."""


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - platforms without affinity
        return os.cpu_count() or 1


def default_threads() -> int:
    """The threads the process starts with: ``PINFLEX_THREADS`` or the cores it may use, at most numba's pool.

    Raises
    ------
    ValueError
        ``PINFLEX_THREADS`` is not a positive integer (the message names it and its value).
    """
    text = os.environ.get(THREADS_ENV)
    if text is None or text.strip() == "":
        n = _cores()
    else:
        try:
            n = int(text)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"{THREADS_ENV}={text!r}: the number of threads must be a positive integer")
    return max(1, min(n, numba.config.NUMBA_NUM_THREADS))


def set_threads(n: int | None = None) -> int:
    """Set the threads of the compiled kernels and of BLAS for the process; returns the number set.

    Parameters
    ----------
    n : int, optional
        Threads, at least 1; more than numba's pool (``NUMBA_NUM_THREADS``, fixed when the process
        starts) are cut to the pool. ``None``: :func:`default_threads`.

    Raises
    ------
    ValueError
        ``n`` is not a positive integer.
    """
    if n is None:
        n = default_threads()
    elif isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"threads must be a positive integer, got {n!r}")
    n = int(min(n, numba.config.NUMBA_NUM_THREADS))
    _state["threads"] = n
    _timing.clear()
    numba.set_num_threads(n)
    from threadpoolctl import threadpool_limits

    _state["blas"] = threadpool_limits(limits=n, user_api="blas")
    return n


def threads() -> int:
    """The process's setting (:func:`set_threads`)."""
    return _state["threads"]


def _choose(kernel: str, work: int) -> tuple[int, list | None]:
    if _state["forced"] is not None:
        return _state["forced"], None
    many = _state["threads"]
    if many == 1 or work < PARALLEL_WORK[kernel]:
        return 1, None
    entry = _timing.setdefault((kernel, int(math.log2(work))), [math.nan, math.nan, 0])
    entry[2] += 1
    if math.isnan(entry[1]):  # the threads first: a call met once (a large matrix) is best on them
        return many, entry
    if math.isnan(entry[0]):
        return 1, entry
    parallel = entry[1] < entry[0]
    if entry[2] % PROBE_EVERY == 0:
        parallel = not parallel
    return (many if parallel else 1), entry


@contextmanager
def forced_threads(n: int):
    """Every kernel call inside the block on ``n`` threads (at most numba's pool), whatever its size and timings
    (``pinflex bench threads`` measures the kernels so)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"threads must be a positive integer, got {n!r}")
    before = _state["forced"]
    _state["forced"] = int(min(n, numba.config.NUMBA_NUM_THREADS))
    try:
        yield _state["forced"]
    finally:
        _state["forced"] = before


@contextmanager
def kernel_region(kernel: str, work: int):
    """Run one call of ``kernel`` with ``work`` (:data:`PARALLEL_WORK`'s units) on the threads the policy
    chooses; yields their number (numba's count for the calling thread's next parallel regions).

    Examples
    --------
    >>> with kernel_region("rows_velocity", n_targets * n_segments) as n:  # doctest: +SKIP
    ...     u = rows_velocity_kernel(..., min(n, n_targets))
    """
    n, entry = _choose(kernel, work)
    numba.set_num_threads(n)
    if entry is None:
        yield n
        return
    t0 = time.perf_counter()
    yield n
    rate = (time.perf_counter() - t0) / work
    k = 0 if n == 1 else 1
    entry[k] = rate if math.isnan(entry[k]) else 0.7 * entry[k] + 0.3 * rate


def _set_at_import() -> None:
    """The process's setting when the module is first imported; a bad ``PINFLEX_THREADS`` is reported, not fatal."""
    try:
        set_threads()
    except ValueError as e:
        import warnings

        warnings.warn(f"{e}; using the {_cores()} cores the process may run on", stacklevel=3)
        set_threads(min(_cores(), numba.config.NUMBA_NUM_THREADS))


_set_at_import()
