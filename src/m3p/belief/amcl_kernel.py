"""AMCL's likelihood field over particles x beams, compiled (nav2_amcl's LikelihoodFieldModel).

Each particle's weight is multiplied by ``1 + sum over beams of pz^3``, where ``pz = z_hit *
exp(-d^2 / (2 sigma_hit^2)) + z_rand / range_max`` and ``d`` is the return's distance to the
nearest wall (capped at ``laser_likelihood_max_dist``); a beam without a return is skipped.
The cube is AMCL's own heuristic (its comment: "a hack", for the beams are not independent);
the baseline keeps it, for that is what a Nav2 user runs.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import blocks_in_threads, njit
from ..models.distance_field import read_one


def likelihood(particles, ranges, angles, field, z_hit: float, z_rand: float, sigma_hit: float,
               range_max: float) -> np.ndarray:
    """(N,) each particle's (N, 3) factor for one scan: ranges (K,) (inf: no return) at angles (K,)."""
    particles = np.ascontiguousarray(particles, dtype=float)
    ranges = np.ascontiguousarray(ranges, dtype=float)
    angles = np.ascontiguousarray(angles, dtype=float)
    out = np.empty(len(particles))
    consts = (float(z_hit), float(z_rand) / float(range_max), 2.0 * float(sigma_hit) ** 2, float(range_max))

    def block(a, b):
        _likelihood(a, b, particles, ranges, angles, consts, field.d, field.x0, field.y0, field.resolution,
                    field.cap, out)

    blocks_in_threads(block, len(particles))
    return out


@njit(nogil=True)
def _likelihood(a, b, particles, ranges, angles, consts, fd, fx0, fy0, fres, fcap, out):
    z_hit, rand_term, denom, range_max = consts
    for i in range(a, b):
        x, y, th = particles[i, 0], particles[i, 1], particles[i, 2]
        p = 1.0
        for k in range(ranges.shape[0]):
            r = ranges[k]
            if not (r < range_max):  # no return (AMCL skips max-range readings and nan)
                continue
            d, _, _ = read_one(x + r * math.cos(th + angles[k]), y + r * math.sin(th + angles[k]), fd, fx0, fy0, fres,
                               fcap)
            pz = z_hit * math.exp(-(d * d) / denom) + rand_term
            p += pz * pz * pz
        out[i] = p
