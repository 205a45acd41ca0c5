"""A 2D laser scanner: the scan a robot hands in, and the ranges the map predicts.

:class:`LaserScan` is sensor_msgs/LaserScan's content (REP-103): beam i at ``angle_min + i *
angle_increment`` rad, counter-clockwise from the robot's heading; a range outside
[range_min, range_max], inf or nan is no return. :class:`LidarSensor` casts the world's beams
(its ``lidar:``, a :class:`m3p.config.LidarConfig`) against every wall, obstacle and occupied
map cell (m3p.models.raycast_kernel), batched over poses x beams; the simulator's true scan is
those ranges with Gaussian noise of ``range_std``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ScanError
from .raycast_kernel import EdgeGrid


@dataclass(frozen=True)
class LaserScan:
    """One scan: ``ranges`` (K,) m, beam i at ``angle_min + i * angle_increment`` rad; a value
    outside [``range_min``, ``range_max``], inf or nan is no return (as in ROS)."""

    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float

    def __post_init__(self):
        try:
            r = np.array(self.ranges, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ScanError(f"LaserScan.ranges must be a sequence of numbers, got {type(self.ranges).__name__}") from None
        object.__setattr__(self, "ranges", r)
        for name in ("angle_min", "angle_increment", "range_min", "range_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ScanError(f"LaserScan.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.range_min < 0 or self.range_max <= self.range_min:
            raise ScanError(f"LaserScan.range_max must be > range_min >= 0, got range_min {self.range_min}, "
                            f"range_max {self.range_max}")

    def __len__(self):
        return len(self.ranges)

    @property
    def angles(self) -> np.ndarray:
        """(K,) each beam's angle in the robot's frame, rad."""
        return self.angle_min + np.arange(len(self.ranges)) * self.angle_increment

    @property
    def valid(self) -> np.ndarray:
        """(K,) bool: the beams with a return."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)

    @staticmethod
    def of(cfg, ranges) -> "LaserScan":
        """A scan of the lidar ``cfg`` (a LidarConfig) with these ranges."""
        return LaserScan(ranges, cfg.angle_min, cfg.angle_increment, cfg.range_min, cfg.range_max)


def spread(n: int, k: int) -> np.ndarray:
    """(min(n, k),) indices of k of n beams, evenly spread over them (both ends kept)."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.linspace(0, n - 1, min(n, int(k))).round().astype(np.int64))


class LidarSensor:
    """The lidar of ``world`` (its ``lidar``, a LidarConfig): expected ranges by ray casting on
    the world's edges; ``noise_scale`` scales the noise of :meth:`sample` (the true robot's faults);
    ``max_beams``: its :attr:`angles` are that many of the lidar's beams, evenly spread (the
    beams a scan is weighed by, for the planner's expected scans)."""

    def __init__(self, world, noise_scale: float = 1.0, max_beams: int | None = None):
        if world.lidar is None:
            raise ValueError(f"{world.name}: the world has no lidar")
        self.world, self.cfg = world, world.lidar
        self.noise_scale = float(noise_scale)
        self.grid = EdgeGrid(world.occluders, world.bounds)
        self.angles = self.cfg.angle_min + np.arange(int(self.cfg.beams)) * self.cfg.angle_increment
        if max_beams is not None:
            self.angles = self.angles[spread(len(self.angles), max_beams)]

    def ranges(self, poses, angles=None) -> np.ndarray:
        """(N, K) the distance (m) from each pose (N, 3) along each beam (``angles`` (K,) rad in
        the robot's frame, default the lidar's) to the first wall, inf where there is none
        within range_max."""
        return self.grid.cast(poses, self.angles if angles is None else angles, self.cfg.range_max)

    def sample(self, pose, *, rng: np.random.Generator) -> LaserScan:
        """The true robot's scan at ``pose``: each return with Gaussian noise of range_std x
        noise_scale; a beam with nothing within range (or a noisy range outside the limits) has none."""
        r = self.ranges(np.asarray(pose, dtype=float)[None])[0]
        noisy = r + rng.standard_normal(len(r)) * (self.cfg.range_std * self.noise_scale)
        noisy = np.where(np.isfinite(r) & (noisy >= self.cfg.range_min) & (noisy <= self.cfg.range_max), noisy, np.inf)
        # in float32, as a driver's sensor_msgs/LaserScan carries it: a recorded scan replays bit for bit
        c, f32 = self.cfg, lambda x: float(np.float32(x))
        return LaserScan(noisy.astype(np.float32).astype(float), f32(c.angle_min), f32(c.angle_increment),
                         f32(c.range_min), f32(c.range_max))
