"""The episode log: every step in arrays (``log.npz``) and every event as a JSON line
(``events.jsonl``). All figures are drawn from these files.

log.npz (N steps; variable-size parts flattened with offsets, row k in [off[k], off[k+1])):
  t (N,) s; true_pose (N, 3); u (N, 2); collided (N,) bool;
  det_offsets (N+1,), det_ids (D,), det_z (D, 2);
  mode_offsets (N+1,), mode_ids (Q,), means (Q, 3), covs (Q, 3, 3), log_weights (Q,), beta (Q,);
  mode_count (N,) the number of modes at each step (a step with more than LOG_MODES_MAX modes,
  the dense prior of an initialization, keeps its count only);
  scan_offsets (N+1,), scan_ranges (R,) float32, scan_meta (N, 4) (angle_min, angle_increment,
  range_min, range_max; nan at a step without a laser scan): the lidar's scans
  landmark_xy, landmark_ids, walls (every edge that blocks sight: walls, obstacles, map cells),
  bounds: the world, for plotting without the world file.
events.jsonl: one object a line with "t" and "type": the agent's events (init_start, init_restart, init, replan with every
  candidate, its path, target and score and the chosen index, fallback, rollouts_truncated,
  prune, merge, inconsistent, bump, kidnap_suspected labelled ``truth_held``, reset, localized)
  and the simulator's (kidnap, collision, and result: the final localization against the truth).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

LOG_MODES_MAX = 2000  # a step with more modes keeps only their count


class EpisodeLog:
    """An episode's record: one row per cycle (time, true pose, command, contact, detections, every
    mode) and the events, written to ``events_path`` as they happen."""
    def __init__(self, events_path: Path | None = None):
        self.t, self.true_pose, self.u, self.collided = [], [], [], []
        self.det_ids, self.det_z, self.det_n = [], [], []
        self.mode_ids, self.means, self.covs, self.logw, self.beta, self.mode_n = [], [], [], [], [], []
        self.mode_count = []
        self.scan_ranges, self.scan_meta = [], []
        self.events = []
        self._fh = None
        if events_path is not None:  # written as they happen: an interrupted run keeps them
            events_path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(events_path, "w")

    def step(self, t, true_pose, u, collided, det, belief, scan=None):
        """Record one cycle (``scan``: the laser's LaserScan, where there is one)."""
        self.t.append(t)
        self.true_pose.append(np.array(true_pose, dtype=float))
        self.u.append(np.array(u, dtype=float))
        self.collided.append(bool(collided))
        self.det_ids.append(det.ids)
        self.det_z.append(det.z)
        self.det_n.append(len(det))
        self.mode_count.append(len(belief))
        if scan is None:
            self.scan_ranges.append(np.zeros(0, dtype=np.float32))
            self.scan_meta.append(np.full(4, np.nan))
        else:
            self.scan_ranges.append(np.asarray(scan.ranges, dtype=np.float32))
            self.scan_meta.append(np.array([scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max]))
        if len(belief) > LOG_MODES_MAX:
            belief = belief.subset(np.zeros(len(belief), dtype=bool))
        self.mode_ids.append(belief.ids)
        self.means.append(belief.means)
        self.covs.append(belief.covs)
        self.logw.append(belief.log_weights)
        self.beta.append(belief.beta)
        self.mode_n.append(len(belief))

    def event(self, t, type_, **data):
        """Record an event (and write it to the events file at once)."""
        ev = {"t": round(float(t), 6), "type": type_, **data}
        self.events.append(ev)
        if self._fh is not None:
            self._fh.write(json.dumps(ev, default=_jsonable) + "\n")
            self._fh.flush()

    def close(self):
        """Close the events file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def save(self, path: Path, world):
        """Write the per-cycle arrays as ``log.npz``."""
        np.savez_compressed(path, **self.arrays(world))

    def arrays(self, world) -> dict:
        """The log as the arrays log.npz holds (load_log returns the same)."""
        def offs(n):
            return np.concatenate([[0], np.cumsum(n)]).astype(np.int64)

        def cat(xs, shape):
            return np.concatenate(xs) if xs else np.zeros((0,) + shape)

        return dict(
            t=np.array(self.t), true_pose=np.array(self.true_pose).reshape(-1, 3),
            u=np.array(self.u).reshape(-1, 2), collided=np.array(self.collided, dtype=bool),
            det_offsets=offs(self.det_n), det_ids=cat(self.det_ids, ()).astype(np.int64),
            det_z=cat(self.det_z, (2,)), mode_offsets=offs(self.mode_n),
            mode_ids=cat(self.mode_ids, ()).astype(np.int64), means=cat(self.means, (3,)),
            covs=cat(self.covs, (3, 3)), log_weights=cat(self.logw, ()), beta=cat(self.beta, ()),
            mode_count=np.array(self.mode_count, dtype=np.int64),
            scan_offsets=offs([len(r) for r in self.scan_ranges]),
            scan_ranges=cat(self.scan_ranges, ()).astype(np.float32), scan_meta=np.array(self.scan_meta).reshape(-1, 4),
            landmark_xy=world.landmark_xy, landmark_ids=world.landmark_ids, landmark_yaw=world.landmark_yaw,
            walls=world.occluders,  # walls, obstacles' outlines and the map's cell boundaries
            bounds=world.bounds)


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    raise TypeError(type(o).__name__)


def load_log(directory: Path):
    """(arrays dict, events list) of a run directory."""
    directory = Path(directory)
    with np.load(directory / "log.npz", allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    events = [json.loads(l) for l in (directory / "events.jsonl").read_text().splitlines() if l.strip()]
    return arrays, events
