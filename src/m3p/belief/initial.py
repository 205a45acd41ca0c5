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
