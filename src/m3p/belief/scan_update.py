"""The laser scan's evidence for a mixture's modes: each matched to the scan, re-weighted, and
its items against it counted (m3p.belief.scan_kernel, batched over modes and mixtures)."""

from __future__ import annotations

import math

import numpy as np

from ..jit import blocks_in_threads
from ..models.distance_field import DistanceField
from ..models.lidar import LaserScan, LidarSensor, spread
from . import scan_kernel
from .lookalikes import CERTIFIED_NATS


# the scan match's likelihood field: its distances are within half a cell of the walls', and a
# mode's match (a look-alike place's too) settles up to that far off; at 2 cm a place's pose
# sat ~1 cm off the truth, enough for beams grazing a corner to charge it an item scan after scan
FIELD_RESOLUTION = 0.01  # m

# a scan's items (beams that see through a wall, miss one or return from free space) are many,
# and one pose error shows in several: a mode is charged one telling item for every this share of
# the beams (3 at least) by which its items exceed the best-explaining mode's at that scan, so that
# look-alikes whose scans differ only at a corner's edge are never told apart by them
SCAN_TELLS = 0.05


class ScanModel:
    """The world's lidar (its LidarConfig) weighed as ``cfg`` (a ScanConfig) says; ``p_nominal``
    the share of items a mode at the truth still has (DetectorConfig's), which sets how many
    telling items certify (:attr:`tell_units`). :attr:`sensor` casts the expected ranges at the
    beams a scan is weighed by (the planner's expected scans)."""

    def __init__(self, world, cfg, p_nominal: float = 0.25):
        if world.lidar is None:
            raise ValueError(f"{world.name}: the world has no lidar")
        self.cfg, self.lidar = cfg, world.lidar
        self.tell_units = math.ceil(CERTIFIED_NATS / math.log((1.0 - p_nominal) / p_nominal))
        self.sensor = LidarSensor(world, max_beams=cfg.max_beams)
        self.edges = self.sensor.grid
        self.field = DistanceField(world.occluders, world.bounds, cap=2.0 * cfg.outlier_dist,
                                   resolution=FIELD_RESOLUTION)
        self.consts = scan_kernel.constants(cfg, world.lidar)

    def beams(self, scan: LaserScan):
        """(ranges (K,), angles (K,)): at most ``max_beams`` of the scan's beams, evenly spread
        over it, with inf for no return."""
        idx = spread(len(scan), self.cfg.max_beams)
        r = np.where(scan.valid, scan.ranges, np.inf)
        return r[idx], scan.angles[idx]

    @staticmethod
    def telling(items, beams: int) -> np.ndarray:
        """(..., M) the telling items of modes whose scans' items are ``items`` (..., M), each
        row one scan of ``beams`` beams (see SCAN_TELLS)."""
        best = np.min(items, axis=-1, keepdims=True, initial=np.inf, where=np.isfinite(items))
        return np.floor(np.maximum(items - best, 0.0) / max(3.0, SCAN_TELLS * beams))

    def update(self, means, covs, mix, ranges, angles, temper: float):
        """Modes (F, 3), (F, 3, 3) of mixtures ``mix`` (F,), each updated by its mixture's scan
        ``ranges`` (B, K) at ``angles`` (K,): (means, covs, (F,) log-weight gains, (F,) the scans'
        log-likelihoods at the matches, (F,) the items against each mode, (F,) the returns it explains)."""
        means = np.ascontiguousarray(means, dtype=float).reshape(-1, 3)
        covs = np.ascontiguousarray(covs, dtype=float).reshape(-1, 3, 3)
        mix = np.ascontiguousarray(mix, dtype=np.int64)
        ranges = np.ascontiguousarray(ranges, dtype=float).reshape(-1, len(angles))
        angles = np.ascontiguousarray(angles, dtype=float)
        F = len(means)
        out = (np.empty((F, 3)), np.empty((F, 3, 3)), np.empty(F), np.empty(F), np.empty(F), np.empty(F))
        f, e = self.field, self.edges
        field = (f.d, f.x0, f.y0, f.resolution, f.cap)
        edges = (e.x0, e.y0, e.cell, e.nx, e.ny, e.start, e.idx, e.segs)

        def block(a, b):
            scan_kernel.match_block(a, b, means, covs, mix, ranges, angles, self.consts, float(temper), field, edges,
                                    *out)

        blocks_in_threads(block, F, cut=None) if F * len(angles) > 4096 else block(0, F)
        return out
