"""Paths that keep a berth from the walls where they can (M3P's grid paths).

A path on the free grid keeps ``robot_radius + clearance_margin`` (1.5 cm) from every wall, and
shortest paths hug walls and wrap door jambs; a robot that follows a mode's estimate is off by
that estimate's error, 2-3 cm a few metres after it last saw a landmark, and pure pursuit cuts
corners. Two of the three first contacts of the building and 8 x 8 rooms benchmarks were the
robot, 2.2-2.4 std from its mode's mean, grazing a wall at a path's corner with 2.4-3 cm of
clearance (one after hugging a 0.7 m corridor's wall for 3 m). Here each candidate's path keeps
a berth, ``path_berth`` plus ``berth_sigmas`` times its mode's position std (the larger
eigenvalue's root), rounded up to BERTH_STEP and at most MAX_BERTH, beyond the clearance margin
wherever that is nearly free: the search charges a metre within the berth's zone as
``berth_cost`` metres of open floor (:class:`~m3p.planning.paths.GridPlanner`), as a costmap's
inflation layer does, so the path enters the zone where it must (a narrow door, a target by a
wall) or where keeping out costs more than that. One grid per berth is built per context, on
first use (a bool per cell). The third contact is not this: 8 m of a blind corridor at full
speed, the mode's std across it growing from 2.4 to 6 cm on the way (the berth is the std at
the start).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import PlanningError

BERTH_STEP = 0.01  # m: berths are rounded up to this, so few grids are built
MAX_BERTH = 0.1  # m


def berth_for(cov, path_berth: float, sigmas: float) -> float:
    """The berth (m, beyond the clearance margin) of a mode with covariance ``cov`` (3, 3)."""
    sd = math.sqrt(max(float(np.linalg.eigvalsh(np.asarray(cov)[:2, :2])[-1]), 0.0))
    b = path_berth + sigmas * sd
    return min(MAX_BERTH, math.ceil(b / BERTH_STEP - 1e-9) * BERTH_STEP) if b > 0 else 0.0


def berth_planner(ctx, cov):
    """The grid planner of a mode with covariance ``cov``: with its berth, or the margin's."""
    b = berth_for(cov, ctx.cfg.path_berth, ctx.cfg.berth_sigmas)
    return ctx.paths_with_berth(b) if b > 0 else ctx.paths


def grid_paths(planner, start, poses) -> list:
    """The path from ``start`` to each of ``poses`` (K, >=2), one search serving all; None
    where there is none (the start or the goal not in free space, or no way through)."""
    try:
        search = planner.from_start(start, poses)
    except PlanningError:
        return [None] * len(poses)
    out = []
    for pose in poses:
        try:
            out.append(planner.path(search, pose))
        except PlanningError:
            out.append(None)
    return out
