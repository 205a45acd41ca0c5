import os
import tempfile

import numpy as np
import pytest

# every test run gets its own cache directory unless one is given
os.environ.setdefault("M3P_CACHE_DIR", os.path.join(tempfile.gettempdir(), "m3p-test-cache"))

from m3p.config import Config  # noqa: E402
from m3p.world import load_world  # noqa: E402


@pytest.fixture(scope="session")
def maze():
    return load_world("maze")


@pytest.fixture(scope="session")
def cfg():
    return Config()


def numerical_jacobian(fn, x, eps=1e-6, wrap_out=()):
    """Central differences; output components in wrap_out are angle-wrapped differences."""
    from m3p.geometry import angle_diff

    x = np.asarray(x, dtype=float)
    f0 = np.asarray(fn(x))
    J = np.zeros((f0.size, x.size))
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        fp, fm = np.asarray(fn(x + d)), np.asarray(fn(x - d))
        diff = fp - fm
        for k in wrap_out:
            diff[k] = angle_diff(fp[k], fm[k])
        J[:, i] = diff / (2 * eps)
    return J
