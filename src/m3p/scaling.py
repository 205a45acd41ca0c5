"""`m3p perf --scaling`: how a replan grows with the live modes and the initialization with the
floor's area, each point measured once in a fresh process (its own peak memory), on worlds of
identical rooms from :func:`m3p.world.generate.rooms_world`.

- Replan: the 64-room floor (rooms 8 x 8), one mode per room at the same place in it for 8 and
  32 modes, then 2 and 8 places per room (offsets and headings) for 128 and 512. Beliefs wider
  than ``max_planning_modes`` are planned on their heaviest modes (reported as ``planned``).
- Initialization: rooms 1 x 6 to 16 x 38 (10 to 1,000 m^2 free), from an empty cache: the static
  precompute (grids, visibility, graph) and the agent's initialization from the start pose.

The growth is the least-squares slope of log(seconds) against log(modes) or log(area).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import tempfile
import time

import numpy as np

REPLAN_MODES = (8, 32, 128, 512)
INIT_ROOMS = ((1, 6), (2, 8), (4, 14), (8, 22), (16, 38))  # about 10, 30, 100, 330, 1,000 m^2 free
ROOM_W, ROOM_H, CORRIDOR = 1.2, 1.2, 0.7  # the generator's layout at scale 1


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reset_peak() -> bool:
    """Reset the process's peak resident memory (Linux: VmHWM), so that a later
    :func:`_window_peak_mb` reads the peak of what ran in between."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _window_peak_mb():
    """Peak resident memory (MB) since :func:`_reset_peak`, or None where /proc has none."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def mode_means(start, n: int, rows: int = 8, cols: int = 8) -> np.ndarray:
    """n poses in the rooms of rooms_world(rows, cols): the start pose's place in n rooms spread
    over the floor, or in every room at n / rooms places (offsets of 0.15 m, four headings)."""
    rooms = rows * cols
    x0, y0, th = (float(v) for v in start)
    at = lambda r, dx=0.0, dth=0.0: [x0 + (r % cols) * ROOM_W + dx, y0 + (r // cols) * (ROOM_H + CORRIDOR), th + dth]  # noqa: E731
    if n <= rooms:
        return np.array([at(int(r)) for r in np.linspace(0, rooms - 1, n).round()])
    per = n // rooms
    places = [(dx, dth) for dth in (0.0, np.pi / 2, np.pi, -np.pi / 2) for dx in (-0.15, 0.15)][:per]
    return np.array([at(r, dx, dth) for r in range(rooms) for dx, dth in places])


def _replan_point(n_modes: int) -> dict:
    from .agent import make_context
    from .belief import GaussianMixtureBelief
    from .config import Config
    from .planning.m3p import M3PPlanner
    from .world.generate import rooms_world
    from .world.loader import world_from_dict

    d = rooms_world(8, 8, seed=0)
    world = world_from_dict(d, source="rooms-8x8")
    cfg = Config()
    ctx = make_context(world, cfg)
    ctx.graph
    means = mode_means(d["start_pose"], n_modes)
    b = GaussianMixtureBelief.uniform(means, np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2]))
    planner = M3PPlanner(ctx)
    reset = _reset_peak()
    dec = planner.plan(b, rng=np.random.default_rng(2))
    return {"modes": n_modes, "planned": min(n_modes, cfg.planner.max_planning_modes), "replan_s": dec.wall_s,
            "candidates": len(dec.candidates), "estimated": bool(dec.estimated), "fallback": dec.fallback,
            "replan_peak_mb": _window_peak_mb() if reset else None, "peak_mb": _peak_mb()}


def _init_point(rows: int, cols: int) -> dict:
    from .agent import make_context
    from .config import Config
    from .perf import _initialized
    from .world.generate import rooms_world
    from .world.loader import world_from_dict

    world = world_from_dict(rooms_world(rows, cols, seed=0), source=f"rooms-{rows}x{cols}")
    cfg = Config()
    b = world.bounds
    h = 0.05
    gx, gy = np.meshgrid(np.arange(b[0] + h / 2, b[2], h), np.arange(b[1] + h / 2, b[3], h), indexing="ij")
    area = float((~world.in_collision(np.column_stack([gx.ravel(), gy.ravel()]))).sum()) * h * h
    with tempfile.TemporaryDirectory() as cache:  # the precompute from nothing, as on a new floor
        os.environ["M3P_CACHE_DIR"] = cache
        t0 = time.perf_counter()
        ctx = make_context(world, cfg)
        ctx.graph
        t_ctx = time.perf_counter() - t0
        t0 = time.perf_counter()
        agent, _ = _initialized(world, cfg, world.start_pose, context=ctx)
        t_init = time.perf_counter() - t0
    return {"rooms": f"{rows} x {cols}", "free_area_m2": area, "landmarks": len(world.landmark_ids),
            "precompute_s": t_ctx, "init_s": t_init,
            "prior_modes": next(e["prior_modes"] for e in agent.events if e["type"] == "init_start"),
            "modes_left": len(agent.belief), "peak_mb": _peak_mb()}


def _isolated(fn, *args):
    """fn(*args) in a fresh process (spawn: nothing inherited), so that its peak memory is its own."""
    with mp.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(fn, args)


def growth(x, y) -> float:
    """The exponent a of y ~ x^a (least squares in log-log)."""
    return float(np.polyfit(np.log(np.asarray(x, dtype=float)), np.log(np.asarray(y, dtype=float)), 1)[0])


def run_scaling(log=lambda s: None) -> dict:
    replans = []
    for m in REPLAN_MODES:
        replans.append(_isolated(_replan_point, m))
        r = replans[-1]
        log(f"replan {m} modes (planned on {r['planned']}): {r['replan_s']:.2f} s, {r['candidates']} candidates"
            f"{', estimated' if r['estimated'] else ''}, {r['replan_peak_mb'] or 0:.0f} MB resident during it")
    inits = []
    for rows, cols in INIT_ROOMS:
        inits.append(_isolated(_init_point, rows, cols))
        r = inits[-1]
        log(f"init rooms {r['rooms']} ({r['free_area_m2']:.0f} m^2): precompute {r['precompute_s']:.1f} s, "
            f"initialization {r['init_s']:.1f} s ({r['prior_modes']} -> {r['modes_left']} modes), "
            f"peak {r['peak_mb']:.0f} MB")
    fits = {
        "replan_s_vs_modes": growth([r["modes"] for r in replans], [r["replan_s"] for r in replans]),
        "replan_s_vs_modes_up_to_planned": growth([r["modes"] for r in replans[:2]], [r["replan_s"] for r in replans[:2]]),
        "replan_peak_mb_vs_modes": (growth([r["modes"] for r in replans], [r["replan_peak_mb"] for r in replans])
                                    if all(r["replan_peak_mb"] for r in replans) else None),
        "init_s_vs_area": growth([r["free_area_m2"] for r in inits], [r["init_s"] for r in inits]),
        "precompute_s_vs_area": growth([r["free_area_m2"] for r in inits], [r["precompute_s"] for r in inits]),
        "peak_mb_vs_area": growth([r["free_area_m2"] for r in inits], [r["peak_mb"] for r in inits]),
    }
    return {"replan": replans, "init": inits, "growth": fits}


def scaling_markdown(res: dict) -> str:
    """The two tables and the fits, as README.md and docs/results.md show them."""
    g = res["growth"]
    lines = ["| live modes | planned on | candidates | scored by | replan s | resident MB during the replan |",
             "|---|---|---|---|---|---|"]
    for r in res["replan"]:
        mb = "n/a" if r["replan_peak_mb"] is None else f"{r['replan_peak_mb']:.0f}"
        lines.append(f"| {r['modes']} | {r['planned']} | {r['candidates']} | {'counting' if r['estimated'] else 'rollouts'} "
                     f"| {r['replan_s']:.2f} | {mb} |")
    lines += ["", f"Replan time grows as modes^{g['replan_s_vs_modes_up_to_planned']:.2f} from 8 to 32 modes and "
              f"modes^{g['replan_s_vs_modes']:.2f} over 8-512 (the planner works on the heaviest "
              f"{res['replan'][-1]['planned']})"
              + (f"; resident memory as modes^{g['replan_peak_mb_vs_modes']:.2f}." if g["replan_peak_mb_vs_modes"] else ".")
              , "",
              "| rooms | free area m^2 | markers | precompute s | prior modes | initialization s | modes left | peak MB |",
              "|---|---|---|---|---|---|---|---|"]
    for r in res["init"]:
        lines.append(f"| {r['rooms']} | {r['free_area_m2']:.0f} | {r['landmarks']} | {r['precompute_s']:.1f} | "
                     f"{r['prior_modes']:,} | {r['init_s']:.1f} | {r['modes_left']} | {r['peak_mb']:.0f} |")
    lines += ["", f"Initialization grows as area^{g['init_s_vs_area']:.2f}, the precompute as "
              f"area^{g['precompute_s_vs_area']:.2f}, peak memory as area^{g['peak_mb_vs_area']:.2f}."]
    return "\n".join(lines)
