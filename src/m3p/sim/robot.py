"""The simulated robot: the truth, noisy motion and noisy scans from the episode's own streams."""

from __future__ import annotations

import numpy as np


class TrueRobot:
    """The simulated robot: noisy motion and noisy scans from the episode's own streams."""

    def __init__(self, world, motion, sensor, pose, streams, p_miss: float = 0.0, false_positive_rate: float = 0.0,
                 lidar=None):
        self.world, self.motion, self.sensor, self.streams = world, motion, sensor, streams
        self.lidar = lidar  # a LidarSensor, or None
        self.pose = np.array(pose, dtype=float)
        self.p_miss, self.false_positive_rate = float(p_miss), float(false_positive_rate)

    def scan(self):
        return self.sensor.sample(self.pose, rng=self.streams.sensor, p_miss=self.p_miss,
                                  false_positive_rate=self.false_positive_rate)

    def laser(self):
        """The lidar's scan at the true pose (a LaserScan), or None without a lidar."""
        return None if self.lidar is None else self.lidar.sample(self.pose, rng=self.streams.laser)

    def move(self, u, dt: float | None = None):
        """One noisy step with control u for ``dt`` s (default the model's). A parked robot
        (u = 0) does not drift. A step that would touch an obstacle is blocked: the robot stays
        where it was. Returns (collided, distance travelled)."""
        if not np.any(u != 0):
            return False, 0.0
        moved = self.motion.sample(self.pose, u, rng=self.streams.motion, dt=dt)
        if self.world.in_collision(moved[None])[0]:
            return True, 0.0
        step = float(np.hypot(*(moved[:2] - self.pose[:2])))
        self.pose = moved
        return False, step
