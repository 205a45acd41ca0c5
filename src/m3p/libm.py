"""exp, log, log1p and arctan2 as m3p's compiled kernels compute them, for the numpy paths
that must agree with a kernel to the bit.

A kernel compiled by numba calls the C library's functions (libm). numpy may call its own SIMD
versions instead: on a CPU with AVX-512, numpy 2's exp, log, log1p and arctan2 differ from
libm's in the last bit for a few arguments in a hundred (sin, cos, sqrt and hypot agree). A
numpy twin computing with those would drift from its kernel by an ulp, and an episode would
depend on which of the two ran. Where numba is installed these are numpy ufuncs compiled from
the C library's functions, so the two paths agree on any CPU; without numba, numpy's own
(there is no kernel to agree with). numpy's errstate governs them as it does numpy's.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import ufunc


@ufunc("float64(float64)")
def exp(x):
    return math.exp(x)


@ufunc("float64(float64)")
def log(x):
    return math.log(x)


@ufunc("float64(float64)")
def log1p(x):
    return math.log1p(x)


@ufunc("float64(float64, float64)")
def arctan2(y, x):
    return math.atan2(y, x)


if exp is None:  # no numba
    exp, log, log1p, arctan2 = np.exp, np.log, np.log1p, np.arctan2
