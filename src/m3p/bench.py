"""`m3p bench`: many kidnappings, every planner, one machine or a Dask cluster (issue 3).

Every finished episode is appended at once to DIR/episodes.jsonl (the summary of `m3p run
--json`, which already names the world and the planner, plus the oracle bound and the replans'
(modes, wall time)); running the same command again skips what is there, so an interrupted
benchmark loses nothing. A failing episode is recorded with its error and never stops the
others. Seeds fix the kidnapped pose: every planner gets the same poses.
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from .config import Config
from .config_file import canonical, with_overrides
from .errors import ConfigError, M3PError


def parse_seeds(text: str) -> list[int]:
    """'A:B' (half-open) or '1,5,9'."""
    text = text.strip()
    try:
        if ":" in text:
            a, b = (int(v) for v in text.split(":"))
            if a >= b:
                raise ConfigError(f"seeds: in A:B, A must be below B, got {text!r}")
            seeds = list(range(a, b))
        else:
            seeds = list(dict.fromkeys(int(v) for v in text.split(",") if v.strip()))  # duplicates once
    except ValueError:
        raise ConfigError(f"seeds: expected A:B or a comma list of integers, got {text!r}") from None
    if not seeds:
        raise ConfigError(f"seeds: {text!r} gives no seed")
    if min(seeds) < 0:
        raise ConfigError("seeds: must be >= 0")
    return seeds


NO_FAULTS = {"p_miss": 0.0, "false_positive_rate": 0.0, "noise_scale": 1.0}
FAULT_KEYS = tuple(NO_FAULTS)
# everything but world, planner and seed that makes an episode what it is, with the value that
# records written before the setting existed had
DEFAULTS = {**NO_FAULTS, "path_planner": "grid", "weight_model": "detection", "kidnap_at": None, "kidnap_to": None,
            "config": None}


def _norm(k, v):
    if k in NO_FAULTS or (k == "kidnap_at" and v is not None):
        return float(v)
    if k == "kidnap_to" and v is not None:
        return tuple(round(float(x), 6) for x in v)
    if k == "config":
        return canonical(v)
    return v


def settings_key(settings: dict) -> tuple:
    """The part of an episode's identity that its settings make (faults, options, config), hashable."""
    return tuple(_norm(k, settings.get(k, d)) for k, d in DEFAULTS.items())


def episode_key(rec: dict) -> tuple:
    """What identifies an episode of a benchmark: world, planner, seed and its settings (the
    faults, the path planner, the weight model, the kidnapping, the parameters of --config)."""
    return (rec["world"], rec["planner"], int(rec["seed"])) + settings_key(rec)


def run_one(world_spec: str, planner: str, seed: int, max_time: float, settings: dict | None = None,
            run_dir: str | None = None) -> dict:
    """One episode as a JSON-able record; never raises (errors are recorded). ``settings``:
    any of DEFAULTS (the true robot's faults, path_planner, weight_model, kidnap_at, kidnap_to,
    config: parameter overrides as :func:`m3p.config_file.with_overrides` takes them).
    ``run_dir``: also keep the episode's log there, with its replay.html."""
    t0 = time.perf_counter()
    st = {**DEFAULTS, **(settings or {})}
    try:
        from .config import Config, TrackerConfig
        from .sim import EpisodeOptions, run_episode
        from .world import load_world

        world = load_world(world_spec)
        cfg = Config(tracker=TrackerConfig(weight_model=st["weight_model"]), max_time=max_time)
        cfg = with_overrides(cfg, st["config"] or {})
        opts = {k: st[k] for k in (*FAULT_KEYS, "path_planner", "kidnap_at", "kidnap_to")}
        ep = run_episode(world, cfg, seed=seed, options=EpisodeOptions(planner=planner, oracle=True, out_dir=run_dir,
                                                                       **opts))
        rec = dict(ep.summary)
        rec["replan_detail"] = [[int(d.n_modes), round(float(d.wall_s), 6)] for d in ep.decisions]
        if run_dir is not None:
            rec["run_dir"] = str(run_dir)
            try:
                from .viz.replay import write_replay

                write_replay(Path(run_dir))
            except Exception as e:  # the episode stands without its replay
                rec["replay_error"] = f"{type(e).__name__}: {e}"
    except Exception as e:  # recorded, never stops the others
        rec = {"planner": planner, "seed": int(seed), "error": f"{type(e).__name__}: {e}",
               "traceback": traceback.format_exc(limit=5), "wall_s": round(time.perf_counter() - t0, 6), **st}
    rec["world"] = world_spec
    rec["planner"] = planner
    rec["path_planner"], rec["weight_model"] = st["path_planner"], st["weight_model"]
    if st["config"]:
        rec["config"] = st["config"]
    rec["max_time_s"] = float(max_time)
    return rec


def read_episodes(path: Path) -> list[dict]:
    """Records of an episodes.jsonl; a torn last line (a crash mid-write) is skipped."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and {"world", "planner", "seed"} <= rec.keys():
            out.append(rec)
    return out


def world_title(w: str) -> str:
    """A world's name for titles and directories: a built-in name as it is, a file by its stem."""
    return Path(w).stem if ("/" in w or w.endswith((".yaml", ".yml", ".json"))) else w


def _run_dir(out: Path, world: str, planner: str, seed: int, settings: dict) -> str:
    """out/runs/<world>-<planner>-s<seed>, plus a short hash of the settings that differ from
    the defaults (so runs with and without faults keep apart)."""
    import hashlib

    stem = world_title(world)
    extra = {k: v for k, v in settings.items() if _norm(k, v) != _norm(k, DEFAULTS[k])}
    tag = "-" + hashlib.sha1(json.dumps(extra, sort_keys=True, default=list).encode()).hexdigest()[:6] if extra else ""
    return str(out / "runs" / f"{stem}-{planner}-s{seed}{tag}")


def _progress_bar(total: int, enabled: bool):
    """A tqdm bar on stderr: episodes done, rate, time left, and the last episode's outcome."""
    from tqdm import tqdm

    return tqdm(total=total, unit="episode", file=sys.stderr, disable=not enabled, dynamic_ncols=True,
                smoothing=0.1)


def _outcome(rec) -> str:
    what = "error" if "error" in rec else ("correct" if rec.get("correct") else "not correct")
    return f"{rec['world']} {rec['planner']} seed {rec['seed']}: {what}"


def run_bench(worlds, planners, seeds, out: Path, *, workers: int = 1, executor: str = "local",
              scheduler: str | None = None, max_time: float = 300.0, settings: dict | None = None,
              progress=True, keep_runs: bool = False) -> list[dict]:
    """Run what is not yet in out/episodes.jsonl; return every record of the benchmark.
    ``settings`` (any of DEFAULTS: the true robot's faults p_miss, false_positive_rate,
    noise_scale; path_planner; weight_model; kidnap_at and kidnap_to; config, the parameters
    of --config) apply to every episode
    and are part of each episode's identity: one directory can hold runs with and without.
    ``keep_runs``: keep every episode's log and replay.html under out/runs/."""
    from .planning.registry import AGENTS as PLANNERS
    from .world import load_world

    for p in planners:
        if p not in PLANNERS:
            raise ConfigError(f"planners: unknown planner {p!r} (choose from {', '.join(PLANNERS)})")
    for w in worlds:  # bad worlds (and a kidnapping into a wall) fail here, with exit 2, before any work
        world = load_world(w)
        if (settings or {}).get("kidnap_to") is not None:
            from .world.loader import check_pose

            check_pose(world, np.asarray(settings["kidnap_to"], dtype=float), "kidnap_to")
    if workers < 1:
        raise ConfigError("workers: must be >= 1")
    unknown = sorted(set(settings or {}) - set(DEFAULTS))
    if unknown:
        raise ConfigError(f"settings: unknown keys {unknown}")
    settings = {**DEFAULTS, **(settings or {})}
    with_overrides(Config(), settings["config"] or {}, "settings: config")  # bad parameters fail here, before any work
    fkey = settings_key(settings)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "episodes.jsonl"
    done = {episode_key(r) for r in read_episodes(path) if "error" not in r}
    tasks = [(w, p, s, _run_dir(out, w, p, s, settings) if keep_runs else None)
             for w in worlds for s in seeds for p in planners if (w, p, s) + fkey not in done]
    bar = _progress_bar(len(tasks), progress)
    if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
        with open(path, "a") as fh:  # a torn last line from a crash: end it, it is skipped
            fh.write("\n")
    with open(path, "a") as fh:
        def record(rec):
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            os.fsync(fh.fileno())  # on disk before the next one: a crash keeps it
            bar.set_postfix_str(_outcome(rec), refresh=False)
            bar.update(1)

        if tasks:
            if executor == "local":
                _run_local(tasks, workers, max_time, settings, record)
            elif executor == "dask":
                _run_dask(tasks, scheduler, max_time, settings, record)
            else:
                raise ConfigError(f"executor: must be local or dask, got {executor!r}")
    bar.close()
    keys = {(w, p, s) + fkey for w in worlds for p in planners for s in seeds}
    recs = {}
    for r in read_episodes(path):  # the last record of an episode wins (a retried error)
        k = episode_key(r)
        if k in keys:
            recs[k] = r
    return list(recs.values())


def _run_local(tasks, workers, max_time, settings, record):
    if workers == 1:
        for w, p, s, d in tasks:
            record(run_one(w, p, s, max_time, settings, d))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: fresh interpreters, no state forked from the parent (OMPL, caches, RNGs)
    from concurrent.futures.process import BrokenProcessPool

    from .jit import cores, set_threads

    share = max(1, cores() // workers)  # the kernels' threads per worker: no more than the cores
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=set_threads,
                             initargs=(share,)) as ex:
        futs = {ex.submit(run_one, w, p, s, max_time, settings, d): (w, p, s) for w, p, s, d in tasks}
        for f in as_completed(futs):
            try:
                record(f.result())
            except BrokenProcessPool:  # the OS killed a worker (out of memory, most often)
                w, p, s = futs[f]
                raise M3PError(f"a worker process died while running {w} {p} seed {s} (out of memory?); the "
                               "episodes finished so far are kept in episodes.jsonl, and the same command "
                               "resumes with the rest") from None


def _run_dask(tasks, scheduler, max_time, settings, record):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("executor: dask needs the cluster extra: pip install 'm3p[cluster]'") from None
    if not scheduler:
        raise ConfigError("executor: dask needs a scheduler address (e.g. tcp://10.0.0.5:8786)")
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError) as e:
        raise ConfigError(f"scheduler: cannot reach {scheduler}: {e}") from None
    try:
        futs = [client.submit(run_one, w, p, s, max_time, settings, d, pure=False) for w, p, s, d in tasks]
        for f in as_completed(futs):
            record(f.result())
    finally:
        client.close()
