"""exp, log, log1p and arctan2 as m3p's compiled kernels compute them, for the numpy paths
that must agree with a kernel to the bit.

A kernel compiled by numba calls the C library's functions (libm). numpy may call its own SIMD
versions instead: on a CPU with AVX-512, numpy 2's exp, log, log1p and arctan2 differ from
libm's in the last bit for a few arguments in a hundred (sin, cos, sqrt and hypot agree). A
numpy twin computing with those would drift from its kernel by an ulp, and an episode would
depend on which of the two ran. Where numba is installed these are numpy ufuncs compiled from
the C library's functions, so the two paths agree on any CPU; without numba, numpy's own
(there is no kernel to agree with). numpy's errstate governs them as it does numpy's. Each is
built at its first use (loading one from numba's cache takes some 70 ms), so that importing
m3p does not pay for them; a tracker builds them all (:func:`load`), so that no replan does.
Python's ``math`` calls the same C functions, for constants.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import ufunc


def _exp(x):
    return math.exp(x)


def _log(x):
    return math.log(x)


def _log1p(x):
    return math.log1p(x)


def _arctan2(y, x):
    return math.atan2(y, x)


_FUNCTIONS = {"exp": (_exp, "float64(float64)", np.exp), "log": (_log, "float64(float64)", np.log),
              "log1p": (_log1p, "float64(float64)", np.log1p),
              "arctan2": (_arctan2, "float64(float64, float64)", np.arctan2)}


def __getattr__(name):
    if name not in _FUNCTIONS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    scalar, signature, numpy_own = _FUNCTIONS[name]
    scalar.__name__ = name  # numpy's warnings name the ufunc: "divide by zero encountered in log"
    fn = ufunc(signature)(scalar) or numpy_own
    globals()[name] = fn
    return fn


def load() -> None:
    """Build the four now."""
    for name in _FUNCTIONS:
        if name not in globals():
            __getattr__(name)
