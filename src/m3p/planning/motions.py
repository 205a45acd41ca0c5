"""The local motion set: short relative motions in the robot's frame (Active Markov
Localization's, Fox, Burgard and Thrun 1998).

Three turns in place (a quarter either way, a half) and straight moves of ``distances`` m in
``n_directions`` directions, each ending facing its direction. A move is kept where its goal is
free and the grid path to it is not a detour (at most twice the straight distance plus
0.2 m): a relative motion, not a trip to another room. The entropy baseline chooses among
these alone; M3P adds them to its targets' candidates (``PlannerConfig.local_motions``).
"""

from __future__ import annotations

import numpy as np

from ..errors import PlanningError
from ..geometry import se2_compose
from .paths import path_length

DISTANCES = (0.3, 0.6, 1.0)  # m
N_DIRECTIONS = 8


def relative_motions(distances=DISTANCES, n_directions: int = N_DIRECTIONS) -> np.ndarray:
    """(K, 3) the motion set as relative poses (dx, dy, dtheta) in the robot's frame."""
    out = [np.array([0.0, 0.0, np.pi / 2]), np.array([0.0, 0.0, np.pi]), np.array([0.0, 0.0, -np.pi / 2])]
    for a in np.arange(n_directions) * (2 * np.pi / n_directions):
        for r in distances:
            out.append(np.array([r * np.cos(a), r * np.sin(a), a]))
    return np.array(out)


def local_motions(ctx, start, distances=DISTANCES, n_directions: int = N_DIRECTIONS):
    """The feasible motions from ``start`` (x, y, theta): a list of (relative motion (3,),
    goal pose (3,), path (P, 2)). A turn in place is a 1 mm path towards the final heading."""
    start = np.asarray(start, dtype=float)
    search = None
    out = []
    for rel in relative_motions(distances, n_directions):
        goal = se2_compose(start, rel)
        if np.hypot(*rel[:2]) < 1e-9:  # a turn in place
            path = np.array([start[:2], start[:2] + 1e-3 * np.array([np.cos(goal[2]), np.sin(goal[2])])])
        else:
            if not ctx.grid.is_free(*goal[:2]):
                continue
            search = ctx.paths.from_start(start) if search is None else search
            try:
                path = ctx.paths.path(search, goal)
            except PlanningError:
                continue
            if path_length(path) > 2.0 * np.hypot(*rel[:2]) + 0.2:
                continue  # a relative motion, not a detour through another room
        out.append((rel, goal, path))
    return out
