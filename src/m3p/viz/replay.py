"""``m3p view RUN_DIR``: one self-contained HTML file that replays an episode in the browser.

The data (map, true path, every mode at every step, scans, replans with their candidates,
events) and the script are written into ``replay.html`` itself: no server, no network. Each
candidate plan is stored twice: as the planner drew it, in the frame of the mode it was made
for, and where the robot actually drives it (the controller follows the path with that mode's
estimate, so from the true pose the robot traces the path moved by truth (-) mode).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from ..sim.log import load_log
from ..sim.metrics import near_truth
from .frames import as_driven, true_pose_at

MAX_MODES_DRAWN = 64  # per step, heaviest first: a prior of 10^5 modes is shown by its count
SCAN_BEAMS_DRAWN = 90  # per laser scan, evenly spread: the page stays small over a long episode


def _r(a, nd=3):
    return np.round(np.asarray(a, dtype=float), nd).tolist()


def _steps(arrays):
    off, do = arrays["mode_offsets"], arrays["det_offsets"]
    counts = arrays["mode_count"] if "mode_count" in arrays else np.diff(off)
    out = []
    for k in range(len(arrays["t"])):
        s = slice(off[k], off[k + 1])
        lw = arrays["log_weights"][s]
        order = np.argsort(-lw, kind="stable")[:MAX_MODES_DRAWN]
        covs = arrays["covs"][s][order]
        out.append({
            "t": round(float(arrays["t"][k]), 3), "pose": _r(arrays["true_pose"][k], 4),
            "n": int(counts[k]), "bump": bool(arrays["collided"][k]),
            "ids": arrays["mode_ids"][s][order].tolist(), "mu": _r(arrays["means"][s][order], 4),
            "w": _r(np.exp(lw[order]), 4), "cov": _r(covs[:, :2, :2].reshape(-1, 4), 6),
            "hstd": _r(np.sqrt(np.maximum(covs[:, 2, 2], 0.0)), 4),
            "det": [[int(i), round(float(z[0]), 3), round(float(z[1]), 4)]
                    for i, z in zip(arrays["det_ids"][do[k]:do[k + 1]], arrays["det_z"][do[k]:do[k + 1]])],
            "scan": _scan(arrays, k),
        })
    return out


def _scan(arrays, k):
    """Step k's laser scan as the page draws it: [first angle, increment, ranges (None: no
    return)] of at most SCAN_BEAMS_DRAWN beams, or None."""
    if "scan_meta" not in arrays or not np.isfinite(arrays["scan_meta"][k, 0]):
        return None
    o, (a0, inc, lo, hi) = arrays["scan_offsets"], arrays["scan_meta"][k]
    r = arrays["scan_ranges"][o[k]:o[k + 1]].astype(float)
    step = max(1, -(-len(r) // SCAN_BEAMS_DRAWN))
    r = r[::step]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= lo) & (r <= hi)
    return [round(float(a0), 4), round(float(inc * step), 5), [round(float(x), 2) if g else None for x, g in zip(r, ok)]]


def _nats(m) -> str:
    """A margin as the page prints it (JSON has no infinity)."""
    return "n/a" if m is None else (f"{m:.1f} nats" if np.isfinite(m) else ("inf" if m > 0 else "-inf"))


def _replans(events, steps):
    out = []
    for e in events:
        if e["type"] != "replan":
            continue
        truth = true_pose_at([s["t"] for s in steps], [s["pose"] for s in steps], e["t"])
        means = np.asarray(e["means"], dtype=float).reshape(-1, 3)
        ids = list(e["ids"])
        cands = []
        for k, c in enumerate(e["candidates"]):
            path = np.asarray(c["path"], dtype=float).reshape(-1, 2)
            mode = means[ids.index(c["mode_id"])] if c["mode_id"] in ids else truth
            driven = as_driven(path, mode, truth)
            cands.append({"mode_id": int(c["mode_id"]), "score": round(float(c.get("score", 0.0)), 4),
                          "gain": c.get("gain"), "collision_prob": c.get("collision_prob"),
                          "expected_time": c.get("expected_time"), "path": _r(path), "driven": _r(driven),
                          "chosen": k == e["chosen"]})
        out.append({"t": e["t"], "reason": e["reason"], "modes": e["modes"], "planner": e.get("planner", ""),
                    "fallback": e.get("fallback", ""), "wall_s": round(float(e.get("wall_s", 0.0)), 3),
                    "candidates": cands})
    return out


def _true_mode_weight(steps):
    """Per step the weight of the mode within the correctness bounds of the truth (0 if none)."""
    out = []
    for s in steps:
        if not s["mu"]:
            out.append(None)
            continue
        ok = near_truth(s["mu"], np.array(s["pose"]))
        out.append(round(float(np.array(s["w"])[ok].max()), 4) if ok.any() else 0.0)
    return out


def replay_data(run_dir: Path) -> dict:
    run_dir = Path(run_dir)
    arrays, events = load_log(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    steps = _steps(arrays)
    ids, counts = np.unique(arrays["landmark_ids"], return_counts=True)
    per_id = dict(zip(ids.tolist(), counts.tolist()))
    marks = [{"t": e["t"], "type": e["type"]} for e in events
             if e["type"] in ("prune", "merge", "collision", "bump", "kidnap", "kidnap_suspected", "init", "localized")]
    return {
        "summary": summary, "bounds": _r(arrays["bounds"]), "walls": _r(arrays["walls"]),
        "landmarks": [[round(float(x), 3), round(float(y), 3), int(i), int(per_id[int(i)])]
                      for (x, y), i in zip(arrays["landmark_xy"], arrays["landmark_ids"])],
        "steps": steps, "replans": _replans(events, steps), "events": marks,
        "true_weight": _true_mode_weight(steps), "max_modes_drawn": MAX_MODES_DRAWN,
        "prior_modes": next((e.get("prior_modes") for e in events if e["type"] == "init"), None),
        # the look-alike places each localization's certificate was tested against (grey circles)
        "certificates": [{"t": e["t"], "tested": _r(np.asarray(e["lookalikes"], dtype=float).reshape(-1, 3), 3),
                          "margin": _nats(e.get("margin"))} for e in events
                         if e["type"] == "localized" and "lookalikes" in e],
    }


def write_replay(run_dir: Path, out: Path | None = None) -> Path:
    """Write ``run_dir/replay.html`` (or ``out``); returns the path."""
    run_dir = Path(run_dir)
    out = Path(out) if out is not None else run_dir / "replay.html"
    data = json.dumps(replay_data(run_dir), separators=(",", ":"))
    page = resources.files("m3p.viz").joinpath("replay.html").read_text()
    # the data sits in a JSON script element; "</" must not end it early
    out.write_text(page.replace("__M3P_DATA__", data.replace("</", "<\\/")))
    return out
