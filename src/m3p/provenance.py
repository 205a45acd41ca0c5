"""What made a result: the versions of m3p and of the libraries whose rounding an episode can
follow, and the CPU, recorded in every episode's summary (``software``), so that a table can
say which install produced it (another numpy, scipy or numba, or another CPU's vector
instructions, can round differently, and an episode can follow a rounding difference)."""

from __future__ import annotations

import functools
import platform


@functools.lru_cache(maxsize=1)
def software() -> dict:
    """{"m3p", "python", "numpy", "scipy", "numba" (None without it), "machine", "cpu"}."""
    import numpy
    import scipy

    from . import __version__

    try:
        import numba
        numba_version = numba.__version__
    except ImportError:  # pragma: no cover - numba is a dependency
        numba_version = None
    return {"m3p": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "scipy": scipy.__version__, "numba": numba_version, "machine": platform.machine(), "cpu": _cpu()}


def _cpu() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what the platform module says."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
