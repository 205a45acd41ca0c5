"""Global initialization (paper V-B, "To estimate b_0").

Sample the free configuration space densely (a grid of positions times a set of headings),
one mode per sample with a common covariance and uniform weight; then the robot stays still
while each new scan updates the mixture once, pruning and merging, until the number of modes
stops changing.
"""

from __future__ import annotations

import numpy as np

from ..config import InitConfig
from .mixture import GaussianMixtureBelief


def dense_prior(world, cfg: InitConfig) -> GaussianMixtureBelief:
    """One mode per collision-free grid position and heading, uniform weights."""
    b = world.bounds
    h = cfg.position_step
    xs = np.arange(b[0] + h / 2, b[2], h)
    ys = np.arange(b[1] + h / 2, b[3], h)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[~world.in_collision(pts)]
    ths = -np.pi + (np.arange(cfg.heading_count) + 0.5) * (2 * np.pi / cfg.heading_count)
    means = np.column_stack([np.repeat(pts, len(ths), axis=0), np.tile(ths, len(pts))])
    cov = np.diag([cfg.position_std ** 2, cfg.position_std ** 2, cfg.heading_std ** 2])
    return GaussianMixtureBelief.uniform(means, cov)


def stationary_settle(belief, tracker, scans, cfg: InitConfig):
    """Apply each scan of a still robot once; stop when the mode count is unchanged for
    ``stable_updates`` scans. ``scans`` is an iterator of Detections. Returns (belief, updates,
    history of mode counts)."""
    history = [len(belief)]
    stable = 0
    n = 0
    for det in scans:
        belief, _ = tracker.update_only(belief, det, temper=cfg.likelihood_temper)
        n += 1
        stable = stable + 1 if len(belief) == history[-1] else 0
        history.append(len(belief))
        if stable >= cfg.stable_updates or n >= cfg.max_updates:
            break
    return belief, n, history
