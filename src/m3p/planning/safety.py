"""Collisions of the modes a plan was not made on.

A belief wider than ``max_planning_modes`` is planned on its heaviest modes only, so a candidate's
rollouts price collisions for those alone; in a floor of look-alike rooms the robot may well be
one of the others, and a plan made on the heaviest drove it into walls that only the others
have. ``replan_reason`` already watches every mode for a collision within
``collision_check_steps``; here each candidate is priced the same way at the plan: its own mode
follows its path noise-free (as in the counting estimate), every other mode makes the same
motion from its own pose, and a mode that hits an obstacle at step T costs its weight times
c_fail / T, as in the rollouts.
"""

from __future__ import annotations

import numpy as np

from .policy import drive_alongside


def unplanned_collisions(own_means, means, weights, paths, controller, motion, world, *, steps: int,
                         c_fail: float):
    """For C candidates (own_means (C, 3), paths C rows) and the unplanned modes (means (U, 3),
    weights (U,)): (penalty (C,), collision_prob (C,)), the sums over the modes of weight times
    c_fail / T, and of weight, for the modes that hit an obstacle at step T <= ``steps``."""
    C, U = len(own_means), len(means)
    hit_at = np.zeros((C, U), dtype=np.int64)
    if U == 0 or C == 0:
        return np.zeros(C), np.zeros(C)
    x_own = np.array(own_means, dtype=float)
    x = np.broadcast_to(np.asarray(means, dtype=float), (C, U, 3)).copy()
    progress = np.zeros(C)
    driving = np.ones(C, dtype=bool)
    for t in range(1, steps + 1):
        a = np.flatnonzero(driving)
        if len(a) == 0:
            break
        xa, done = drive_alongside(controller, motion, x_own, x, paths, progress, a)
        hit = world.in_collision(xa.reshape(-1, 3)).reshape(len(a), U) & (hit_at[a] == 0)
        hit_at[a] = np.where(hit, t, hit_at[a])
        driving[a[done]] = False
    w = np.asarray(weights, dtype=float)
    penalty = np.where(hit_at > 0, c_fail / np.maximum(hit_at, 1), 0.0) @ w
    return penalty, (hit_at > 0) @ w
