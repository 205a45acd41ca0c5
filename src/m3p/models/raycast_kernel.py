"""Ray casting against a world's edges, compiled: the lidar's expected ranges.

The edges (walls, obstacle edges and an occupancy map's cell boundaries: ``World.occluders``)
are binned into a grid of square cells, each listing the edges whose bounding box touches it; a
ray walks the cells it crosses in order (Amanatides and Woo's traversal) and stops in the first
cell where its nearest crossing lies, so a beam costs the cells it crosses, not the map's edges.
The ranges are exact (the edges', not a raster's). Its plain reference is ``tests/reference.py``'s
``cast_rays`` (every edge against every ray).
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import blocks_in_threads, njit

CELL = 0.25  # m: the grid's cell (a few map edges each; an 8 m beam crosses about 50)


class EdgeGrid:
    """The edges ``segs`` (K, 4) [x1, y1, x2, y2] binned into cells of ``cell`` m covering them
    and the ``bounds`` [xmin, ymin, xmax, ymax]."""

    def __init__(self, segs, bounds, cell: float = CELL):
        segs = np.ascontiguousarray(np.asarray(segs, dtype=float).reshape(-1, 4))
        ends = np.concatenate([segs[:, :2], segs[:, 2:], np.asarray(bounds, dtype=float).reshape(2, 2)])
        lo, hi = ends.min(axis=0), ends.max(axis=0)
        self.cell = float(cell)
        self.x0, self.y0 = float(lo[0] - cell), float(lo[1] - cell)  # a free cell's margin all round
        self.nx = int(math.ceil((hi[0] - self.x0) / cell)) + 2
        self.ny = int(math.ceil((hi[1] - self.y0) / cell)) + 2
        self.segs = segs
        self.start, self.idx = _bin_edges(segs, self.x0, self.y0, self.cell, self.nx, self.ny)

    def cast(self, poses, angles, range_max: float) -> np.ndarray:
        """(N, K) the distance (m) from each pose (N, 3) along each beam angle (K,) (rad, in the
        pose's frame) to the first edge, inf where none is within ``range_max``."""
        poses = np.ascontiguousarray(np.asarray(poses, dtype=float).reshape(-1, 3))
        angles = np.ascontiguousarray(np.asarray(angles, dtype=float).reshape(-1))
        N, K = len(poses), len(angles)
        out = np.empty((N, K))

        def block(a, b):
            _cast_block(a, b, poses, angles, float(range_max), self.x0, self.y0, self.cell, self.nx, self.ny,
                        self.start, self.idx, self.segs, out)

        blocks_in_threads(block, N * K)
        return out


@njit
def _bin_edges(segs, x0, y0, cell, nx, ny):
    """CSR lists of the edges in each cell (cell = iy * nx + ix): (start (cells + 1,), idx)."""
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for j in range(segs.shape[0]):
        i0, i1, j0, j1 = _box(segs[j], x0, y0, cell, nx, ny)
        for iy in range(j0, j1 + 1):
            for ix in range(i0, i1 + 1):
                start[iy * nx + ix + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start.copy()
    idx = np.empty(start[-1], dtype=np.int64)
    for j in range(segs.shape[0]):
        i0, i1, j0, j1 = _box(segs[j], x0, y0, cell, nx, ny)
        for iy in range(j0, j1 + 1):
            for ix in range(i0, i1 + 1):
                idx[fill[iy * nx + ix]] = j
                fill[iy * nx + ix] += 1
    return start, idx


@njit
def _box(s, x0, y0, cell, nx, ny):
    """The cells (ix0, ix1, iy0, iy1, inclusive) that edge s's bounding box touches."""
    i0 = max(int(math.floor((min(s[0], s[2]) - x0) / cell - 1e-9)), 0)
    i1 = min(int(math.floor((max(s[0], s[2]) - x0) / cell + 1e-9)), nx - 1)
    j0 = max(int(math.floor((min(s[1], s[3]) - y0) / cell - 1e-9)), 0)
    j1 = min(int(math.floor((max(s[1], s[3]) - y0) / cell + 1e-9)), ny - 1)
    return i0, i1, j0, j1


@njit(nogil=True)
def _cast_block(a, b, poses, angles, rmax, x0, y0, cell, nx, ny, start, idx, segs, out):
    K = angles.shape[0]
    for f in range(a, b):
        i, k = f // K, f % K
        out[i, k] = _cast_one(poses[i, 0], poses[i, 1], poses[i, 2] + angles[k], rmax, x0, y0, cell, nx, ny,
                              start, idx, segs)


@njit(nogil=True)
def _cast_one(px, py, th, rmax, x0, y0, cell, nx, ny, start, idx, segs):
    """The first edge along one ray, or inf beyond ``rmax`` (or where the ray starts off the grid)."""
    dx, dy = math.cos(th), math.sin(th)
    gx, gy = (px - x0) / cell, (py - y0) / cell
    ix, iy = int(math.floor(gx)), int(math.floor(gy))
    if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
        return math.inf
    step_x = 1 if dx > 0.0 else -1
    step_y = 1 if dy > 0.0 else -1
    # the distance along the ray to the next vertical and horizontal cell boundary
    t_x = ((ix + (1 if dx > 0.0 else 0)) - gx) * cell / dx if dx != 0.0 else math.inf
    t_y = ((iy + (1 if dy > 0.0 else 0)) - gy) * cell / dy if dy != 0.0 else math.inf
    d_x = cell / abs(dx) if dx != 0.0 else math.inf
    d_y = cell / abs(dy) if dy != 0.0 else math.inf
    best = math.inf
    while True:
        c = iy * nx + ix
        for j in range(start[c], start[c + 1]):
            t = _ray_edge(px, py, dx, dy, segs[idx[j]])
            if t < best:
                best = t
        t_exit = min(t_x, t_y)
        if best <= t_exit:  # a crossing beyond this cell lies in a later cell, which lists its edge
            return best if best <= rmax else math.inf
        if t_exit > rmax:
            return math.inf
        if t_x < t_y:
            ix += step_x
            t_x += d_x
        else:
            iy += step_y
            t_y += d_y
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
            return math.inf


@njit(nogil=True, inline="always")
def _ray_edge(px, py, dx, dy, s):
    """The distance along the unit ray (px, py) + t (dx, dy) to the edge s, inf if it misses
    (or runs parallel to it)."""
    svx, svy = s[2] - s[0], s[3] - s[1]
    qx, qy = s[0] - px, s[1] - py
    den = dx * svy - dy * svx
    if abs(den) < 1e-14:
        return math.inf
    t = (qx * svy - qy * svx) / den
    u = (qx * dy - qy * dx) / den
    if t >= 0.0 and u >= 0.0 and u <= 1.0:
        return t
    return math.inf
