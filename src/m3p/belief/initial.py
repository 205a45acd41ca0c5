"""Global initialization (paper V-B, "To estimate b_0").

Sample the free configuration space densely (a grid of positions times a set of headings),
one mode per sample with a common covariance and uniform weight. The still robot's scans then
update it, each once, until the number of modes stops changing: the initialization phase of
:class:`m3p.agent.LocalizationAgent`.
"""

from __future__ import annotations

import numpy as np

from ..config import InitConfig
from .mixture import GaussianMixtureBelief


def dense_prior(world, cfg: InitConfig) -> GaussianMixtureBelief:
    """One mode per collision-free grid position and heading, uniform weights. Where that makes
    more than ``cfg.max_prior_modes`` modes, the grid is coarsened (step and position std grown
    by the same factor, sqrt of the excess) so that the prior's memory stays bounded."""
    h = cfg.position_step
    pts = _free_grid(world, h)
    n = len(pts) * cfg.heading_count
    grow = 1.0
    if n > cfg.max_prior_modes:
        grow = float(np.sqrt(n / cfg.max_prior_modes))
        pts = _free_grid(world, h * grow)
        while len(pts) * cfg.heading_count > cfg.max_prior_modes:  # (a grid's count is not smooth in h)
            grow *= 1.02
            pts = _free_grid(world, h * grow)
    ths = -np.pi + (np.arange(cfg.heading_count) + 0.5) * (2 * np.pi / cfg.heading_count)
    means = np.column_stack([np.repeat(pts, len(ths), axis=0), np.tile(ths, len(pts))])
    std = cfg.position_std * grow
    cov = np.diag([std ** 2, std ** 2, cfg.heading_std ** 2])
    return GaussianMixtureBelief.uniform(means, cov)


def _free_grid(world, h):
    """Collision-free grid positions (K, 2), spaced h, inside the world's bounds."""
    b = world.bounds
    xs = np.arange(b[0] + h / 2, b[2], h)
    ys = np.arange(b[1] + h / 2, b[3], h)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return pts[~world.in_collision(pts)]
