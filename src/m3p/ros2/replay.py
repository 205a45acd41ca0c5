"""Replaying recorded ROS 2 data through a LocalizationAgent, and recording simulated episodes
in the same topics (``m3p replay``, ``m3p run --bag``).

The replay is passive: the robot was driven by someone else. Each scan, in time order, goes to
``agent.observe`` with the odometry since the previous scan; where the agent is not
initializing, ``agent.decide`` gives what M3P would have commanded, published but not obeyed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..agent import INITIALIZING, Estimate, LocalizationAgent
from ..belief.mixture import GaussianMixtureBelief
from ..models.sensor import Detections
from ..sim.log import EpisodeLog
from ..sim.metrics import is_correct
from ..models.lidar import LaserScan
from . import (DETECTIONS, LASER_SCAN, ODOMETRY, POSE, POSES, TWIST, detections_msg, laser_scan_msg, modes_msg,
               odometry_msg, pose_msg, twist_msg)
from .bag import McapWriter, read_cycles

MODES_PUBLISHED = 200  # /m3p/modes holds at most this many (the heaviest)


def replay_bag(world, bag: Path, out: Path, *, config=None, planner: str = "m3p", seed: int = 0,
               odom_topic: str = "/odom", detections_topic: str = "/landmarks", scan_topic: str = "/scan",
               say=None) -> dict:
    """Feed the bag to an agent; write ``out/m3p.mcap``, ``out/summary.json`` and the log the
    replay viewer reads. Returns the summary. A world with a lidar reads its scans on
    ``scan_topic`` (the cycles are then the laser's scans)."""
    say = say or (lambda s: None)
    contents = read_cycles(bag, odom_topic, detections_topic, scan_topic=scan_topic if world.lidar else None)
    if world.lidar is not None and contents.cycles and all(c.laser is None for c in contents.cycles):
        say(f"the bag has no {scan_topic}: replaying the detections only")
    for reason, n in contents.skipped.items():
        say(f"skipped {n} {reason}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    agent = LocalizationAgent(world, planner=planner, seed=seed, config=config)
    truth = _truth_lookup(contents.ground_truth)
    log = EpisodeLog(out / "events.jsonl")
    rec = _Timeline()
    pending = []
    agent.subscribe(on_event=pending.append, on_decision=rec.decision)
    with McapWriter(out / "m3p.mcap") as bagw:
        make = bagw.make
        for c in contents.cycles:
            cmd = agent.observe(c.detections, c.odometry, scan=c.laser)
            if cmd is None:
                cmd = agent.decide()
            rec.after(agent, c.t)
            _publish(bagw, make, agent, c.t, cmd)
            pose = truth(c.t) if truth else _heaviest(agent)
            u = np.zeros(2) if c.odometry is None else np.array(c.odometry[:2])
            det = Detections(np.array([d.id for d in c.detections], dtype=np.int64),
                             np.array([[d.range, d.bearing] for d in c.detections], dtype=float).reshape(-1, 2))
            for ev in pending:
                log.event(ev["t"], ev["type"], **{k: v for k, v in ev.items() if k not in ("t", "type")})
                if ev["type"] == "init" and rec.init is None:
                    rec.init = ev
            pending.clear()
            b = agent.belief if agent.belief is not None else GaussianMixtureBelief.empty()
            log.step(c.t, pose, u, False, det, b, c.laser)
    log.close()
    log.save(out / "log.npz", world)
    summary = rec.summary(agent, world, bag, contents, truth, seed)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _publish(bagw, make, agent, t, cmd):
    bagw.write("/m3p/cmd_vel", TWIST, t, twist_msg(make, cmd.v, cmd.omega))
    if agent.belief is None or len(agent.belief) == 0 or agent.phase == INITIALIZING:
        return
    bagw.write("/m3p/pose", POSE, t, pose_msg(make, t, agent.estimate))
    modes = sorted(agent.modes, key=lambda e: -e.weight)[:MODES_PUBLISHED]
    bagw.write("/m3p/modes", POSES, t, modes_msg(make, t, modes))


def _heaviest(agent):
    e = agent.estimate if agent.belief is not None and len(agent.belief) else None
    return np.zeros(3) if e is None else np.array([e.x, e.y, e.theta])


def _truth_lookup(samples):
    if not samples:
        return None
    a = np.array(samples)
    return lambda t: a[min(int(np.searchsorted(a[:, 0], t - 1e-6)), len(a) - 1), 1:]


class _Timeline:
    """Modes over time and the first localization, for the summary."""

    def __init__(self):
        self.init = None  # the first initialization's event
        self.replans = 0
        self.modes = []  # (t, count)
        self.t_localized = None

    def decision(self, _):
        self.replans += 1

    def after(self, agent, t):
        n = 0 if agent.belief is None else len(agent.belief)
        if not self.modes or self.modes[-1][1] != n:
            self.modes.append((round(t, 3), n))
        if agent.localized and self.t_localized is None:
            self.t_localized = t

    def summary(self, agent, world, bag, contents, truth, seed) -> dict:
        est = agent.estimate if agent.localized else None
        init = self.init
        s = {"bag": str(bag), "world": world.name, "planner": agent.planner.name, "seed": seed,
             "scans": len(contents.cycles), "replans": self.replans,
             "initial_modes": None if init is None else int(init["modes"]),
             "duration_s": round(contents.cycles[-1].t - contents.cycles[0].t, 3) if contents.cycles else 0.0,
             "localized": agent.localized, "time_to_localize_s": None, "localized_at_stamp_s": None, "pose": None,
             "modes_over_time": self.modes, "skipped": contents.skipped, "ground_truth": truth is not None}
        if self.t_localized is not None:
            s["time_to_localize_s"] = round(self.t_localized - contents.cycles[0].t, 3)  # from the first scan
            s["localized_at_stamp_s"] = round(self.t_localized, 6)
        if est is not None:
            s["pose"] = [round(est.x, 6), round(est.y, 6), round(est.theta, 6)]
            if truth is not None:
                s["correct"] = bool(is_correct(np.array(s["pose"]), truth(contents.cycles[-1].t)))
        return s


def write_episode_bag(arrays, path: Path):
    """A simulated episode's log (``m3p.sim.log`` arrays) as a bag: ``/odom``, ``/landmarks``
    and ``/scan`` (what the robot reported; ``/scan`` where it has a lidar), ``/ground_truth``,
    and the agent's ``/m3p/pose``, ``/m3p/modes`` and ``/m3p/cmd_vel``."""
    t, truth, u, hit = arrays["t"], arrays["true_pose"], arrays["u"], arrays["collided"]
    do, mo = arrays["det_offsets"], arrays["mode_offsets"]
    with McapWriter(Path(path)) as w:
        make = w.make
        for k in range(len(t)):
            tk = float(t[k])
            # the odometry of the cycle that ended at this scan: the command held, or none on a bump
            v, om = (0.0, 0.0) if (k == 0 or hit[k]) else (float(u[k, 0]), float(u[k, 1]))
            w.write("/odom", ODOMETRY, tk, odometry_msg(make, tk, (0.0, 0.0, 0.0), v, om))
            w.write("/ground_truth", ODOMETRY, tk, odometry_msg(make, tk, truth[k], v, om, frame="map"))
            sl = slice(do[k], do[k + 1])
            w.write("/landmarks", DETECTIONS, tk, detections_msg(make, tk, arrays["det_ids"][sl], arrays["det_z"][sl]))
            scan = _logged_scan(arrays, k)
            if scan is not None:
                w.write("/scan", LASER_SCAN, tk, laser_scan_msg(make, tk, scan))
            ms = slice(mo[k], mo[k + 1])
            if ms.stop > ms.start:
                lw = arrays["log_weights"][ms]
                ests = [Estimate(*arrays["means"][ms][i], cov=arrays["covs"][ms][i], weight=float(np.exp(lw[i])))
                        for i in np.argsort(-lw)[:MODES_PUBLISHED]]
                w.write("/m3p/pose", POSE, tk, pose_msg(make, tk, ests[0]))
                w.write("/m3p/modes", POSES, tk, modes_msg(make, tk, ests))
            if k + 1 < len(t):
                w.write("/m3p/cmd_vel", TWIST, tk, twist_msg(make, float(u[k + 1, 0]), float(u[k + 1, 1])))


def _logged_scan(arrays, k):
    """The laser's scan at log step k, or None (none there, or a log from before scans were kept)."""
    if "scan_meta" not in arrays or not np.isfinite(arrays["scan_meta"][k, 0]):
        return None
    o = arrays["scan_offsets"]
    return LaserScan(arrays["scan_ranges"][o[k]:o[k + 1]].astype(float), *arrays["scan_meta"][k])
