"""Where a plan is driven: the controller follows a path with its mode's estimate, so a robot
truly at ``truth`` traces the path moved by truth (-) mode (drawn in the true frame)."""

from __future__ import annotations

import numpy as np

from ..geometry import se2_between, se2_compose


def as_driven(path, mode_pose, true_pose) -> np.ndarray:
    """path (P, 2) planned in the frame of the mode at ``mode_pose`` -> (P, 2) where the robot
    at ``true_pose`` drives it."""
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    pts = np.column_stack([path, np.zeros(len(path))])
    return se2_compose(np.asarray(true_pose, dtype=float)[None], se2_between(np.asarray(mode_pose, dtype=float)[None],
                                                                              pts))[:, :2]


def true_pose_at(t_steps, poses, t) -> np.ndarray:
    """The logged true pose at time t (the first step at or after it)."""
    k = int(np.clip(np.searchsorted(np.asarray(t_steps), t - 1e-9), 0, len(t_steps) - 1))
    return np.asarray(poses[k], dtype=float)
