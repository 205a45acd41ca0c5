"""What an episode is judged by: is a localization correct, did a mode still hold the truth."""

from __future__ import annotations

import numpy as np

from ..geometry import angle_diff

CORRECT_M, CORRECT_RAD = 0.2, 0.3  # a localization is correct within these of the truth


def pose_errors(mean, truth) -> tuple[float, float]:
    """(position error m, absolute heading error rad) of an estimate against the truth."""
    return (float(np.hypot(*(np.asarray(mean)[:2] - np.asarray(truth)[:2]))),
            float(abs(angle_diff(mean[2], truth[2]))))


def is_correct(mean, truth) -> bool:
    """Whether an estimate (x, y, theta) is within 0.2 m and 0.3 rad of the truth."""
    err, herr = pose_errors(mean, truth)
    return err <= CORRECT_M and herr <= CORRECT_RAD


def near_truth(means, pose) -> np.ndarray:
    """(M,) bool: which mode means (M, 3) lie within the correctness bounds of the true pose."""
    means = np.asarray(means, dtype=float).reshape(-1, 3)
    d = np.hypot(*(means[:, :2] - np.asarray(pose)[:2]).T)
    h = np.abs(angle_diff(means[:, 2], pose[2]))
    return (d <= CORRECT_M) & (h <= CORRECT_RAD)


def truth_held(means, pose) -> bool:
    """Whether some mode mean (M, 3) lies within the correctness bounds of the true pose."""
    return bool(near_truth(means, pose).any())
