"""The soak benchmark behind `m3p perf --soak HOURS`: one agent kept running for hours.

A simulated robot in a building is kidnapped every ``kidnap_every_s`` to a pose drawn from free
space; it is never told. While the agent localizes, it drives (:meth:`LocalizationAgent.decide`);
once it is localized an outside driver drives it, as a robot's own navigation would: random
collision-free waypoints on the agent's estimate (m3p's ``random`` planner, run by the caller).
What is measured: whether each kidnapping was noticed and the robot localized again, correctly,
before the next; the process's peak memory at each simulated hour (an agent that runs for days
keeps a bounded history); and any exception. One seed in, the same run.
"""

from __future__ import annotations

import time
import traceback

import numpy as np

from .agent import LocalizationAgent, make_context
from .config import Config
from .planning.registry import make_planner
from .sim.env import SimEnv
from .sim.metrics import is_correct
from .sim.runner import peak_rss_mb


class _Kidnappings:
    """Each kidnapping's fate, from the agent's events: noticed (the agent restarted global
    localization), localized again, correctly or not, and certified (the estimate's certificate
    against the map's look-alikes, while the robot drives on), before the next."""

    def __init__(self):
        self.rows = []

    def kidnapped(self, t):
        self.rows.append({"t": round(t, 3), "noticed_s": None, "localized_s": None, "correct": None,
                          "certified_s": None, "certified_correct": None})

    def check_certificate(self, agent, env):
        """Once localized after the last kidnapping: when the estimate was first certified, and
        whether it was right then."""
        row = self.rows[-1] if self.rows else None
        if row is None or row["localized_s"] is None or row["certified_s"] is not None or not agent.localized:
            return
        best = agent.estimate
        if best.certified:
            row["certified_s"] = round(env.t - row["t"], 3)
            row["certified_correct"] = bool(is_correct((best.x, best.y, best.theta), env.pose))

    def on_event(self, ev, env, agent):
        if not self.rows:
            return
        row = self.rows[-1]
        if ev["type"] == "reset" and row["noticed_s"] is None:
            row["noticed_s"] = round(ev["t"] - row["t"], 3)
        elif ev["type"] == "localized" and row["noticed_s"] is not None and row["localized_s"] is None:
            best = agent.estimate
            row["localized_s"] = round(ev["t"] - row["t"], 3)
            row["correct"] = bool(is_correct((best.x, best.y, best.theta), env.pose))


def soak(world, hours: float = 8.0, kidnap_every_s: float = 600.0, seed: int = 0, config: Config | None = None,
         progress=None) -> dict:
    """Run one agent in ``world`` for ``hours`` of simulated time (see the module's text).
    ``progress``: a callable taking one line per simulated hour, or None. Returns the figures."""
    cfg = config or Config()
    ctx = make_context(world, cfg)
    env = SimEnv(world, seed, start_clearance=cfg.planner.clearance_margin)
    agent = LocalizationAgent(world, "m3p", seed, cfg, context=ctx)
    driver = make_planner("random", ctx)  # the robot's own navigation, outside the agent
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(8)[-1])  # kidnap poses and the driver
    fates = _Kidnappings()
    agent.subscribe(on_event=lambda ev: fates.on_event(ev, env, agent))
    end, next_kidnap, next_hour = 3600.0 * hours, kidnap_every_s, 3600.0
    peaks, driving, error, wall0 = [], None, None, time.perf_counter()
    try:
        cmd = agent.step(env.reset())
        while env.t < end:
            if env.t >= next_kidnap:
                env.kidnap(world.sample_free(1, rng=rng, margin=cfg.planner.clearance_margin)[0])
                fates.kidnapped(env.t)
                next_kidnap += kidnap_every_s
            det, odom, bumped = env.step(cmd)
            cmd = agent.observe(det, odom, bumped, commanded=cmd)
            fates.check_certificate(agent, env)
            if cmd is None and agent.localized:
                driving = _drive(driver, agent, driving, rng)
                cmd = driving.command
            elif cmd is None:
                driving, cmd = None, agent.decide()
            if env.t >= next_hour:
                peaks.append(peak_rss_mb())
                next_hour += 3600.0
                if progress:
                    progress(f"hour {len(peaks)}: {len(fates.rows)} kidnappings, peak RSS {peaks[-1]:.0f} MB")
    except Exception:  # reported, not raised: the figures so far are the benchmark's result
        error = traceback.format_exc()
    rows = fates.rows[:-1] if fates.rows and env.t - fates.rows[-1]["t"] < kidnap_every_s - 1e-6 else fates.rows
    return {"world": world.name, "hours": hours, "kidnap_every_s": kidnap_every_s, "seed": seed,
            "sim_time_s": round(env.t, 3), "wall_s": round(time.perf_counter() - wall0, 1),
            "kidnappings": len(rows), "noticed": sum(r["noticed_s"] is not None for r in rows),
            "recovered": sum(bool(r["correct"]) for r in rows),
            "wrong": sum(r["correct"] is False for r in rows),
            "certified": sum(r["certified_s"] is not None for r in rows),
            "certified_wrong": sum(r["certified_correct"] is False for r in rows),
            "peak_rss_mb_by_hour": peaks,
            "rss_growth_after_hour_1_mb": (round(peaks[-1] - peaks[0], 1)
                                           if len(peaks) > 1 and peaks[0] is not None else None),
            "events_kept": len(agent.events), "decisions_kept": len(agent.decisions), "replans": agent.replans,
            "exception": error, "per_kidnapping": rows}


class _Driving:
    """The outside driver's current errand: a policy of the ``random`` planner on the estimate."""

    def __init__(self, policy, ids):
        self.policy, self.ids, self.command = policy, ids, (0.0, 0.0)


def _drive(driver, agent, driving, rng):
    b = agent.belief
    policy, ids = (None, None) if driving is None else (driving.policy, driving.ids)
    if driver.needs_replan(policy, b, ids, check_collision=False):
        driving = _Driving(driver.plan(b, rng=rng).policy, b.ids.copy())
    u = agent.motion.clip_controls(driving.policy.control(b))
    driving.command = (float(u[0]), float(u[1]))
    return driving
