"""exp, log, log1p and arctan2 from the C library, as numpy ufuncs, for m3p's numpy code.

numpy may call its own SIMD versions of these: on a CPU with AVX-512, numpy 2's differ from
the C library's in the last bit for a few arguments in a hundred (sin, cos, sqrt and hypot
agree), so an episode would depend on the CPU it ran on. These are numpy ufuncs compiled from
the C library's functions (the ones m3p's kernels call), governed by numpy's errstate. Each is
built at its first use (loading one from numba's cache takes some 70 ms), so that importing m3p
does not pay for them; a tracker builds them all (:func:`load`), so that no replan does.
Python's ``math`` calls the same C functions, for constants.
"""

from __future__ import annotations

import math

from .jit import ufunc


def _exp(x):
    return math.exp(x)


def _log(x):
    return math.log(x)


def _log1p(x):
    return math.log1p(x)


def _arctan2(y, x):
    return math.atan2(y, x)


_FUNCTIONS = {"exp": (_exp, "float64(float64)"), "log": (_log, "float64(float64)"),
              "log1p": (_log1p, "float64(float64)"), "arctan2": (_arctan2, "float64(float64, float64)")}


def __getattr__(name):
    if name not in _FUNCTIONS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    scalar, signature = _FUNCTIONS[name]
    scalar.__name__ = name  # numpy's warnings name the ufunc: "divide by zero encountered in log"
    fn = ufunc(signature)(scalar)
    globals()[name] = fn
    return fn


def load() -> None:
    """Build the four now."""
    for name in _FUNCTIONS:
        if name not in globals():
            __getattr__(name)
