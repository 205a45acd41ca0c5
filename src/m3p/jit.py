"""numba's ``njit`` and ``vectorize`` with m3p's defaults, and the thread pool the kernels' blocks run on.

Every kernel of m3p is compiled by numba (a dependency); compiled code is cached beside the
source. Each kernel's independent check is a plain numpy reference in ``tests/reference.py``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numba as _numba


def njit(fn=None, **kw):
    """``numba.njit(cache=True, **kw)``."""
    if fn is None:
        return lambda f: njit(f, **kw)
    return _numba.njit(cache=True, **kw)(fn)


def ufunc(signature: str):
    """``numba.vectorize([signature], cache=True)``: a numpy ufunc compiled from a scalar function."""
    return lambda fn: _numba.vectorize([signature], cache=True)(fn).ufunc  # the plain ufunc: numpy's call cost


THREAD_BLOCK = 2048  # items: a batch smaller than two of these runs in the calling thread
_pool = None
_threads = None  # set_threads' choice, or what threads() read first


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def threads() -> int:
    """Threads for the kernels' blocks: set_threads' choice, else the environment's
    M3P_THREADS, else the cores this process may run on (at most 8), read at the first call."""
    global _threads
    if _threads is None:
        env = os.environ.get("M3P_THREADS", "")
        _threads = max(1, int(env)) if env.isdigit() else max(1, min(8, cores()))
    return _threads


def set_threads(n: int) -> None:
    """Use at most n threads (``m3p bench`` gives each of its worker processes its share of
    the cores, so that workers x threads does not exceed them)."""
    global _threads
    _threads = max(1, int(n))


def blocks_in_threads(block, n: int, cut=None) -> list:
    """[block(a, b) for contiguous blocks a:b covering range(n)], the blocks run on a thread
    pool where n is large and there is more than one core (``block`` calls a kernel compiled
    with nogil=True); in order, so that a caller joining them gets what one call would give.
    ``cut(i)``: where a block may start at or before i (items that must share a block)."""
    k = min(threads(), n // THREAD_BLOCK)
    if k < 2:
        return [block(0, n)]
    edges = [n * i // k for i in range(k + 1)]
    if cut is not None:
        edges = sorted({0, n} | {cut(e) for e in edges[1:-1]})
    return list(_thread_pool().map(block, edges[:-1], edges[1:]))


def map_in_threads(fn, items) -> list:
    """[fn(x) for x in items], on a thread pool where there are several items and cores (fn
    spends its time in kernels compiled with nogil=True); in order."""
    items = list(items)
    if len(items) < 2 or threads() < 2:
        return [fn(x) for x in items]
    return list(_thread_pool().map(fn, items))


def _thread_pool():
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=threads(), thread_name_prefix="m3p-kernel")
    return _pool
