"""The episode runner: the facade ``run_episode(world, config, seed=0)``.

The true robot moves with noise and senses with noise, from independent streams spawned from
one seed. The planner only sees the belief (it runs anything with ``plan(belief, rng=)`` and
``needs_replan``); the truth never leaks into it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..belief import MultiHypothesisTracker
from ..belief.consistency import KidnapDetector
from ..belief.initial import dense_prior, stationary_settle
from ..config import Config
from ..errors import ConfigError
from ..geometry import angle_diff
from ..models import LandmarkSensor, UnicycleModel
from ..models.sensor import Detections
from ..planning.policy import BumpRecovery
from ..rng import make_streams
from ..world.loader import check_pose
from .log import EpisodeLog


@dataclass
class EpisodeOptions:
    true_pose: tuple | None = None
    planner: str = "m3p"
    path_planner: str = "grid"
    out_dir: Path | None = None
    progress: object = None  # callable(str) for one line per replan, or None
    use_cache: bool = True
    oracle: bool = False  # also compute the oracle bound (summary keys oracle_time_s, oracle_ratio)
    # faults of the true robot (the models the tracker and planner use stay nominal)
    p_miss: float = 0.0  # each visible landmark missed with this probability
    false_positive_rate: float = 0.0  # expected spurious detections per scan
    noise_scale: float = 1.0  # true sensor and motion noise = this times the modelled noise
    # kidnapping: at simulated time kidnap_at (s) the true robot is carried to kidnap_to (x, y, theta)
    kidnap_at: float | None = None
    kidnap_to: tuple | None = None


@dataclass
class Episode:
    summary: dict
    log: EpisodeLog
    decisions: list = field(default_factory=list)


PLANNERS = ("m3p", "random", "spin", "greedy", "entropy")
CORRECT_M, CORRECT_RAD = 0.2, 0.3  # a localization is correct within these of the truth


def make_planner(name, world, sensor, motion, tracker, cfg: Config, path_planner="grid", use_cache=True):
    if name == "m3p":
        from ..planning.m3p import M3PPlanner

        return M3PPlanner(world, sensor, motion, tracker, cfg.planner, cfg.graph, path_planner=path_planner,
                          use_cache=use_cache)
    from ..planning import baselines as bl

    classes = {"random": bl.RandomWaypointPlanner, "spin": bl.SpinBackupPlanner, "greedy": bl.GreedyUniquePlanner,
               "entropy": bl.EntropyPlanner}
    if name in classes:
        return classes[name](world, sensor, motion, tracker, cfg.planner, cfg.graph, use_cache=use_cache)
    raise ConfigError(f"planner must be one of {', '.join(PLANNERS)}, got {name!r}")


def run_episode(world, config: Config | None = None, seed: int = 0, options: EpisodeOptions | None = None) -> Episode:
    cfg = config or Config()
    opt = options or EpisodeOptions()
    wall0 = time.perf_counter()
    streams = make_streams(seed)
    motion = UnicycleModel(world.motion)
    sensor = LandmarkSensor(world)
    tracker = MultiHypothesisTracker(motion, sensor, cfg.tracker)
    if opt.true_pose is not None:
        truth = np.array(opt.true_pose, dtype=float)
        check_pose(world, truth, "--true-pose")
    else:
        truth = world.sample_free(1, rng=streams.start, margin=cfg.planner.clearance_margin)[0]
    true_start = truth.copy()
    planner = make_planner(opt.planner, world, sensor, motion, tracker, cfg, opt.path_planner, opt.use_cache)
    out = Path(opt.out_dir) if opt.out_dir else None
    log = EpisodeLog(out / "events.jsonl" if out else None)
    say = opt.progress or (lambda s: None)
    dt = motion.dt
    t = 0.0
    collisions = 0
    path_len = 0.0
    for name, v, ok in (("p_miss", opt.p_miss, 0.0 <= opt.p_miss < 1.0),
                        ("false_positive_rate", opt.false_positive_rate, 0.0 <= opt.false_positive_rate <= 100.0),
                        ("noise_scale", opt.noise_scale, 0.0 < opt.noise_scale <= 100.0)):
        if not (np.isfinite(v) and ok):
            raise ConfigError(f"--{name.replace('_', '-')}: out of range: {v!r}")
    kidnap_to = None
    if (opt.kidnap_at is None) != (opt.kidnap_to is None):
        raise ConfigError("--kidnap-at and --kidnap-to: give both or neither")
    if opt.kidnap_at is not None:
        if not (isinstance(opt.kidnap_at, (int, float)) and np.isfinite(opt.kidnap_at) and opt.kidnap_at >= 0):
            raise ConfigError(f"--kidnap-at: must be a finite time >= 0 s, got {opt.kidnap_at!r}")
        kidnap_to = np.array(opt.kidnap_to, dtype=float)
        check_pose(world, kidnap_to, "--kidnap-to")
    robot = TrueRobot(world, UnicycleModel(world.motion, noise_scale=opt.noise_scale),
                      sensor.with_noise_scale(opt.noise_scale), truth, streams,
                      p_miss=opt.p_miss, false_positive_rate=opt.false_positive_rate)
    belief, t, init_info = initialize(world, cfg, tracker, robot, log)
    initial_modes = len(belief)
    oracle_s = None
    if opt.oracle:
        from ..planning.oracle import oracle_tools, oracle_travel_time

        graph, grid = oracle_tools(world, sensor, cfg)
        travel = oracle_travel_time(world, sensor, world.motion, graph, grid, belief, robot.pose)
        oracle_s = None if travel is None else round(t + travel, 6)
    log.event(t, "init", modes=initial_modes, means=belief.means, weights=belief.weights, ids=belief.ids, **init_info)
    say(f"t={t:6.1f}s init: {init_info['prior_modes']} prior modes -> {initial_modes} after "
        f"{init_info['updates']} scans and {init_info['turn_steps']} turning steps")

    policy, ids_at_plan = None, belief.ids
    decisions = []
    replans = 0
    planning_wall = 0.0
    loc_w = cfg.tracker.localized_weight
    localized = belief.is_localized(loc_w)
    t_localized = t if localized else None  # when the belief last became localized
    detector = KidnapDetector(cfg.detector)
    kidnap_t = None  # when the true robot was carried off
    alarms = []  # (time, the belief still held the truth) per detector alarm
    reinits = 0
    patrol = None  # the localized robot's errands while a kidnapping is pending

    def finished():
        # without a kidnapping the episode ends at localization; with one, at a localization
        # reached after it (a belief localized before it only misleads the robot)
        return localized and (opt.kidnap_at is None or (kidnap_t is not None and t_localized > kidnap_t))

    while not finished() and t < cfg.max_time - 1e-9:
        if opt.kidnap_at is not None and kidnap_t is None and t >= opt.kidnap_at - 1e-9:
            robot.pose = kidnap_to.copy()
            kidnap_t = t
            log.event(t, "kidnap", pose=robot.pose)
            say(f"t={t:6.1f}s kidnapped to {kidnap_to.round(3).tolist()}")
        active = planner
        if localized:  # waiting for the kidnapping: drive to random places on the one estimate
            if patrol is None:
                patrol = make_planner("random", world, sensor, motion, tracker, cfg, use_cache=opt.use_cache)
            active = patrol
        reason = active.needs_replan(policy, belief, ids_at_plan)
        if reason:
            d = active.plan(belief, rng=streams.patrol if active is patrol else streams.planner)
            if active is planner:
                replans += 1
                planning_wall += d.wall_s
                decisions.append(d)
            policy, ids_at_plan = d.policy, belief.ids.copy()
            if reason == "expected collision":
                policy.after_collision_replan = True
            cands = [{k: v for k, v in c.items()} for c in d.candidates]
            log.event(t, "replan", reason=reason, modes=len(belief), chosen=d.chosen, fallback=d.fallback,
                      wall_s=d.wall_s, candidates=cands, means=belief.means, weights=belief.weights,
                      covs=belief.covs, ids=belief.ids, planner=active.name if active is planner else "patrol")
            if d.fallback:
                log.event(t, "fallback", reason=d.fallback)
            if d.truncated:
                log.event(t, "rollouts_truncated", step=d.truncated, wall_s=d.wall_s)
            best = d.candidates[d.chosen] if d.chosen >= 0 else None
            if active is planner:
                say(f"t={t:6.1f}s replan ({reason}): {len(belief)} modes, "
                    + (f"candidate {d.chosen} of {len(d.candidates)} (mode {best['mode_id']}), "
                       f"score {best['score']:.3f}" if best else f"fallback: {d.fallback}" if d.fallback
                       else f"{planner.name} motion")
                    + f", {d.wall_s:.2f}s")
        u = motion.clip_controls(policy.control(belief))
        hit, step_len = robot.move(u)
        u_moved = u
        if hit:  # the bumper stopped the robot: evidence for the modes that expected it, no motion
            collisions += 1
            log.event(t, "collision", pose=robot.pose)
            belief = tracker.bump(belief, u, world)
            u_moved = np.zeros(2)
            policy = BumpRecovery(u, world.motion)  # back off, then replan (replan_reason)
        path_len += step_len
        det = robot.scan()
        n_before = len(belief)
        belief, info = tracker.step(belief, u_moved, det)
        t += dt
        if info.pruned:
            log.event(t, "prune", ids=info.pruned, modes=len(belief))
        if info.merged:
            log.event(t, "merge", merged=info.merged, modes=len(belief))
        if info.inconsistent:
            log.event(t, "inconsistent", detections=len(det))
        log.step(t, robot.pose, u, hit, det, belief)
        if len(belief) != n_before:
            say(f"t={t:6.1f}s modes {n_before} -> {len(belief)}")
        if detector.update(info):
            # no mode explains the scans: re-initialize global localization from here (the
            # truth is looked at only to label the alarm for the benchmark, never to act)
            held = truth_held(belief, robot.pose)
            alarms.append((t, held))
            log.event(t, "kidnap_suspected", modes=len(belief), truth_held=held, threshold=cfg.detector.threshold)
            say(f"t={t:6.1f}s the belief no longer explains the scans: global re-initialization")
            belief, t, info0 = initialize(world, cfg, tracker, robot, log, t0=t)
            reinits += 1
            log.event(t, "init", modes=len(belief), means=belief.means, weights=belief.weights, ids=belief.ids,
                      **info0)
            say(f"t={t:6.1f}s re-init: {info0['prior_modes']} prior modes -> {len(belief)}")
            policy, ids_at_plan = None, belief.ids  # (the detector restarts itself on firing)
        was = localized
        localized = belief.is_localized(loc_w)
        if localized != was:  # the planner changes (localization <-> errands): start afresh
            policy = None
            if localized:
                t_localized = t

    truth = robot.pose
    b = belief.best()
    err = float(np.hypot(*(belief.means[b, :2] - truth[:2])))
    herr = float(abs(angle_diff(belief.means[b, 2], truth[2])))
    correct = bool(localized and err <= CORRECT_M and herr <= CORRECT_RAD)
    if localized:
        log.event(t, "localized", mode=int(belief.ids[b]), error_m=err, heading_error_rad=herr)
    summary = {
        "world": world.name,
        "planner": opt.planner,
        "seed": int(seed),
        "true_start": [round(float(v), 6) for v in true_start],
        "initial_modes": int(initial_modes),
        "localized": bool(localized),
        "correct": correct,
        "final_error_m": round(err, 6),
        "final_heading_error_rad": round(herr, 6),
        "time_to_localize_s": round(t_localized, 6) if localized else None,
        "path_length_m": round(path_len, 6),
        "replans": int(replans),
        "collisions": int(collisions),
        "planning_wall_s": round(planning_wall, 6),
        "wall_s": round(time.perf_counter() - wall0, 6),
        "sim_time_s": round(t, 6),
        "p_miss": opt.p_miss, "false_positive_rate": opt.false_positive_rate, "noise_scale": opt.noise_scale,
        "kidnap_at": opt.kidnap_at,
        "kidnap_to": None if kidnap_to is None else [round(float(v), 6) for v in kidnap_to],
        "kidnap_detected": bool(kidnap_t is not None and any(a >= kidnap_t for a, _ in alarms)),
        "kidnap_detect_delay_s": next((round(a - kidnap_t, 6) for a, _ in alarms
                                       if kidnap_t is not None and a >= kidnap_t), None),
        "detector_alarms": len(alarms),
        # alarms before any kidnapping while a mode still held the truth (alarms that found the
        # true mode lost are recoveries, counted in detector_alarms only)
        "false_alarms": sum(1 for a, held in alarms if held and (kidnap_t is None or a < kidnap_t)),
        "reinits": reinits,
    }
    if opt.oracle:
        # the bound: initialization, then the shortest travel to a pose that tells the truth apart
        summary["oracle_time_s"] = oracle_s
        summary["oracle_ratio"] = (round(t_localized / oracle_s, 6) if localized and oracle_s else None)
    log.close()
    if out:
        log.save(out / "log.npz", world)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return Episode(summary=summary, log=log, decisions=decisions)


class TrueRobot:
    """The simulated robot: noisy motion and noisy scans from the episode's own streams."""

    def __init__(self, world, motion, sensor, pose, streams, p_miss: float = 0.0, false_positive_rate: float = 0.0):
        self.world, self.motion, self.sensor, self.streams = world, motion, sensor, streams
        self.pose = np.array(pose, dtype=float)
        self.p_miss, self.false_positive_rate = float(p_miss), float(false_positive_rate)

    def scan(self):
        return self.sensor.sample(self.pose, rng=self.streams.sensor, p_miss=self.p_miss,
                                  false_positive_rate=self.false_positive_rate)

    def move(self, u):
        """One noisy step with control u. A parked robot (u = 0) does not drift. A step that
        would touch an obstacle is blocked: the robot stays where it was. Returns
        (collided, distance travelled)."""
        if not np.any(u != 0):
            return False, 0.0
        moved = self.motion.sample(self.pose, u, rng=self.streams.motion)
        if self.world.in_collision(moved[None])[0]:
            return True, 0.0
        step = float(np.hypot(*(moved[:2] - self.pose[:2])))
        self.pose = moved
        return False, step


def truth_held(belief, pose) -> bool:
    """Whether some mode lies within the correctness bounds of the true pose (evaluation only)."""
    d = np.hypot(*(belief.means[:, :2] - pose[:2]).T)
    h = np.abs(angle_diff(belief.means[:, 2], pose[2]))
    return bool(np.any((d <= CORRECT_M) & (h <= CORRECT_RAD)))


def initialize(world, cfg, tracker, robot, log=None, t0: float = 0.0):
    """Global initialization (paper V-B): a dense prior, then the still robot's scans, each
    applied once, until the mode count is stable. Then, where that view leaves too many modes,
    too few landmarks, or a heading that is poorly pinned down (landmarks on one wall leave the
    heading and the sideways position trading off), turn in place, which is safe for every
    hypothesis, updating with every scan. ``t0`` is the simulated time it starts at. Returns
    (belief, simulated time at the end, info)."""
    dt = robot.motion.dt
    belief = dense_prior(world, cfg.init)
    n_prior = len(belief)
    scans = []

    def still_scans():
        while True:
            det = robot.scan()
            scans.append(det)
            yield det

    belief, n_updates, history = stationary_settle(belief, tracker, still_scans(), cfg.init)
    t = t0 + dt * len(scans)
    seen = sum(len(d) for d in scans)
    if log is not None:
        log.step(t, robot.pose, np.zeros(2), False, scans[-1] if scans else Detections.empty(), belief)
    turn = 0
    ic = cfg.init

    def unsure(b):
        return (len(b) > ic.max_modes_to_plan or seen < ic.min_landmarks
                or float(np.sqrt(b.covs[:, 2, 2].max())) > ic.max_heading_std
                or float(np.sqrt(b.covs[:, [0, 1], [0, 1]].max())) > ic.max_position_std)

    u = np.array([0.0, 0.5 * world.motion.max_turn_rate])  # turning in place cannot collide
    while unsure(belief) and turn < ic.max_turn_steps:
        robot.move(u)
        det = robot.scan()
        seen += len(det)
        belief, _ = tracker.step(belief, u, det, temper=ic.likelihood_temper)
        t += dt
        turn += 1
        if log is not None:
            log.step(t, robot.pose, u, False, det, belief)
    return belief, t, {"prior_modes": n_prior, "updates": n_updates, "history": history, "turn_steps": turn}
