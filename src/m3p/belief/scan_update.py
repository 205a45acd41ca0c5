"""The laser scan's evidence for a mixture's modes: each matched to the scan, re-weighted, and
its items against it counted (m3p.belief.scan_kernel, batched over modes and mixtures)."""

from __future__ import annotations

import numpy as np

from ..jit import blocks_in_threads
from ..models.distance_field import DistanceField
from ..models.lidar import LaserScan
from ..models.raycast_kernel import EdgeGrid
from . import scan_kernel


class ScanModel:
    """The world's lidar (its LidarConfig) weighed as ``cfg`` (a ScanConfig) says."""

    def __init__(self, world, cfg):
        if world.lidar is None:
            raise ValueError(f"{world.name}: the world has no lidar")
        self.cfg, self.lidar = cfg, world.lidar
        self.edges = EdgeGrid(world.occluders, world.bounds)
        self.field = DistanceField(world.occluders, world.bounds, cap=2.0 * cfg.outlier_dist)
        self.consts = scan_kernel.constants(cfg, world.lidar)

    def beams(self, scan: LaserScan):
        """(ranges (K,), angles (K,)): at most ``max_beams`` of the scan's beams, evenly spread
        over it, with inf for no return."""
        n = len(scan)
        idx = np.unique(np.linspace(0, n - 1, min(n, int(self.cfg.max_beams))).round().astype(np.int64)) if n else \
            np.zeros(0, dtype=np.int64)
        r = np.where(scan.valid, scan.ranges, np.inf)
        return r[idx], scan.angles[idx]

    def update(self, means, covs, mix, ranges, angles, temper: float):
        """Modes (F, 3), (F, 3, 3) of mixtures ``mix`` (F,), each updated by its mixture's scan
        ``ranges`` (B, K) at ``angles`` (K,): (means, covs, (F,) log-weight gains, (F,) the scans'
        log-likelihoods at the matches, (F,) the items against each mode)."""
        means = np.ascontiguousarray(means, dtype=float).reshape(-1, 3)
        covs = np.ascontiguousarray(covs, dtype=float).reshape(-1, 3, 3)
        mix = np.ascontiguousarray(mix, dtype=np.int64)
        ranges = np.ascontiguousarray(ranges, dtype=float).reshape(-1, len(angles))
        angles = np.ascontiguousarray(angles, dtype=float)
        F = len(means)
        out = (np.empty((F, 3)), np.empty((F, 3, 3)), np.empty(F), np.empty(F), np.empty(F))
        f, e = self.field, self.edges
        field = (f.d, f.x0, f.y0, f.resolution, f.cap)
        edges = (e.x0, e.y0, e.cell, e.nx, e.ny, e.start, e.idx, e.segs)

        def block(a, b):
            scan_kernel.match_block(a, b, means, covs, mix, ranges, angles, self.consts, float(temper), field, edges,
                                    *out)

        blocks_in_threads(block, F, cut=None) if F * len(angles) > 4096 else block(0, F)
        return out
