"""The localization agent: what runs on the robot.

One object holds the belief, the tracker, the global initialization, the kidnap detector, the
planner and its current policy. Each control cycle the robot reports what it saw and how it
moved, and gets the velocity to hold until the next cycle::

    agent = LocalizationAgent(load_world("maze"), planner="m3p", seed=0)
    cmd = agent.step(detections)                               # first call: no odometry
    while not agent.localized:
        cmd = agent.step(detections, odometry=(v, omega, dt), bumped=False)
    best = agent.estimate

The agent never sees the truth and keeps no clock but the ``dt``s it is given. Its phases:
``initializing`` (a dense prior over the free space, updated with the still robot's scans
until the mode count settles, then turning in place while the modes are too many or too
unsure; the agent asks for the turn through its commands), ``localizing`` (the planner drives),
``localized`` (one mode holds ``TrackerConfig.localized_weight`` and its estimate is certified
against every look-alike place of the map, m3p.belief.lookalikes; it commands a stop),
``ambiguous`` (the map offers no view that tells the remaining hypotheses apart: it says so,
stops and goes on tracking them all). The kidnap detector sends it back to ``initializing``
(:meth:`reset`) when no mode explains the scans any more.

What the planner plans on is :attr:`hypotheses`: the belief's modes and the look-alike places
the recent scans have not told from its heaviest mode (a place pruned from the belief on
residuals, which cannot tell look-alikes apart, stays a hypothesis at its log-odds until
discriminating evidence counts against it).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .belief import MultiHypothesisTracker
from .belief.calibration import TemperCalibration
from .belief.consistency import KidnapDetector
from .belief.initial import dense_prior
from .belief.lookalikes import CERTIFIED_NATS, MAX_PLACES, LookAlikes, distinct_places
from .belief.mixture import GaussianMixtureBelief
from .belief.scan_init import scan_prior
from .belief.scan_update import ScanModel
from .config import Config
from .models import Detections, LandmarkSensor, UnicycleModel
from .models.lidar import LaserScan
from .planning.base import PlanningContext
from .planning.policy import BumpRecovery
from .planning.registry import make_planner
from .planning.targets import views_tell_apart
from .rng import make_streams

INITIALIZING, LOCALIZING, LOCALIZED, AMBIGUOUS = "initializing", "localizing", "localized", "ambiguous"
HISTORY = 1000  # events and decisions an agent keeps by default (the newest)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Detection:
    """One detected marker: ``id`` (its appearance class), ``range`` (m) and ``bearing`` (rad,
    counter-clockwise from the robot's heading, REP-103)."""

    id: int
    range: float
    bearing: float


class Command(NamedTuple):
    """The velocity to hold until the next cycle: forward speed ``v`` (m/s), turn rate
    ``omega`` (rad/s), within the motion limits."""

    v: float
    omega: float


@dataclass(frozen=True)
class Estimate:
    """One mode: pose (m, m, rad), covariance ``cov`` (3, 3), weight, the mode's id, and for
    :attr:`LocalizationAgent.estimate` its certificate (``certified``, ``margin`` in nats)."""

    x: float
    y: float
    theta: float
    cov: np.ndarray
    weight: float
    mode_id: int = -1
    # the certificate (m3p.belief.lookalikes): whether the recent scans favour this mode over
    # every look-alike place of the map by CERTIFIED_NATS, and the smallest such log-odds (nats)
    certified: bool = False
    margin: float | None = None


def make_context(world, config: Config, use_cache: bool = True) -> PlanningContext:
    """The models, the tracker and the planners' static products for ``world``: build once,
    hand to every agent of that world (``LocalizationAgent(..., context=)``)."""
    motion, sensor = UnicycleModel(world.motion), LandmarkSensor(world)
    scans = ScanModel(world, config.scan, config.detector.p_nominal) if world.lidar is not None else None
    tracker = MultiHypothesisTracker(motion, sensor, config.tracker, scans)
    return PlanningContext(world, sensor, motion, tracker, config, use_cache)


@dataclass
class _InitState:
    """Progress of the initialization phase."""

    prior_modes: int
    history: list
    updates: int = 0
    stable: int = 0
    seen: int = 0
    turn: int = 0
    settled: bool = False


class EventSource:
    """What an agent keeps of its events (``events``, ``_listeners`` and its clock ``t`` are the
    agent's) and hands to its listeners."""

    def subscribe(self, on_event=None, on_decision=None):
        """Hand every event (a dict with "t" and "type") to ``on_event`` and every Decision of
        the planner to ``on_decision`` as they happen, whatever :attr:`events` keeps."""
        self._listeners.append((on_event, on_decision))

    def _event(self, type_, **data):
        ev = {"t": round(self.t, 6), "type": type_, **data}
        self.events.append(ev)
        for on_event, _ in self._listeners:
            if on_event is not None:
                on_event(ev)


class LocalizationAgent(EventSource):
    """Global localization of one robot in ``world`` with ``planner`` (a name of
    :data:`m3p.planning.registry.PLANNERS` or a :class:`~m3p.planning.base.Planner`).

    ``seed`` fixes the planner's random choices. ``config`` (:class:`m3p.config.Config`) holds
    every parameter; ``path_planner`` is M3P's candidate path search ('grid' or 'rrtstar').
    ``while_localized`` names a planner that keeps driving once localized (the simulator's
    errands use 'random'); by default a localized agent commands a stop. ``context`` (a
    :class:`~m3p.planning.base.PlanningContext` of the same world) reuses another agent's
    models, grid and graph: many episodes in one world pay for them once. ``history``: how many
    of the newest events and decisions :attr:`events` and :attr:`decisions` keep (None: all;
    an agent that runs for days keeps a bounded history, and :meth:`subscribe` hands every
    one to a sink as it happens). Operators' messages (resets, localizations, kidnap alarms,
    planner fallbacks, replans at DEBUG) go to the ``m3p.agent`` logger, a planner's exception
    with its traceback to ``m3p.planning.m3p``.
    """

    def __init__(self, world, planner="m3p", seed: int = 0, config: Config | None = None, *,
                 path_planner: str = "grid", while_localized: str | None = None, use_cache: bool = True,
                 context: PlanningContext | None = None, history: int | None = HISTORY):
        if context is None:
            context = make_context(world, config or Config(), use_cache)
        elif context.world is not world or (config is not None and config != context.config):
            raise ValueError("context: built for another world or config")
        self.context = context  # the static products (models, grid, graph): share it between agents of one world
        self.world, self.config = world, context.config
        self.motion, self.sensor, self.tracker = context.motion, context.sensor, context.tracker
        self.planner = make_planner(planner, self.context, path_planner) if isinstance(planner, str) else planner
        self._errands = make_planner(while_localized, self.context) if while_localized else None
        streams = make_streams(seed)
        self._rng, self._errand_rng = streams.planner, streams.patrol
        # init_start, init_restart, init, replan, fallback, rollouts_truncated, prune, merge, inconsistent, bump,
        # kidnap_suspected, reset, localized
        self.events: deque[dict] = deque(maxlen=history)
        self.decisions: deque = deque(maxlen=history)  # the Decisions of ``planner`` (not of the errands)
        self.replans = 0  # Decisions of ``planner`` so far
        self._listeners: list[tuple] = []
        self.t = 0.0  # s, the sum of the dts given
        self.reset(_log=False)

    # ------------------------------------------------------------------ state
    def reset(self, _log: bool = True):
        """Start global localization again: the next :meth:`step` builds a new prior."""
        self.phase = INITIALIZING
        self.belief = None
        self.policy = None
        self._scan = None  # the cycle's laser beams (ranges, angles), where there are any
        self._restarted = False  # the initialization started again once (a collapse to one mode)
        self._ids_at_plan = None
        self._planned_ids = None
        self._collision_plan = False  # the current plan was made because a collision was expected
        self._init = None
        self.lookalikes: LookAlikes | None = None  # the initialization's modes, tracked apart
        self.hypotheses = None  # the belief and the open look-alike places (what is planned on)
        self._judged = None  # the hypotheses' ids when the map was last asked whether views tell them apart
        self._settled_at = None  # when the belief last settled on one mode not yet certified
        self._last_cmd = np.zeros(2)
        self.detector = KidnapDetector(self.config.detector)
        # the temper of this agent's scans and rollouts: the configuration's, or calibrated
        # from the scans (m3p.belief.calibration), handed to the shared tracker at each use
        tc = self.config.tracker
        self._calibration = TemperCalibration(tc) if tc.temper_model == "calibrated" else None
        if _log:
            log.info("t=%.1f s global localization restarts", self.t)
            self._event("reset")

    @property
    def localized(self) -> bool:
        """Whether one mode holds ``localized_weight`` of the belief and its estimate is
        certified against the map's look-alikes (the phase ``localized``)."""
        return self.phase == LOCALIZED

    @property
    def ambiguous(self) -> bool:
        """Whether the map offers no view that tells the remaining hypotheses apart (the phase
        ``ambiguous``: :attr:`modes` are the places it cannot tell apart)."""
        return self.phase == AMBIGUOUS

    @property
    def estimate(self) -> Estimate | None:
        """The heaviest mode, with its certificate against the map's look-alikes, or None before
        the first step."""
        if self.belief is None or len(self.belief) == 0:
            return None
        e = self._estimate(self.belief.best())
        if self.lookalikes is not None:
            margin = self.lookalikes.margin(np.array([e.x, e.y, e.theta]), e.cov)
            e = dataclasses.replace(e, certified=bool(margin >= CERTIFIED_NATS), margin=margin)
        return e

    @property
    def modes(self) -> list[Estimate]:
        """Every hypothesis, heaviest first: the belief's modes and the look-alike places not yet
        told from its heaviest (empty before the first step); while ambiguous, one a place."""
        b = self.hypotheses if self.hypotheses is not None else self.belief
        if b is None:
            return []
        if self.phase == AMBIGUOUS:
            b = b.subset(distinct_places(b.means, b.covs, -b.log_weights))
        return [self._estimate(k, b) for k in np.argsort(-b.log_weights, kind="stable")]

    def _estimate(self, k, b=None) -> Estimate:
        b = self.belief if b is None else b
        m = b.means[k]
        return Estimate(float(m[0]), float(m[1]), float(m[2]), b.covs[k].copy(), float(np.exp(b.log_weights[k])),
                        int(b.ids[k]))

    # ------------------------------------------------------------------ the cycle
    def step(self, detections, odometry=None, bumped: bool = False, scan=None) -> Command:
        """One control cycle. ``detections``: what the robot saw during the last cycle, a
        sequence of :class:`Detection` or ``(id, range, bearing)`` (or a
        :class:`m3p.models.Detections`); ids the map does not hold are ignored. ``odometry``:
        ``(v, omega, dt)``, the motion made since the previous call (m/s, rad/s, s, with dt in
        (0, 1]); None means the robot stood still for one cycle of the motion model's dt (the
        first call). ``bumped``: the bumper fired in that cycle. ``scan``: the lidar's latest
        scan (an :class:`m3p.LaserScan`; its own angles and limits are used), where the world
        has a lidar. Returns the :class:`Command` to hold until the next call. Bad arguments
        raise ValueError and change nothing."""
        cmd = self.observe(detections, odometry, bumped, scan=scan)
        return cmd if cmd is not None else self.decide()

    def observe(self, detections, odometry=None, bumped: bool = False, commanded=None,
                scan=None) -> Command | None:
        """The first half of :meth:`step`: update the belief with one cycle's report, choose no
        motion. While initializing (or just reset by the kidnap detector) returns the command
        the initialization needs (stand still, turn in place); else None, and the motion is
        the caller's (:meth:`decide`, a learned policy, or the driver of a recorded run).
        ``commanded`` (v, omega) is what the robot held in that cycle, for a bump's evidence
        (default: the agent's last command)."""
        det = self._detections(detections)
        u, dt = self._odometry(odometry)
        laser = self._laser(scan)
        if not isinstance(bumped, (bool, np.bool_)):
            raise ValueError(f"bumped must be True or False, got {bumped!r}")
        if commanded is not None:
            self._last_cmd = self._command(commanded)
        self._scan = laser  # this cycle's beams (ranges, angles), or None
        self.t += dt
        if self.phase == INITIALIZING:
            return self._initialize(det, u, dt)
        if not self._track(det, u, dt, bool(bumped)):
            return Command(0.0, 0.0)  # the detector fired: initialization starts at the next scan
        return None

    def _command(self, commanded) -> np.ndarray:
        try:
            u = np.array([float(commanded[0]), float(commanded[1])])
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"commanded must be (v, omega), got {commanded!r}") from None
        if not np.all(np.isfinite(u)):
            raise ValueError(f"commanded must be finite, got {commanded!r}")
        return self.motion.clip_controls(u)

    def _detections(self, detections) -> Detections:
        if isinstance(detections, Detections):
            ids, z = np.asarray(detections.ids, dtype=np.int64), np.asarray(detections.z, dtype=float)
        else:
            try:
                rows = [(d.id, d.range, d.bearing) if isinstance(d, Detection) else tuple(d) for d in detections]
            except TypeError:
                raise ValueError(f"detections must be a sequence of Detection(id, range, bearing), got "
                                 f"{detections!r}") from None
            if any(len(r) != 3 for r in rows):
                raise ValueError("detections: each must be (id, range, bearing)")
            try:
                ids = np.array([int(r[0]) for r in rows], dtype=np.int64)
                z = np.array([[float(r[1]), float(r[2])] for r in rows], dtype=float).reshape(-1, 2)
            except (TypeError, ValueError, OverflowError):
                raise ValueError("detections: id must be an integer, range and bearing numbers") from None
        if not np.all(np.isfinite(z)):
            raise ValueError("detections: range and bearing must be finite")
        if np.any(z[:, 0] < 0):
            raise ValueError(f"detections: range must be >= 0, got {float(z[:, 0].min())}")
        keep = np.isin(ids, self.tracker.map_ids)
        return Detections(ids[keep], z[keep])

    def _laser(self, scan):
        """The beams the tracker weighs of ``scan`` (ranges, angles), or None."""
        if scan is None:
            return None
        if not isinstance(scan, LaserScan):
            raise ValueError(f"scan must be an m3p.LaserScan, got {type(scan).__name__}")
        if self.tracker.scan_model is None:
            raise ValueError(f"scan: the world {self.world.name!r} has no lidar (its file's lidar: block)")
        return self.tracker.scan_model.beams(scan)

    def _odometry(self, odometry):
        if odometry is None:
            return np.zeros(2), self.motion.dt
        try:
            v, w, dt = (float(x) for x in odometry)
        except (TypeError, ValueError):
            raise ValueError(f"odometry must be (v, omega, dt), got {odometry!r}") from None
        if not all(math.isfinite(x) for x in (v, w, dt)):
            raise ValueError(f"odometry must be finite, got {(v, w, dt)!r}")
        if not 0.0 < dt <= 1.0:
            raise ValueError(f"odometry dt must be in (0, 1] s, got {dt!r}")
        return np.array([v, w]), dt

    def _substeps(self, dt):
        """(count, length): dt in sub-steps no longer than the motion model's dt."""
        n = max(1, math.ceil(dt / self.motion.dt - 1e-9))
        return n, dt / n

    def _advance(self, u, dt, det, temper=None):
        """Predict over dt (in sub-steps no longer than the motion model's dt), then update with
        ``temper`` (default this agent's)."""
        temper = self.temper if temper is None else temper
        n, h = self._substeps(dt)
        b = self.belief
        for _ in range(n - 1):
            b = self.tracker.predict_belief(b, u, dt=h)
        return self.tracker.step(b, u, det, temper=temper, dt=h, scan=self._scan)

    # ------------------------------------------------------------------ phases
    def _initialize(self, det, u, dt) -> Command | None:
        """One scan of the initialization (paper V-B): the still robot's scans, each applied
        once, until the mode count is stable; then turning in place (safe for every
        hypothesis) while the modes are too many, too few landmarks were seen, or a heading
        is poorly pinned down. Returns the command, or None once it is done."""
        ic = self.config.init
        fresh = self.belief is None
        if fresh:
            self.belief = self._prior(det)
            self._init = _InitState(prior_modes=len(self.belief), history=[len(self.belief)])
            self._event("init_start", prior_modes=len(self.belief))
        s = self._init
        before = len(self.belief)
        if not (fresh and self._scan is not None):  # (a laser's prior is its first scan's matches)
            self.belief, _ = self._advance(u, dt, det, temper=ic.likelihood_temper)
        if self.lookalikes is None and not self._restarted and before > MAX_PLACES and len(self.belief) == 1:
            # more modes than places left one at one scan: their look-alikes were never recorded,
            # and a certificate against none is empty; the initialization starts again, once,
            # from where the robot now stands (maze seed 983: 109 modes to 1, the truth lost
            # while turning with nothing in view)
            self._restarted = True
            self._event("init_restart", modes=before)
            self.belief = None
            return Command(0.0, 0.0)
        self._watch_places(u, dt, det)
        s.seen += len(det) + (int(np.isfinite(self._scan[0]).sum()) if self._scan is not None else 0)
        if s.settled:
            s.turn += 1
        else:
            s.updates += 1
            s.stable = s.stable + 1 if len(self.belief) == s.history[-1] else 0
            s.history.append(len(self.belief))
            s.settled = s.stable >= ic.stable_updates or s.updates >= ic.max_updates
            if not s.settled:
                return Command(0.0, 0.0)
        if self._unsure() and s.turn < ic.max_turn_steps:
            return Command(0.0, 0.5 * self.world.motion.max_turn_rate)
        b = self.belief
        if self.lookalikes is None:
            self.lookalikes = LookAlikes(b, self.config.detector.p_nominal)
        self.hypotheses = b
        self._event("init", modes=len(b), means=b.means, weights=b.weights, ids=b.ids, prior_modes=s.prior_modes,
                    updates=s.updates, history=s.history, turn_steps=s.turn)
        self._set_phase()
        return None

    def _prior(self, det) -> GaussianMixtureBelief:
        """The initialization's first belief: with a laser scan, the poses that explain it
        (m3p.belief.scan_init); else one mode per free grid position and heading."""
        if self._scan is None or not np.isfinite(self._scan[0]).any():
            return dense_prior(self.world, self.config.init)
        return scan_prior(self.tracker.scan_model, self.world, *self._scan, self.config.init.likelihood_temper,
                          self.config.tracker.delta_w)

    def _watch_places(self, u, dt, det):
        """The look-alike places are the modes of the first belief small enough to track them all
        (the initialization's turn can prune the truth on residuals): from then on they see
        every scan."""
        if self.lookalikes is not None:
            self._step_places(u, dt, det)
        elif len(self.belief) <= MAX_PLACES:
            self.lookalikes = LookAlikes(self.belief, self.config.detector.p_nominal)

    def _step_places(self, u, dt, det):
        """The look-alike places through one cycle, in the belief's sub-steps."""
        n, h = self._substeps(dt)
        self.lookalikes.step(self.tracker, u, h, n, det, scan=self._scan)

    def _unsure(self) -> bool:
        ic, b = self.config.init, self.belief
        return (len(b) > ic.max_modes_to_plan or self._init.seen < ic.min_landmarks
                or float(np.sqrt(b.covs[:, 2, 2].max())) > ic.max_heading_std
                or float(np.sqrt(b.covs[:, [0, 1], [0, 1]].max())) > ic.max_position_std)

    def _set_phase(self):
        was = self.phase
        if self.belief.is_localized(self.config.tracker.localized_weight) and self._certified():
            self.phase = LOCALIZED
        elif was == AMBIGUOUS and self._judged == _id_set(self.hypotheses):
            self.phase = AMBIGUOUS  # the same hypotheses: the map still cannot tell them apart
        else:
            self.phase = LOCALIZING
        if self.phase != was and was != INITIALIZING:
            self.policy = None  # the planner changes (localization <-> errands): start afresh
        if self.phase == LOCALIZED and was != LOCALIZED:
            k = self.belief.best()
            log.info("t=%.1f s localized at (%.3f, %.3f, %.3f)", self.t, *self.belief.means[k])
            la = {} if self.lookalikes is None else {
                "lookalikes": self.lookalikes.elsewhere(self.belief.means[k], self.belief.covs[k]),
                "margin": round(float(self.lookalikes.margin(self.belief.means[k], self.belief.covs[k])), 3)}
            self._event("localized", mode=int(self.belief.ids[k]), pose=self.belief.means[k],
                        weight=float(self.belief.weights[k]), **la)

    def _track(self, det, u, dt, bumped) -> bool:
        """Bump, predict and update; prune and merge; watch for a kidnapping. False when the
        detector fired (the agent was reset)."""
        foreseen = None
        if bumped:  # the bumper stopped the last command: evidence for the modes that expected it
            predicts = self.tracker.bump_foreseen(self.belief, self._last_cmd, self.world, dt=dt)
            foreseen = bool(predicts.any())
            self.belief = self.tracker.bump(self.belief, self._last_cmd, self.world, dt=dt, foreseen=predicts)
            # back off, then replan; a back-off that bumped too turns instead
            wedged = isinstance(self.policy, BumpRecovery) and not self.policy.wedged
            self.policy = BumpRecovery(self._last_cmd, self.world.motion, wedged=wedged)
            self._event("bump", command=self._last_cmd.copy())
        self.belief, info = self._advance(u, dt, det)
        if self.lookalikes is not None:  # (None for a belief given to the agent, not initialized by it)
            self._step_places(u, dt, det)
        self.hypotheses = self._take_back_and_open_places()
        if self._calibration is not None:
            self._calibration.update(info)
        if info.pruned:
            self._event("prune", ids=info.pruned, modes=len(self.belief))
        if info.merged:
            self._event("merge", merged=info.merged, modes=len(self.belief))
        if info.inconsistent:
            self._event("inconsistent", detections=len(det))
        if self.detector.update(info, foreseen):  # no mode explains the scans, or the bumps: start again
            log.warning("t=%.1f s the belief no longer explains the %s: kidnapping suspected", self.t,
                        "bumps" if self.detector.cause == "bumps" else "scans")
            self._event("kidnap_suspected", modes=len(self.belief), means=self.belief.means,
                        threshold=self.config.detector.threshold, cause=self.detector.cause)
            self.reset()
            return False
        self._set_phase()
        return True

    def _holding(self) -> bool:
        """Whether to stand still while the recent scans certify an estimate the belief has
        settled on: the view that told its modes apart is the one that tells the look-alikes
        apart, for three times the scans a certificate needs at one item a scan."""
        if self.phase == LOCALIZED or not self.belief.is_localized(self.config.tracker.localized_weight):
            self._settled_at = None
            return False
        if self._settled_at is None:
            self._settled_at = self.t
        scans = 3 * math.ceil(CERTIFIED_NATS / self.lookalikes.item_nats) if self.lookalikes is not None else 0
        return self.t - self._settled_at < scans * self.motion.dt - 1e-9

    def _certified(self) -> bool:
        """Whether the heaviest mode's certificate holds (always, for a belief the agent did not
        initialize: there are no look-alikes to test it against)."""
        if self.lookalikes is None:
            return True
        k = self.belief.best()
        return self.lookalikes.margin(self.belief.means[k], self.belief.covs[k]) >= CERTIFIED_NATS

    def _take_back_and_open_places(self):
        """Take into the belief every look-alike place that the recent scans favour decisively
        (``CERTIFIED_NATS``) over its heaviest mode, at that mode's weight; return the belief with
        the places not yet told from that mode, each at its log-odds against it (the
        hypotheses). The belief may prune the truth on evidence that does not tell places apart
        while its place keeps it (a lidar's scan matches in look-alike rooms); once taken back,
        the belief's own updates judge it. With a lidar only: with markers it changes published
        episodes (one maze start in 85), whose tables must be re-run first."""
        if self.lookalikes is None or len(self.belief) == 0:
            return self.belief
        means, covs, odds, ids = self.lookalikes.open_places(self.belief)
        better = (odds <= -CERTIFIED_NATS) & (self.tracker.scan_model is not None)
        if better.any():
            top = self.belief.log_weights[self.belief.best()]
            self.belief = _with_modes(self.belief, means[better], covs[better], np.full(int(better.sum()), top),
                                      ids[better])
            self._event("adopt", ids=ids[better], means=means[better], modes=len(self.belief))
        b, rest = self.belief, ~better
        return _with_modes(b, means[rest], covs[rest], b.log_weights[b.best()] - odds[rest], ids[rest])

    def _judge(self) -> bool:
        """Whether the map offers no view that tells the hypotheses apart (asked again whenever
        they change): the phase becomes ``ambiguous``, or leaves it."""
        h = self.hypotheses if self.hypotheses is not None else self.belief
        ids = _id_set(h)
        if ids == self._judged:
            return self.phase == AMBIGUOUS
        self._judged = ids
        ctx = self.context
        places = h.subset(distinct_places(h.means, h.covs, -h.log_weights))  # modes a few mm apart are one place
        stuck = len(places) >= 2 and not views_tell_apart(places, ctx.graph, self.world, self.sensor,
                                                          ctx.cfg.neighbourhood_radius, ctx.grid, ctx.lidar)
        if stuck and self.phase != AMBIGUOUS:
            where = [tuple(round(float(v), 3) for v in m) for m in places.means]
            log.warning("t=%.1f s no view of the map tells the %d places apart: ambiguous between %s", self.t,
                        len(places), where)
            self._event("ambiguous", modes=len(places), means=places.means, ids=places.ids)
            self.policy = None
        self.phase = AMBIGUOUS if stuck else LOCALIZING
        return stuck

    def _keys(self, b) -> np.ndarray:
        """(M,) the labels the planner's break conditions compare the hypotheses ``b`` by: an open
        look-alike place is labelled by the lowest place at its pose (two places at one pose
        trade which stands for it, and nothing the planner knows changes); a belief mode keeps its
        id (its prune is a change the plan must answer: its weight falls to its place's floor)."""
        if self.lookalikes is None or self.phase == LOCALIZED:
            return b.ids
        return self.lookalikes.place_keys(b.means, b.covs, b.ids)

    @property
    def temper(self) -> float:
        """The exponent on the next scan's likelihood (and the planner's rollouts')."""
        return self._calibration.temper if self._calibration is not None else self.config.tracker.likelihood_temper

    def decide(self) -> Command:
        """The second half of :meth:`step`: the planner's command for the current belief
        (replanning where Alg. 1's break conditions say so). Localized: a stop, or the
        ``while_localized`` planner's command."""
        if self.phase == INITIALIZING:
            raise RuntimeError("decide() while initializing: the initialization's command comes from observe()")
        if self.phase != LOCALIZED and self._judge():
            return Command(0.0, 0.0)  # ambiguous: no motion can tell the hypotheses apart
        if self._holding():
            return Command(0.0, 0.0)
        if self.phase == LOCALIZED and self._errands is None:
            return Command(0.0, 0.0)
        planner, rng = (self._errands, self._errand_rng) if self.phase == LOCALIZED else (self.planner, self._rng)
        b = self.belief if self.phase == LOCALIZED or self.hypotheses is None else self.hypotheses
        keys = self._keys(b)
        reason = planner.needs_replan(self.policy, b, self._ids_at_plan, check_collision=not self._collision_plan,
                                      planned_ids=self._planned_ids, keys=keys)
        if reason:
            d = planner.plan(b, rng=rng, temper=self.temper)
            if planner is self.planner:
                self.replans += 1
                self.decisions.append(d)
                for _, on_decision in self._listeners:
                    if on_decision is not None:
                        on_decision(d)
            log.debug("t=%.1f s replan (%s): %d modes, candidate %d of %d, %.2f s", self.t, reason, len(b), d.chosen,
                      len(d.candidates), d.wall_s)
            self.policy, self._ids_at_plan = d.policy, np.unique(keys)
            self._planned_ids = None if d.planned_ids is None else keys[np.isin(b.ids, d.planned_ids)]
            self._collision_plan = reason == "expected collision"
            self._event("replan", reason=reason, modes=len(b), chosen=d.chosen, fallback=d.fallback, estimated=d.estimated,
                        wall_s=d.wall_s, candidates=[c.to_dict() for c in d.candidates], means=b.means,
                        weights=b.weights, covs=b.covs, ids=b.ids,
                        planner=planner.name if planner is self.planner else "errands")
            if d.fallback:
                log.warning("t=%.1f s planner fallback (turning in place): %s", self.t, d.fallback)
                self._event("fallback", reason=d.fallback)
            if d.truncated:
                self._event("rollouts_truncated", step=d.truncated, wall_s=d.wall_s)
        u = self.motion.clip_controls(self.policy.control(b))
        self._last_cmd = u
        return Command(float(u[0]), float(u[1]))


def _id_set(belief) -> frozenset:
    return frozenset(int(i) for i in belief.ids)


def _with_modes(b, means, covs, log_weights, ids):
    """The belief ``b`` and the modes ``means``, ``covs`` at ``log_weights`` (log-weights of
    ``b``'s scale), labelled ``ids``."""
    if len(ids) == 0:
        return b
    return GaussianMixtureBelief(np.concatenate([b.means, means]), np.concatenate([b.covs, covs]),
                                 np.concatenate([b.log_weights, log_weights]),
                                 np.concatenate([b.beta, np.zeros(len(ids))]), np.concatenate([b.ids, ids]), b.misses)
