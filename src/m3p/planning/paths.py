"""Collision-free paths in the plane: RRT* through OMPL's Python bindings (the only module that
imports OMPL), and a grid-search planner behind the same interface.

RRT* stops on an iteration count (a termination callable), with a wall-clock cap only as a
safety net, so runs repeat. OMPL hands out seeds to every new sampler from one process-wide
generator; resetting it (RNG.setSeed) before each call from the episode's planner stream makes a
call's result depend on its inputs and seed only, whatever ran before it in the process.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..config import PlannerConfig
from ..errors import PlanningError
from ..jit import njit
from .grid_search import goal_search

_ompl = None


def _load_ompl():
    global _ompl
    if _ompl is None:
        from ompl import base as ob, geometric as og, util as ou

        ou.setLogLevel(ou.LogLevel.LOG_NONE)  # reseeding after the first RNG logs an error
        _ompl = (ob, og, ou)
    return _ompl


class FreeGrid:
    """Conservative occupancy for planning: a cell is free when every point of it keeps
    robot_radius + margin from everything (exact clearance at its centre minus half a diagonal)."""

    def __init__(self, world, resolution: float, margin: float):
        mask, origin, res = world.free_mask_grid(resolution, margin)
        self.mask = mask
        self.origin = origin
        self.res = res
        self.nx, self.ny = mask.shape
        self._flat = None  # pure-Python lookups for OMPL's callback, built on first use
        self._regions = None  # connected free regions, labelled on first use (components)

    def components(self, xy) -> np.ndarray:
        """(N,) the connected region of the free grid (8-connected; a label from 1) of each point
        (N, >=2), or of the free cell nearest it: points in different regions cannot reach
        each other. Computed on first use."""
        if self._regions is None:
            from scipy import ndimage

            labels, _ = ndimage.label(self.mask, structure=np.ones((3, 3)))
            if labels.any():
                _, near = ndimage.distance_transform_edt(labels == 0, return_indices=True)
                labels = labels[tuple(near)]
            self._regions = labels
        xy = np.asarray(xy, dtype=float)
        ix = np.clip(((xy[:, 0] - self.origin[0]) / self.res).astype(np.int64), 0, self.nx - 1)
        iy = np.clip(((xy[:, 1] - self.origin[1]) / self.res).astype(np.int64), 0, self.ny - 1)
        return self._regions[ix, iy]

    def is_free(self, x: float, y: float) -> bool:
        ix = int((x - self.origin[0]) / self.res)
        iy = int((y - self.origin[1]) / self.res)
        if ix < 0 or iy < 0 or ix >= self.nx or iy >= self.ny:
            return False
        return bool(self.mask[ix, iy])

    def validity_checker(self):
        """is_free as a closure over a Python list (OMPL calls it per state: no numpy there)."""
        if self._flat is None:
            self._flat = self.mask.ravel().tolist()
        flat, ox, oy, res, nx, ny = self._flat, self.origin[0], self.origin[1], self.res, self.nx, self.ny

        def free(x, y):
            ix, iy = int((x - ox) / res), int((y - oy) / res)
            return 0 <= ix < nx and 0 <= iy < ny and flat[ix * ny + iy]

        return free

    def free_many(self, xy) -> np.ndarray:
        xy = np.atleast_2d(xy)
        ix = np.floor((xy[:, 0] - self.origin[0]) / self.res).astype(np.int64)
        iy = np.floor((xy[:, 1] - self.origin[1]) / self.res).astype(np.int64)
        ok = (ix >= 0) & (iy >= 0) & (ix < self.nx) & (iy < self.ny)
        out = np.zeros(len(xy), dtype=bool)
        out[ok] = self.mask[ix[ok], iy[ok]]
        return out

    def nearest_free(self, xy, max_dist: float = 0.3):
        """The centre of the nearest free cell within max_dist of xy, or None."""
        ix = int((xy[0] - self.origin[0]) / self.res)
        iy = int((xy[1] - self.origin[1]) / self.res)
        k = int(max_dist / self.res) + 1
        x0, x1 = max(ix - k, 0), min(ix + k + 1, self.nx)
        y0, y1 = max(iy - k, 0), min(iy + k + 1, self.ny)
        sub = self.mask[x0:x1, y0:y1]
        if not sub.any():
            return None
        gi, gj = np.nonzero(sub)
        cx = self.origin[0] + (gi + x0 + 0.5) * self.res
        cy = self.origin[1] + (gj + y0 + 0.5) * self.res
        d = np.hypot(cx - xy[0], cy - xy[1])
        b = int(np.argmin(d))
        return None if d[b] > max_dist else np.array([cx[b], cy[b]])

    def segment_free(self, a, b) -> bool:
        n = max(2, int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / (0.5 * self.res))) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        return bool(self.free_many(a[None] * (1 - t) + b[None] * t).all())


def _endpoints(grid, start, goal):
    s = np.asarray(start, dtype=float)[:2]
    g = np.asarray(goal, dtype=float)[:2]
    prefix = []
    if not grid.is_free(*s):
        s2 = grid.nearest_free(s)
        if s2 is None:
            raise PlanningError("start is not in free space")
        prefix, s = [s], s2
    if not grid.is_free(*g):
        raise PlanningError("goal is not in free space")
    return s, g, prefix


def rrt_star(grid: FreeGrid, bounds, start, goal, *, seed: int, iterations: int, wall_cap: float,
             extend: float, goal_tol: float = 0.03):
    """RRT* from start to goal (xy). Returns the simplified polyline (P, 2) or raises
    PlanningError. ``seed`` resets OMPL's seed generator for this call."""
    ob, og, ou = _load_ompl()
    s, g, prefix = _endpoints(grid, start, goal)
    if grid.segment_free(s, g):  # the straight line is optimal
        return np.array(prefix + [s, g])
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    space = ob.RealVectorStateSpace(2)
    bd = ob.RealVectorBounds(2)
    bd.setLow(0, float(bounds[0]))
    bd.setLow(1, float(bounds[1]))
    bd.setHigh(0, float(bounds[2]))
    bd.setHigh(1, float(bounds[3]))
    space.setBounds(bd)
    si = ob.SpaceInformation(space)
    is_free = grid.validity_checker()
    si.setStateValidityChecker(lambda st: is_free(st[0], st[1]))
    extent = float(np.hypot(bounds[2] - bounds[0], bounds[3] - bounds[1]))
    si.setStateValidityCheckingResolution(min(0.5, 0.5 * grid.res / extent))
    si.setup()
    a = space.allocState()
    a[0], a[1] = float(s[0]), float(s[1])
    b = space.allocState()
    b[0], b[1] = float(g[0]), float(g[1])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(a, b, goal_tol)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.RRTstar(si)
    planner.setRange(float(extend))
    planner.setProblemDefinition(pdef)
    planner.setup()
    t_end = time.monotonic() + wall_cap

    def done():  # OMPL evaluates this many times per iteration: count real iterations
        return planner.numIterations() >= iterations or time.monotonic() > t_end

    planner.solve(ob.PlannerTerminationCondition(done))
    if not pdef.hasExactSolution():
        raise PlanningError(f"RRT* found no path in {iterations} iterations")
    path = pdef.getSolutionPath()
    og.PathSimplifier(si).reduceVertices(path)
    pts = np.array([[path.getState(k)[0], path.getState(k)[1]] for k in range(path.getStateCount())])
    pts = _shortcut(grid, pts)
    pts[-1] = g
    return np.array(prefix + list(pts))


def _shortcut(grid, pts):
    """Deterministic greedy shortcutting: from each kept vertex jump to the farthest visible
    one (compiled: later vertices tested from the last down, each segment until its first
    blocked sample)."""
    pts = np.asarray(pts, dtype=float)
    keep = _shortcut_kernel(grid.mask, float(grid.origin[0]), float(grid.origin[1]), float(grid.res),
                            np.ascontiguousarray(pts[:, :2]))
    return pts[keep]


@njit
def _shortcut_kernel(mask, ox, oy, res, pts):
    """The indices of the vertices :func:`_shortcut` keeps, with the same sample points."""
    n_pts = pts.shape[0]
    keep = np.empty(n_pts, dtype=np.int64)
    keep[0] = 0
    n_keep = 1
    i = 0
    while i < n_pts - 1:
        j = i + 1
        for k in range(n_pts - 1, i + 1, -1):
            if _segment_free(mask, ox, oy, res, pts[i, 0], pts[i, 1], pts[k, 0], pts[k, 1]):
                j = k
                break
        keep[n_keep] = j
        n_keep += 1
        i = j
    return keep[:n_keep]


@njit
def _segment_free(mask, ox, oy, res, ax, ay, bx, by):
    """FreeGrid.segment_free, sample for sample (t as np.linspace gives it, its end exactly 1)."""
    n = max(2, int(math.ceil(math.hypot(bx - ax, by - ay) / (0.5 * res))) + 1)
    step = 1.0 / (n - 1)
    nx, ny = mask.shape
    for k in range(n):
        t = 1.0 if k == n - 1 else k * step
        ix = int(math.floor((ax * (1 - t) + bx * t - ox) / res))
        iy = int(math.floor((ay * (1 - t) + by * t - oy) / res))
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny or not mask[ix, iy]:
            return False
    return True


def path_length(pts) -> float:
    pts = np.asarray(pts)
    return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0


NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))  # by column index


def grid_graph(free, res: float):
    """The 8-connected graph of the free cells (cell index ix * ny + iy; an edge where both
    cells are free, weighted by its length) as a canonical CSR matrix: columns ascending in
    every row, the form scipy gives a COO matrix after summing duplicates, built row by row
    without the COO triplets (on a 1,000 m^2 floor at 2 cm they took 1 GB)."""
    import scipy.sparse as sp

    nx, ny = free.shape
    N = nx * ny
    itype = np.int32 if 8 * N < 2**31 else np.int64  # scipy's choice for this size
    cols = np.full((nx, ny, len(NEIGHBOURS)), -1, dtype=itype)
    wts = np.array([res * np.hypot(dx, dy) for dx, dy in NEIGHBOURS])
    idx = np.arange(N, dtype=itype).reshape(nx, ny)
    for k, (dx, dy) in enumerate(NEIGHBOURS):
        a = (slice(max(0, -dx), nx - max(0, dx)), slice(max(0, -dy), ny - max(0, dy)))
        b = (slice(max(0, dx), nx - max(0, -dx)), slice(max(0, dy), ny - max(0, -dy)))
        cols[a + (k,)] = np.where(free[a] & free[b], idx[b], -1)
    cols = cols.reshape(N, len(NEIGHBOURS))
    ok = cols >= 0
    indptr = np.zeros(N + 1, dtype=itype)
    np.cumsum(ok.sum(axis=1), out=indptr[1:])
    data = np.broadcast_to(wts, ok.shape)[ok]
    return sp.csr_matrix((data, cols[ok], indptr), shape=(N, N))


NO_ZONE = np.zeros((0, 0), dtype=bool)


class GridPlanner:
    """Shortest 8-connected paths over the free grid, then shortcut. One search per start gives
    the path and its length to every goal at once: the compiled A* towards given goals
    (:mod:`m3p.planning.grid_search`), else scipy.sparse.csgraph.dijkstra.

    With ``berth`` (a FreeGrid of a wider margin, :mod:`m3p.planning.berth`) the compiled search
    charges ``zone_cost`` per metre in the zone between the two grids, so a path keeps the berth
    wherever a detour of up to that many times is available and enters the zone only where it
    must (a narrow door, a target by a wall); each run of the path inside the berth is then
    shortcut on the berth grid, each run in the zone on the margin grid. Distances are then
    costs, not lengths. Without numba a berth is ignored (scipy's search, the margin alone)."""

    def __init__(self, grid: FreeGrid, berth: FreeGrid | None = None,
                 zone_cost: float = PlannerConfig.berth_cost):
        self.grid = grid
        self.berth = berth
        self.zone_cost = float(zone_cost)
        self.zone = NO_ZONE if berth is None else grid.mask & ~berth.mask
        self._graph = None

    @property
    def graph(self):
        """The grid's CSR graph for scipy's Dijkstra, built on first use (M3P's compiled searches
        read the mask itself; on a 1,000 m^2 floor the graph holds 18 M edges)."""
        if self._graph is None:
            self._graph = grid_graph(self.grid.mask, self.grid.res)
        return self._graph

    def cell(self, xy):
        g = self.grid
        ix = int(np.clip((xy[0] - g.origin[0]) / g.res, 0, g.nx - 1))
        iy = int(np.clip((xy[1] - g.origin[1]) / g.res, 0, g.ny - 1))
        return ix * g.ny + iy

    def cells(self, xy):
        """Vectorised :meth:`cell` for (N, >=2) points."""
        g = self.grid
        xy = np.asarray(xy, dtype=float)
        ix = np.clip(((xy[:, 0] - g.origin[0]) / g.res).astype(np.int64), 0, g.nx - 1)
        iy = np.clip(((xy[:, 1] - g.origin[1]) / g.res).astype(np.int64), 0, g.ny - 1)
        return ix * g.ny + iy

    def from_start(self, start, goals=None):
        """Dijkstra from start: (distances to every cell, predecessors, start used, prefix).

        With ``goals`` (K, >=2) the compiled search (:mod:`m3p.planning.grid_search`) stops once
        every goal is settled and the cells it did not settle read inf; its distances are the
        unbounded search's, its paths as short (ties may keep another). Without goals, scipy's
        Dijkstra over the whole grid."""
        from scipy.sparse.csgraph import dijkstra

        s = np.asarray(start, dtype=float)[:2]
        prefix = []
        if not self.grid.is_free(*s):
            s2 = self.grid.nearest_free(s)
            if s2 is None:
                raise PlanningError("start is not in free space")
            prefix, s = [s], s2
        src = self.cell(s)
        if goals is not None and len(goals):
            g = np.asarray(goals, dtype=float)[:, :2]
            g = g[self.grid.free_many(g)]
            dist, pred = goal_search(self.grid.mask, float(self.grid.res), src, self.cells(g), self.zone,
                                     self.zone_cost)
            return dist, pred, s, prefix
        dist, pred = dijkstra(self.graph, indices=src, return_predecessors=True)
        return dist, pred, s, prefix

    def path(self, search, goal):
        dist, pred, s, prefix = search
        g = np.asarray(goal, dtype=float)[:2]
        if not self.grid.is_free(*g):
            raise PlanningError("goal is not in free space")
        c = self.cell(g)
        if not np.isfinite(dist[c]):
            raise PlanningError("no path to the goal")
        cells = [c]
        while pred[cells[-1]] >= 0:
            cells.append(int(pred[cells[-1]]))
        cells = np.array(cells[::-1])
        gr = self.grid
        xy = np.column_stack([gr.origin[0] + (cells // gr.ny + 0.5) * gr.res,
                              gr.origin[1] + (cells % gr.ny + 0.5) * gr.res])
        pts = np.vstack([s, xy[1:-1], g]) if len(xy) > 2 else np.vstack([s, g])
        if self.berth is None:
            return np.array(prefix + list(_shortcut(gr, pts)))
        return np.array(prefix + list(self._shortcut_runs(pts)))

    def _shortcut_runs(self, pts):
        """Shortcut each run of vertices inside the berth on the berth grid, each run in the
        zone on the margin grid; a run starts at the last vertex of the run before it."""
        in_zone = self.zone.ravel()[self.cells(pts)]
        cut = np.flatnonzero(in_zone[1:] != in_zone[:-1]) + 1  # first vertex of each later run
        starts = np.concatenate([[0], cut - 1])
        ends = np.concatenate([cut, [len(pts)]])
        out = [pts[:1]]
        for a, b, z in zip(starts, ends, in_zone[np.concatenate([[0], cut])]):
            out.append(_shortcut(self.grid if z else self.berth, pts[a:b])[1:])
        return np.vstack(out)
