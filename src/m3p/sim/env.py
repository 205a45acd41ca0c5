"""The simulated world a LocalizationAgent acts in: the true robot, its faults, the kidnapping.

``SimEnv(world, seed=...)``: ``reset()`` places the true robot and returns what it sees while
it stands still for the first cycle; ``step(cmd)`` holds the command for one cycle of the
motion model's dt and returns ``(detections, odometry, bumped)``, exactly what a robot reports
to :meth:`m3p.agent.LocalizationAgent.step`. The truth is ``env.pose``; the clock is
``env.t`` (s, one cycle after ``reset``).

Odometry is the commanded velocity (the motion model's noise is the difference between it and
the true motion); a step that would touch an obstacle is blocked: the robot stays put, the
bumper fires and the odometry reads zero.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import PlannerConfig
from ..errors import ConfigError
from ..models import Detections, LandmarkSensor, UnicycleModel
from ..models.lidar import LidarSensor
from ..rng import make_streams
from ..world.loader import check_pose
from .robot import TrueRobot

FAULT_RANGES = {"p_miss": (lambda v: 0.0 <= v < 1.0, "in [0, 1)"),
                "false_positive_rate": (lambda v: 0.0 <= v <= 100.0, "in [0, 100]"),
                "noise_scale": (lambda v: 0.0 < v <= 100.0, "in (0, 100]")}


def check_faults(**faults):
    """Raise ConfigError unless each fault of the true robot is a finite number in range."""
    for name, v in faults.items():
        ok, legal = FAULT_RANGES[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
            raise ConfigError(f"{name} must be {legal}, got {v!r}")


class SimEnv:
    """A simulated robot in ``world``. ``seed`` fixes the true start (drawn from free space
    with ``start_clearance`` unless ``true_pose`` is given), the motion and sensor noise. The
    faults act on the true robot only: ``p_miss`` (each visible landmark missed),
    ``false_positive_rate`` (Poisson spurious detections per scan), ``noise_scale`` (true
    noise = this times the modelled). ``kidnap_at`` (s) carries the robot to ``kidnap_to``. A
    world with a lidar gives a scan each cycle too (:attr:`last_scan`)."""

    def __init__(self, world, seed: int = 0, *, true_pose=None, p_miss: float = 0.0,
                 false_positive_rate: float = 0.0, noise_scale: float = 1.0, kidnap_at: float | None = None,
                 kidnap_to=None, start_clearance: float = PlannerConfig.clearance_margin):
        check_faults(p_miss=p_miss, false_positive_rate=false_positive_rate, noise_scale=noise_scale)
        if (kidnap_at is None) != (kidnap_to is None):
            raise ConfigError("kidnap_at and kidnap_to: give both or neither")
        if kidnap_at is not None:
            if not (isinstance(kidnap_at, (int, float)) and math.isfinite(kidnap_at) and kidnap_at >= 0):
                raise ConfigError(f"kidnap_at must be a finite time >= 0 s, got {kidnap_at!r}")
            kidnap_to = np.array(kidnap_to, dtype=float)
            check_pose(world, kidnap_to, "kidnap_to")
        if true_pose is not None:
            true_pose = np.array(true_pose, dtype=float)
            check_pose(world, true_pose, "true_pose")
        self.world, self.seed = world, seed
        self.true_pose, self.start_clearance = true_pose, start_clearance
        self.faults = {"p_miss": p_miss, "false_positive_rate": false_positive_rate, "noise_scale": noise_scale}
        self.kidnap_at, self.kidnap_to = kidnap_at, kidnap_to
        self._motion = UnicycleModel(world.motion, noise_scale=noise_scale)
        self._sensor = LandmarkSensor(world).with_noise_scale(noise_scale)
        self._lidar = LidarSensor(world, noise_scale=noise_scale) if world.lidar is not None else None
        self.last_scan = None  # the lidar's latest scan (a LaserScan), None without a lidar
        self.dt = world.motion.dt
        self.robot = None

    @property
    def pose(self) -> np.ndarray:
        """The true pose (x, y, theta)."""
        return self.robot.pose.copy()

    def reset(self) -> Detections:
        """Place the robot (the same seed, the same start) and return its first scan."""
        streams = make_streams(self.seed)
        if self.true_pose is not None:
            start = self.true_pose.copy()
        else:
            start = self.world.sample_free(1, rng=streams.start, margin=self.start_clearance)[0]
        self.robot = TrueRobot(self.world, self._motion, self._sensor, start, streams,
                               p_miss=self.faults["p_miss"], false_positive_rate=self.faults["false_positive_rate"],
                               lidar=self._lidar)
        self.start = start.copy()
        self.t = self.dt
        self.kidnapped_at = None
        self.last = self.robot.scan()
        self.last_scan = self.robot.laser()
        self.last_u, self.last_bumped, self.last_travel, self.last_kidnapped = np.zeros(2), False, 0.0, False
        return self.last

    def kidnap(self, pose):
        """Carry the robot to ``pose`` (x, y, theta) now: a kidnapping the agent is not told of."""
        pose = np.array(pose, dtype=float)
        check_pose(self.world, pose, "kidnap pose")
        self.robot.pose = pose.copy()
        self.kidnapped_at, self.last_kidnapped = self.t, True

    def step(self, cmd):
        """Hold ``cmd`` (v, omega) for one cycle. Returns (detections, (v, omega, dt), bumped)."""
        if self.robot is None:
            raise RuntimeError("SimEnv.step before reset")
        if self.kidnap_at is not None and self.kidnapped_at is None and self.t >= self.kidnap_at - 1e-9:
            self.robot.pose = self.kidnap_to.copy()
            self.kidnapped_at = self.t
            self.last_kidnapped = True
        else:
            self.last_kidnapped = False
        u = self._motion.clip_controls(np.array([float(cmd[0]), float(cmd[1])]))
        hit, travelled = self.robot.move(u)
        self.last_u, self.last_bumped, self.last_travel = u, hit, travelled
        self.t += self.dt
        self.last = self.robot.scan()
        self.last_scan = self.robot.laser()
        odom = (0.0, 0.0, self.dt) if hit else (float(u[0]), float(u[1]), self.dt)
        return self.last, odom, hit
