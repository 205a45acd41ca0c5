"""Global initialization from a laser scan: the distinct good poses of the scan over the map.

Every collision-free position of a grid (``ScanConfig.init_step`` apart) at every heading of a
ring (``init_turn`` apart) is scored by the scan's returns' distances to the nearest wall, each
with a tolerance widened by how far the grid can be off at its range (half a step, and half a
turn times the range), as correlative matchers score a coarse level; the local maxima of that
score over position and heading are the candidates. Each is matched to the scan from its grid
pose (m3p.belief.scan_update: Gauss-Newton, the grid cell its prior) and weighed by the scan's
evidence; those within ``delta_w`` of the best, and those whose items do not tell them from the
best (look-alikes whose residuals happen to weigh less), at distinct places, are the belief's modes.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from ..jit import blocks_in_threads, njit
from ..models.distance_field import read_one
from .initial import _free_grid
from .lookalikes import distinct_places
from .mixture import GaussianMixtureBelief

CANDIDATES = 256  # the coarse score's best local maxima refined (a floor of many look-alikes has more places)


def scan_prior(model, world, ranges, angles, temper: float, delta_w: float) -> GaussianMixtureBelief:
    """The modes of the poses that explain a scan's beams (``ranges`` (K,) m, inf for no
    return, at ``angles`` (K,) rad: :meth:`ScanModel.beams`) in ``world``: each a Gaussian from
    its match, weighed by the scan's evidence tempered by ``temper``; modes lighter than
    ``delta_w`` times the heaviest are dropped unless the scan's items do not tell them apart."""
    cfg = model.cfg
    step, n_turn = float(cfg.init_step), max(1, int(math.ceil(2.0 * math.pi / cfg.init_turn)))
    pts = _free_grid(world, step)
    ranges, angles = np.asarray(ranges, dtype=float), np.asarray(angles, dtype=float)
    if len(pts) == 0 or not np.isfinite(ranges).any():
        return GaussianMixtureBelief.uniform(np.zeros((0, 3)), np.eye(3))
    ths = -math.pi + (np.arange(n_turn) + 0.5) * (2.0 * math.pi / n_turn)
    turn = 2.0 * math.pi / n_turn
    tol = np.hypot(cfg.hit_std, 0.5 * step + 0.5 * np.where(np.isfinite(ranges), ranges, 0.0) * turn)
    score = _coarse_scores(model.field, pts, ths, ranges, angles, tol)
    cand = _local_maxima(score, pts, step)
    means = np.column_stack([pts[cand[:, 0]], ths[cand[:, 1]]])
    covs = np.repeat(np.diag([step ** 2, step ** 2, turn ** 2])[None], len(means), axis=0)
    m, P, gain, *_ = model.update(means, covs, np.zeros(len(means), dtype=np.int64), ranges[None], angles, temper)
    m, P, gain, _, items, _ = model.update(m, P, np.zeros(len(m), dtype=np.int64), ranges[None], angles, temper)
    # a pose the scan's items do not tell from the best is a look-alike however its residuals
    # weigh: kept (light), so that the places the certificate tests hold it
    alike = model.telling(items[None], len(angles))[0] == 0
    keep = np.flatnonzero((gain >= gain.max() + math.log(delta_w)) | alike)
    keep = keep[distinct_places(m[keep], P[keep], -gain[keep])]
    return GaussianMixtureBelief(m[keep], P[keep], gain[keep] - gain[keep].max(), np.zeros(len(keep)),
                                 np.arange(len(keep)))


def _coarse_scores(field, pts, ths, ranges, angles, tol):
    """(P, H) the scan's score at each position (P, 2) and heading (H,)."""
    P, H = len(pts), len(ths)
    out = np.empty((P, H))
    ok = np.isfinite(ranges)
    r, a, t = np.ascontiguousarray(ranges[ok]), np.ascontiguousarray(angles[ok]), np.ascontiguousarray(tol[ok])
    pts, ths = np.ascontiguousarray(pts, dtype=float), np.ascontiguousarray(ths, dtype=float)

    def block(lo, hi):
        _score_block(lo, hi, pts, ths, r, a, t, field.d, field.x0, field.y0, field.resolution, field.cap, out)

    blocks_in_threads(block, P)
    return out


@njit(nogil=True)
def _score_block(lo, hi, pts, ths, r, a, tol, fd, fx0, fy0, fres, fcap, out):
    for p in range(lo, hi):
        for h in range(ths.shape[0]):
            s = 0.0
            for k in range(r.shape[0]):
                th = ths[h] + a[k]
                d, _, _ = read_one(pts[p, 0] + r[k] * math.cos(th), pts[p, 1] + r[k] * math.sin(th), fd, fx0, fy0,
                                   fres, fcap)
                z = d / tol[k]
                s += math.log(math.exp(-0.5 * z * z) + 1e-3)  # a floor: one unmapped return costs at most 7 nats
            out[p, h] = s


def _local_maxima(score, pts, step):
    """(C, 2) (position, heading) indices of the best local maxima of ``score`` (P, H) over the
    grid's neighbours in position and heading (the heading's ring wraps)."""
    ij = np.round((pts - pts.min(axis=0)) / step).astype(np.int64)
    nx, ny = ij.max(axis=0) + 1
    cube = np.full((nx, ny, score.shape[1]), -np.inf)
    cube[ij[:, 0], ij[:, 1]] = score
    top = ndimage.maximum_filter(cube, size=3, mode=("constant", "constant", "wrap"), cval=-np.inf)
    peak = (cube == top) & np.isfinite(cube)
    at = np.full((nx, ny), -1, dtype=np.int64)
    at[ij[:, 0], ij[:, 1]] = np.arange(len(pts))
    px, py, h = np.nonzero(peak)
    p = at[px, py]
    best = np.argsort(-score[p, h], kind="stable")[:CANDIDATES]
    return np.column_stack([p[best], h[best]])
