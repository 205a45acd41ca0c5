"""The distance from any point to the nearest of a world's edges: the lidar's likelihood field.

The edges (``World.occluders``: walls, obstacle edges, an occupancy map's cell boundaries) are
drawn into a grid of ``resolution`` m cells and scipy.ndimage's exact Euclidean distance
transform gives each free cell's distance to the nearest drawn one; a point reads it bilinearly
from the cell centres, with its gradient (AMCL precomputes its likelihood field the same way).
Distances are capped at ``cap``: beyond it a return is an outlier whatever the distance.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from ..jit import njit

RESOLUTION = 0.02  # m: the grid's cell (the distances are within about half of it)
MAX_CELLS = 16_000_000  # a larger extent gets coarser cells


class DistanceField:
    """Distances (m) to the edges ``segs`` (K, 4) over ``bounds`` [xmin, ymin, xmax, ymax]
    (padded by ``cap``), capped at ``cap``."""

    def __init__(self, segs, bounds, cap: float = 1.0, resolution: float = RESOLUTION):
        segs = np.asarray(segs, dtype=float).reshape(-1, 4)
        b = np.asarray(bounds, dtype=float)
        area = (b[2] - b[0] + 2 * cap) * (b[3] - b[1] + 2 * cap)
        res = max(float(resolution), math.sqrt(area / MAX_CELLS))
        self.resolution, self.cap = res, float(cap)
        self.x0, self.y0 = float(b[0] - cap), float(b[1] - cap)
        nx = int(math.ceil((b[2] - b[0] + 2 * cap) / res)) + 1
        ny = int(math.ceil((b[3] - b[1] + 2 * cap) / res)) + 1
        drawn = np.zeros((ny, nx), dtype=bool)
        for s in segs:  # points along each edge at a quarter cell: every cell it crosses
            n = int(math.ceil(math.hypot(s[2] - s[0], s[3] - s[1]) / (0.25 * res))) + 1
            t = np.linspace(0.0, 1.0, n)
            ix = np.floor((s[0] + t * (s[2] - s[0]) - self.x0) / res).astype(np.int64)
            iy = np.floor((s[1] + t * (s[3] - s[1]) - self.y0) / res).astype(np.int64)
            ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            drawn[iy[ok], ix[ok]] = True
        d = ndimage.distance_transform_edt(~drawn) * res if drawn.any() else np.full(drawn.shape, cap)
        self.d = np.ascontiguousarray(np.minimum(d, cap))

    def at(self, points):
        """(N,) distances of points (N, 2) and (N, 2) their gradients."""
        p = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
        d, g = np.empty(len(p)), np.empty((len(p), 2))
        _read(p, self.d, self.x0, self.y0, self.resolution, self.cap, d, g)
        return d, g


@njit
def _read(p, grid, x0, y0, res, cap, d, g):
    for i in range(p.shape[0]):
        d[i], g[i, 0], g[i, 1] = read_one(p[i, 0], p[i, 1], grid, x0, y0, res, cap)


@njit(nogil=True, inline="always")
def read_one(x, y, grid, x0, y0, res, cap):
    """(distance, d/dx, d/dy) at (x, y), bilinear between cell centres; ``cap`` and a zero
    gradient off the grid."""
    u, v = (x - x0) / res - 0.5, (y - y0) / res - 0.5
    i, j = int(math.floor(u)), int(math.floor(v))
    ny, nx = grid.shape
    if i < 0 or j < 0 or i + 1 >= nx or j + 1 >= ny:
        return cap, 0.0, 0.0
    fx, fy = u - i, v - j
    a, b, c, e = grid[j, i], grid[j, i + 1], grid[j + 1, i], grid[j + 1, i + 1]
    val = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + e * fx) * fy
    gx = ((b - a) * (1 - fy) + (e - c) * fy) / res
    gy = ((c - a) * (1 - fx) + (e - b) * fx) / res
    return val, gx, gy
