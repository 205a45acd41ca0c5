"""The AMCL baseline as an agent (``m3p run/bench --planner amcl``): what a Nav2 user runs today.

AMCL's global localization (m3p.belief.amcl: uniform particles, the likelihood field, KLD
sampling) with its recovery motions: first a spin in place (as Nav2's old auto-localization), then
random collision-free waypoints driven on AMCL's pose (what a user does after re-spreading the
particles), until the heaviest cluster's covariance is under the thresholds (``localized``).
AMCL has no certificate: its estimate is never ``certified``, and it cannot say ``ambiguous``.
The same interface as :class:`m3p.agent.LocalizationAgent` where the simulator and the
benchmark use it; AMCL's pose between filter updates moves with the odometry, as the ``map ->
odom`` transform it publishes does.
"""

from __future__ import annotations

import numpy as np

from .agent import LOCALIZED, LOCALIZING, Command, Estimate, EventSource, make_context
from .belief.amcl import AMCLFilter
from .belief.mixture import GaussianMixtureBelief
from .config import Config
from .geometry import se2_between, se2_compose
from .planning.base import Decision
from .planning.baselines import RandomWaypointPlanner
from .planning.policy import SpinPolicy
from .planning.registry import AMCL as NAME
from .rng import make_streams

STOP_DISTANCE = 0.03  # m beyond the robot's radius: a return this near in its path stops it


class AMCLAgent(EventSource):
    """AMCL and its recovery motions in ``world`` (which must have a lidar); ``seed`` fixes the
    particles' noise and the waypoints."""

    planner_name = NAME

    def __init__(self, world, seed: int = 0, config: Config | None = None, *, context=None):
        self.world, self.config = world, config or Config()
        self.context = context or make_context(world, self.config)
        self.motion = self.context.motion
        streams = make_streams(seed)
        self.filter = AMCLFilter(world, self.config.amcl, streams.amcl)
        self._rng = streams.planner
        self.planner = RandomWaypointPlanner(self.context)
        self.planner.name = NAME  # its replans are AMCL's in the episode's records
        self._spun = False
        self.lookalikes, self.hypotheses, self.ambiguous = None, None, False
        self.t, self.phase, self.policy = 0.0, LOCALIZING, None
        self.decisions, self.events, self._listeners = [], [], []
        self.replans = 0
        self._blocked, self._turning = "", 0.0

    # ------------------------------------------------------------------ what it says
    @property
    def localized(self) -> bool:
        """The particles' covariance under the thresholds (never certified)."""
        return self.phase == LOCALIZED

    @property
    def belief(self) -> GaussianMixtureBelief:
        """The particle clusters as modes, AMCL's pose (id 0) first."""
        cl = self.filter.clusters
        means = np.array([c.mean for c in cl])
        means[0] = self._pose()
        w = np.array([c.weight for c in cl])
        return GaussianMixtureBelief(means, np.array([c.cov for c in cl]), np.log(np.maximum(w, 1e-300)),
                                     np.zeros(len(cl)), np.arange(len(cl)))

    @property
    def estimate(self) -> Estimate:
        """AMCL's pose (``/amcl_pose``): the heaviest cluster's mean, moved by the odometry since
        the last update, with the particles' covariance."""
        p, c = self._pose(), self.filter.best()
        return Estimate(float(p[0]), float(p[1]), float(p[2]), self.filter.covariance(), c.weight, 0)

    @property
    def modes(self) -> list[Estimate]:
        """AMCL's clusters as estimates, heaviest first (its pose the first)."""
        b = self.belief
        return [Estimate(*map(float, b.means[k]), b.covs[k], float(np.exp(b.log_weights[k])), int(b.ids[k]))
                for k in range(len(b))]

    def _pose(self):
        f = self.filter
        if f.odom_at_update is None:
            return f.best().mean
        return se2_compose(f.best().mean, se2_between(f.odom_at_update, f.odom))

    # ------------------------------------------------------------------ the cycle
    def step(self, detections, odometry=None, bumped: bool = False, scan=None) -> Command:
        """One cycle: the odometry (v, omega, dt) since the last, and the lidar's scan (an
        m3p.LaserScan; detections are not used). Returns the command to hold."""
        if scan is None:
            raise ValueError("amcl: every cycle needs the lidar's scan")
        v, w, dt = (0.0, 0.0, self.motion.dt) if odometry is None else (float(x) for x in odometry)
        self.t += dt
        ranges = np.where(scan.valid, scan.ranges, np.inf)
        if self.filter.step((v, w), dt, ranges, scan.angles):
            self._event("amcl_update", particles=len(self.filter.particles), clusters=len(self.filter.clusters))
        if self.phase != LOCALIZED and self.filter.localized():
            self.phase = LOCALIZED
            e = self.estimate
            self._event("localized", mode=0, pose=np.array([e.x, e.y, e.theta]), weight=e.weight)
        if self.phase == LOCALIZED:
            return Command(0.0, 0.0)
        if bumped:
            self.policy, self._blocked = None, "bumped"  # as Nav2's controller gives up: a new waypoint
        vmax = self.motion.cfg.max_speed
        if self._turning:  # Nav2's recovery when its path is blocked: turn until the way ahead is clear
            if self._ahead(scan, vmax):
                return Command(0.0, self._turning)
            self._turning = 0.0
        cmd = self._recover()
        if cmd.v > 0 and self._ahead(scan, cmd.v):
            self.policy, self._blocked = None, "blocked"  # the local costmap stops it
            self._turning = (1.0 if self._rng.random() < 0.5 else -1.0) * 0.5 * self.motion.cfg.max_turn_rate
            return Command(0.0, self._turning)
        return cmd

    def _ahead(self, scan, v: float) -> bool:
        """Whether the scan shows a return in the strip the robot sweeps in the next step,
        STOP_DISTANCE beyond its radius (what a Nav2 robot's local costmap stops it for)."""
        r = np.where(scan.valid, scan.ranges, np.inf)
        ahead, side = r * np.cos(scan.angles), np.abs(r * np.sin(scan.angles))
        reach = self.world.robot_radius + STOP_DISTANCE
        return bool(np.any((ahead > 0) & (ahead < reach + v * self.motion.dt) & (side < reach)))

    def _spin(self) -> Decision:
        """The first recovery: a full turn in place at half the turn rate (no backing up: the
        scanner does not see behind the robot)."""
        self._spun = True
        rate = 0.5 * self.motion.cfg.max_turn_rate
        sign = 1.0 if self._rng.random() < 0.5 else -1.0
        return Decision(policy=SpinPolicy(sign * rate, int(round(2.0 * np.pi / rate / self.motion.dt))))

    def _recover(self) -> Command:
        """The recovery motions: one spin, then random waypoints, each replanned when done."""
        b = self.belief
        b = b.subset(b.ids == 0)  # AMCL's pose alone: a user's robot drives on it
        reason = "start" if self.policy is None and not self._blocked else self._blocked
        if self.policy is not None:
            reason = self.planner.needs_replan(self.policy, b, b.ids.copy())
        self._blocked = ""
        if reason:
            d = self.planner.plan(b, rng=self._rng) if self._spun else self._spin()
            self.policy = d.policy
            self.replans += 1
            self.decisions.append(d)
            for _, on_decision in self._listeners:
                if on_decision is not None:
                    on_decision(d)
            self._event("replan", reason=reason, modes=len(b), chosen=d.chosen, fallback=d.fallback,
                        estimated=d.estimated, wall_s=d.wall_s, candidates=[c.to_dict() for c in d.candidates],
                        means=b.means, weights=b.weights, covs=b.covs, ids=b.ids, planner=NAME)
        u = self.motion.clip_controls(self.policy.control(b))
        return Command(float(u[0]), float(u[1]))

