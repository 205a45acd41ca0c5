"""The episode runner: the facade ``run_episode(world, config, seed=0)``.

A :class:`~m3p.sim.env.SimEnv` (the truth) and a :class:`~m3p.agent.LocalizationAgent` (which
never sees it) step in turn; the runner keeps the clock, the log and the metrics, and ends the
episode at localization (with a kidnapping scheduled: at a localization reached after it) or
at ``config.max_time``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..agent import INITIALIZING, LocalizationAgent
from ..amcl_agent import AMCLAgent
from ..belief import GaussianMixtureBelief
from ..config import Config
from ..errors import ConfigError
from ..planning.registry import AMCL
from ..provenance import software
from .env import SimEnv
from .log import EpisodeLog
from .metrics import is_correct, pose_errors, truth_held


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


def make_env(world, cfg: Config, seed: int, opt: EpisodeOptions) -> SimEnv:
    """The simulated robot of an episode."""
    return SimEnv(world, seed, true_pose=opt.true_pose, p_miss=opt.p_miss,
                  false_positive_rate=opt.false_positive_rate, noise_scale=opt.noise_scale,
                  kidnap_at=opt.kidnap_at, kidnap_to=opt.kidnap_to, start_clearance=cfg.planner.clearance_margin)


def make_agent(world, cfg: Config, seed: int, opt: EpisodeOptions) -> LocalizationAgent:
    """The agent of an episode (running errands once localized when a kidnapping is scheduled);
    the planner ``amcl``: the AMCL baseline (m3p.amcl_agent), in a world with a lidar."""
    if opt.planner == AMCL:
        if world.lidar is None:
            raise ConfigError(f"planner amcl: the world {world.name!r} has no lidar (its file's lidar: block)")
        if opt.kidnap_at is not None:
            raise ConfigError("planner amcl: no kidnapping (AMCL does not detect one)")
        return AMCLAgent(world, seed, cfg)
    # with a kidnapping scheduled a localized robot runs errands (random waypoints on its one
    # estimate) instead of stopping, so that there is something to be kidnapped from
    errands = "random" if opt.kidnap_at is not None else None
    return LocalizationAgent(world, opt.planner, seed, cfg, path_planner=opt.path_planner,
                             while_localized=errands, use_cache=opt.use_cache)


def run_episode(world, config: Config | None = None, seed: int = 0, options: EpisodeOptions | None = None) -> Episode:
    """One kidnapped-robot episode: a SimEnv and a LocalizationAgent stepped in turn until
    localization (after a scheduled kidnapping) or ``config.max_time``; the log, the Decisions
    and the summary. With ``options.out_dir`` the log and summary are written there."""
    cfg = config or Config()
    opt = options or EpisodeOptions()
    wall0 = time.perf_counter()
    env = make_env(world, cfg, seed, opt)
    agent = make_agent(world, cfg, seed, opt)
    out = Path(opt.out_dir) if opt.out_dir else None
    rec = _Recorder(EpisodeLog(out / "events.jsonl" if out else None), opt.progress or (lambda s: None),
                    agent, env, opt.oracle)
    made = []  # every Decision of the agent's planner, as it plans
    agent.subscribe(on_event=rec.pending.append, on_decision=made.append)
    det = env.reset()
    cmd = agent.step(det, scan=env.last_scan)
    rec.after_step(det)
    n_executed = len(made)
    while not rec.finished(opt.kidnap_at) and env.t < cfg.max_time - 1e-9:
        issued_while_initializing = agent.phase == INITIALIZING
        det, odom, bumped = env.step(cmd)
        rec.after_move(issued_while_initializing)
        n_executed = len(made)  # the plans made so far have been acted on
        cmd = agent.step(det, odom, bumped, scan=env.last_scan)
        rec.after_step(det)
    decisions = made[:n_executed]  # a plan made at the last scan was never executed
    summary = rec.summary(world, opt, seed, decisions, time.perf_counter() - wall0)
    rec.log.close()
    if out:
        rec.log.save(out / "log.npz", world)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return Episode(summary=summary, log=rec.log, decisions=decisions)


class _Recorder:
    """The runner's bookkeeping: the agent's events into the log (with the truth's labels),
    one log row per cycle, progress lines, and the metrics of the summary."""

    def __init__(self, log, say, agent, env, oracle: bool):
        self.log, self.say, self.agent, self.env = log, say, agent, env
        self.oracle = oracle
        self.oracle_s = None
        self.pending = []  # the agent's events since the last cycle (it hands them over as they happen)
        self.initial_modes = None
        self.alarms = []  # (time, the belief still held the truth) per detector alarm
        self.reinits = 0
        self.collisions = 0
        self.path_length = 0.0
        self.t_localized = None  # when the belief last became localized
        self.was_localized = False
        self.n_modes = None

    def finished(self, kidnap_at) -> bool:
        # without a kidnapping the episode ends at localization; with one, at a localization
        # reached after it (a belief localized before it only misleads the robot)
        # (an ambiguous agent has stopped: no motion can tell its hypotheses apart)
        k = self.env.kidnapped_at
        if kidnap_at is None and self.agent.ambiguous:
            return True
        return self.agent.localized and (kidnap_at is None or (k is not None and self.t_localized > k))

    def after_move(self, while_initializing: bool):
        env = self.env
        if env.last_kidnapped:
            self.log.event(env.kidnapped_at, "kidnap", pose=env.pose)
            self.say(f"t={env.kidnapped_at:6.1f}s kidnapped to {env.kidnap_to.round(3).tolist()}")
        if env.last_bumped:
            self.collisions += 1
            self.log.event(env.t - env.dt, "collision", pose=env.pose)
        if not while_initializing:  # the turning in place of an initialization is not travel
            self.path_length += env.last_travel

    def after_step(self, det):
        agent, env, t = self.agent, self.env, self.env.t
        b = agent.belief if agent.belief is not None else GaussianMixtureBelief.empty()
        if agent.phase != INITIALIZING:
            if self.n_modes is not None and len(b) != self.n_modes:
                self.say(f"t={t:6.1f}s modes {self.n_modes} -> {len(b)}")
            self.n_modes = len(b)
        else:
            self.n_modes = None
        events = self.pending[:]
        self.pending.clear()  # (the agent holds this list's append)
        for ev in events:
            self._record(ev)
        self.log.step(t, env.pose, env.last_u, env.last_bumped, det, b, env.last_scan)
        if agent.localized and not self.was_localized:
            self.t_localized = t
        self.was_localized = agent.localized

    def _record(self, ev):
        env, t = self.env, ev["t"]
        kind = ev["type"]
        data = {k: v for k, v in ev.items() if k not in ("t", "type")}
        if kind == "kidnap_suspected":  # labelled with the truth, for the benchmark only
            held = truth_held(data.pop("means"), env.pose)
            self.alarms.append((t, held))
            data["truth_held"] = held
            what = "the bumps" if data.get("cause") == "bumps" else "the scans"
            self.say(f"t={t:6.1f}s the belief no longer explains {what}: global re-initialization")
        self.log.event(t, kind, **data)
        if kind == "init_start":
            self.say(f"t={t:6.1f}s initializing: {ev['prior_modes']} prior modes; still scans, then turning in place")
        elif kind == "init_restart":
            self.say(f"t={t:6.1f}s {ev['modes']} modes left one at one scan: initializing again from here")
        elif kind == "init":
            self._on_init(ev)
        elif kind == "replan" and ev["planner"] == self.agent.planner.name:
            best = next((c for k, c in enumerate(ev["candidates"]) if k == ev["chosen"]), None)
            self.say(f"t={t:6.1f}s replan ({ev['reason']}): {ev['modes']} modes, "
                     + (f"candidate {ev['chosen']} of {len(ev['candidates'])} (mode {best['mode_id']}), "
                        f"score {best['score']:.3f}" if best else f"fallback: {ev['fallback']}" if ev["fallback"]
                        else f"{ev['planner']} motion")
                     + f", {ev['wall_s']:.2f}s")

    def _on_init(self, ev):
        t = ev["t"]
        if self.initial_modes is None:
            self.initial_modes = ev["modes"]
            if self.oracle:
                from .oracle import oracle_travel_time

                travel = oracle_travel_time(self.agent.context, self.agent.belief, self.env.pose)
                self.oracle_s = None if travel is None else round(t + travel, 6)
            self.say(f"t={t:6.1f}s init: {ev['prior_modes']} prior modes -> {ev['modes']} after "
                     f"{ev['updates']} scans and {ev['turn_steps']} turning steps")
        else:
            self.reinits += 1
            self.say(f"t={t:6.1f}s re-init: {ev['prior_modes']} prior modes -> {ev['modes']}")

    def summary(self, world, opt, seed, decisions, wall_s) -> dict:
        agent, env = self.agent, self.env
        truth, localized = env.pose, agent.localized
        best = agent.estimate
        err, herr = pose_errors((best.x, best.y, best.theta), truth) if best is not None else (None, None)
        correct = bool(localized and is_correct((best.x, best.y, best.theta), truth))
        if localized:
            self.log.event(env.t, "result", mode=best.mode_id, correct=correct, error_m=err, heading_error_rad=herr)
        k = env.kidnapped_at
        after = [a for a, _ in self.alarms if k is not None and a >= k]
        s = {
            "world": world.name, "planner": opt.planner, "seed": int(seed),
            "true_start": [round(float(v), 6) for v in env.start],
            "initial_modes": int(self.initial_modes or 0),
            "localized": bool(localized), "correct": correct,
            "final_error_m": None if err is None else round(err, 6),
            "final_heading_error_rad": None if herr is None else round(herr, 6),
            "time_to_localize_s": round(self.t_localized, 6) if localized else None,
            "path_length_m": round(self.path_length, 6),
            "replans": len(decisions), "collisions": int(self.collisions),
            "planning_wall_s": round(sum(d.wall_s for d in decisions), 6),
            "wall_s": round(wall_s, 6), "sim_time_s": round(env.t, 6), "peak_rss_mb": peak_rss_mb(),
            "p_miss": opt.p_miss, "false_positive_rate": opt.false_positive_rate, "noise_scale": opt.noise_scale,
            "kidnap_at": opt.kidnap_at,
            "kidnap_to": None if env.kidnap_to is None else [round(float(v), 6) for v in env.kidnap_to],
            "kidnap_detected": bool(after),
            "kidnap_detect_delay_s": round(after[0] - k, 6) if after else None,
            "detector_alarms": len(self.alarms),
            # alarms before any kidnapping while a mode still held the truth (alarms that found the
            # true mode lost are recoveries, counted in detector_alarms only)
            "false_alarms": sum(1 for a, held in self.alarms if held and (k is None or a < k)),
            "reinits": self.reinits,
            # the final estimate's certificate against the map's look-alikes (m3p.belief.lookalikes)
            "certified": bool(best is not None and best.certified),
            "margin": None if best is None or best.margin is None else _finite(best.margin),
            "lookalikes_tested": _tested(agent, best),
            # no view of the map tells the remaining hypotheses apart: the places it holds
            "ambiguous": bool(agent.ambiguous),
            "ambiguous_places": ([[round(e.x, 3), round(e.y, 3), round(e.theta, 3)] for e in agent.modes]
                                 if agent.ambiguous else None),
            "software": software(),  # what made it: m3p's and the libraries' versions, the CPU
        }
        if opt.oracle:
            # the bound: initialization, then the shortest travel to a pose that tells the truth apart
            s["oracle_time_s"] = self.oracle_s
            s["oracle_ratio"] = (round(self.t_localized / self.oracle_s, 6) if localized and self.oracle_s else None)
        return s


def _finite(x):
    """A margin for JSON: rounded, or the strings "inf" / "-inf"."""
    return round(float(x), 3) if np.isfinite(x) else ("inf" if x > 0 else "-inf")


def _tested(agent, best) -> int:
    if agent.lookalikes is None or best is None:
        return 0
    return len(agent.lookalikes.elsewhere(np.array([best.x, best.y, best.theta]), best.cov))


def peak_rss_mb():
    """The process's peak resident memory so far (MB; None where the OS does not say)."""
    try:
        import resource
    except ImportError:  # not on Windows
        return None
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
