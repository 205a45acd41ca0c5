"""numba's ``njit`` where numba is installed (it is a dependency of m3p), or nothing.

Each compiled kernel in m3p has a numpy twin that the tests hold equal to it; without numba the
callers take the numpy path (``available()`` is False) and the decorator leaves the plain
Python function, which nothing calls in a hot loop. Compiled code is cached beside the source.
"""

from __future__ import annotations

try:
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _numba = None


def available() -> bool:
    return _numba is not None


def njit(fn=None, **kw):
    """``numba.njit(cache=True, **kw)``, or the function unchanged without numba."""
    if fn is None:
        return lambda f: njit(f, **kw)
    if _numba is None:
        return fn
    return _numba.njit(cache=True, **kw)(fn)
