"""The m3p command line: the only module that talks to a person.

  m3p run WORLD [--seed N] [--true-pose X Y THETA] [--planner m3p] [--max-time S]
                [--p-miss P] [--false-positive-rate R] [--noise-scale K]
                [--kidnap-at T --kidnap-to X Y THETA] [--out DIR] [--json] [--no-animation]
  m3p demo      the maze from the authors' kidnapped pose (3.4, 0.6, -1.57), figures in runs/demo
  m3p worlds | m3p show WORLD --out FILE.png | m3p perf [--json] [--config FILE] [--scaling]

Exit status: 0 for a completed episode (localized or not), 2 for bad input, with a short
message whose last line names the file, field and problem.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from pathlib import Path

from . import __version__
from .config_file import read_overrides, with_overrides
from .errors import ConfigError, M3PError
from .planning.registry import AGENTS, PLANNERS

DEMO_POSE = (3.4, 0.6, -1.57)
DEMO_LIDAR_POSE = (2.17, 1.77, 1.35)  # lidar-rooms: a start that must drive out of its room


class _Parser(argparse.ArgumentParser):
    def __init__(self, *a, **k):
        k.setdefault("allow_abbrev", False)  # --max is not --max-time: say what you mean
        super().__init__(*a, **k)

    def error(self, message):  # exit 2 with one short line, as argparse does, but name the tool
        self.print_usage(sys.stderr)
        sys.stderr.write(f"m3p: error: {message}\n")
        sys.exit(2)


def _finite(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {s!r}")
    return v


def _positive(s):
    v = _finite(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s!r}")
    return v


def _probability(s):
    v = _finite(s)
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {s!r}")
    return v


def _nonneg(s):
    v = _finite(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {s!r}")
    return v


def _seed(s):
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {s!r}")
    return v


# the library names its arguments; a person typed these options
_OPTION_OF = {name: "--" + name.replace("_", "-") for name in
              ("true_pose", "kidnap_at", "kidnap_to", "p_miss", "false_positive_rate", "noise_scale")}
_LEADING = {name: "--" + name for name in ("seeds", "planners", "workers", "executor", "scheduler")}


def _in_flags(message: str) -> str:
    """A library error in the command line's words (``kidnap_to`` -> ``--kidnap-to``; a
    message opening with ``seeds:`` -> ``--seeds:``)."""
    message = re.sub(r"\b(" + "|".join(_OPTION_OF) + r")\b", lambda m: _OPTION_OF[m.group(1)], message)
    return re.sub(r"^(" + "|".join(_LEADING) + r"):", lambda m: _LEADING[m.group(1)] + ":", message)


def _writable_dir(path: Path, option: str = "--out") -> Path:
    """Create the output directory or say in one line why it cannot be."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path}: is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{option} {path}: cannot create it: {e.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: not writable")
    return path


def _writable_file(path: Path, suffixes, option: str = "--out") -> Path:
    if path.suffix.lower() not in suffixes:
        raise ConfigError(f"{option} {path}: must end in {', '.join(suffixes)}")
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a directory, not a file")
    _writable_dir(path.parent if str(path.parent) else Path("."), option)
    return path


def verdict(s: dict) -> str:
    """One line: how the episode ended."""
    tail = f"{s['replans']} replans, {s['collisions']} collisions"
    if not s["localized"] and s.get("ambiguous"):
        places = "; ".join(f"({x:.2f}, {y:.2f}, {t:.2f})" for x, y, t in s["ambiguous_places"])
        return f"ambiguous at {s['sim_time_s']:.1f} s: no view of the map tells apart {places}; {tail}"
    if not s["localized"]:
        return f"not localized in {s['sim_time_s']:.1f} s, {tail}"
    err = s["final_error_m"]
    where = f"error {100 * err:.1f} cm" if err < 1.0 else f"error {err:.2f} m"
    m = s.get("margin")
    cert = ("" if m is None else f", {'certified' if s['certified'] else 'not certified'} against "
            f"{s['lookalikes_tested']} look-alikes (margin {m if isinstance(m, str) else f'{m:.1f}'} nats)")
    return (f"localized {'correctly' if s['correct'] else 'WRONGLY'} at {s['time_to_localize_s']:.1f} s, {where}, "
            f"{tail}{cert}")


def build_parser():
    p = _Parser(prog="m3p", description="Multi-Modal Motion Planner: a lost robot finds out where it is.")
    p.add_argument("--version", action="version", version=f"m3p {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run one kidnapped-robot episode")
    r.add_argument("world", help="a built-in world name (see `m3p worlds`) or a world file path")
    r.add_argument("--seed", type=_seed, help="one seed for the whole episode (default 0); with --seed and no "
                                              "--true-pose the true start is drawn from free space")
    r.add_argument("--true-pose", type=_finite, nargs=3, metavar=("X", "Y", "THETA"),
                   help="the true start pose (m, m, rad); default: the world's start_pose when no --seed is "
                        "given, else drawn from free space by the seed")
    r.add_argument("--planner", default="m3p", choices=list(AGENTS),
                   help="motion planner (default m3p; the others are the baselines of `m3p bench`)")
    r.add_argument("--path-planner", default="grid", choices=["grid", "rrtstar"],
                   help="candidate trajectories: grid search (default) or OMPL RRT*")
    r.add_argument("--weight-model", default="detection", choices=["detection", "paper"],
                   help="mode weight update: detection likelihood (default) or the paper's Alg. 3")
    r.add_argument("--max-time", type=_positive, default=300.0, help="simulated seconds at most (default 300)")
    r.add_argument("--config", type=Path, metavar="FILE",
                   help="parameters (YAML or JSON: {section: {parameter: value}}, sections tracker, init, graph, "
                        "planner, detector, scan, amcl); what it does not name keeps its default")
    r.add_argument("--p-miss", type=_probability, default=0.0, help="true sensor misses each visible landmark with P")
    r.add_argument("--false-positive-rate", type=_nonneg, default=0.0,
                   help="expected spurious detections per scan (ids in and not in the map)")
    r.add_argument("--noise-scale", type=_positive, default=1.0,
                   help="true sensor and motion noise = K times the modelled noise")
    r.add_argument("--kidnap-at", type=_nonneg, metavar="T",
                   help="carry the true robot off at simulated time T (s), localized or not")
    r.add_argument("--kidnap-to", type=_finite, nargs=3, metavar=("X", "Y", "THETA"),
                   help="where --kidnap-at puts it (m, m, rad)")
    r.add_argument("--out", type=Path, help="directory for summary.json, the log and the figures")
    r.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    r.add_argument("--no-animation", action="store_true", help="skip episode.gif")
    r.add_argument("--bag", type=Path, metavar="FILE.mcap",
                   help="also record the episode as a ROS 2 bag: /odom, /landmarks, /scan (a lidar world), "
                        "/ground_truth, /m3p/pose, /m3p/modes, /m3p/cmd_vel (needs m3p[ros])")
    rb = sub.add_parser("replay", help="replay a recorded ROS 2 bag (odometry, detections, laser scans) through the agent")
    rb.add_argument("bag", type=Path, help="a ROS 2 bag: a folder (sqlite3 or MCAP) or an .mcap file")
    rb.add_argument("--world", required=True, help="the world (map and markers) the robot was in")
    rb.add_argument("--out", type=Path, default=Path("runs/replay"),
                    help="writes m3p.mcap, summary.json, the log and replay.html here (default runs/replay)")
    rb.add_argument("--odom-topic", default="/odom", help="nav_msgs/msg/Odometry topic (default /odom)")
    rb.add_argument("--detections-topic", default="/landmarks",
                    help="vision_msgs/msg/Detection3DArray topic (default /landmarks)")
    rb.add_argument("--scan-topic", default="/scan",
                    help="sensor_msgs/msg/LaserScan topic, read where the world has a lidar (default /scan)")
    rb.add_argument("--planner", default="m3p", choices=list(PLANNERS), help="whose commands to publish (default m3p)")
    rb.add_argument("--seed", type=_seed, default=0, help="the planner's seed (default 0)")
    rb.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    d = sub.add_parser("demo", help="the maze from the authors' kidnapped pose; figures in runs/demo")
    d.add_argument("--out", type=Path, help="output directory (default runs/demo, with --lidar runs/demo-lidar)")
    d.add_argument("--lidar", action="store_true",
                   help="instead: a robot with a lidar and no markers in look-alike rooms (the built-in lidar-rooms)")
    d.add_argument("--no-animation", action="store_true", help="skip episode.gif")
    v = sub.add_parser("view", help="write RUN_DIR/replay.html: the episode replayed in a browser")
    v.add_argument("run_dir", type=Path, help="a directory written by `m3p run --out`")
    sub.add_parser("worlds", help="list the built-in worlds")
    s = sub.add_parser("show", help="draw a world")
    s.add_argument("world", help="a built-in world name or a world file path")
    s.add_argument("--out", type=Path, required=True, help="the picture to write (.png, .pdf or .svg)")
    b = sub.add_parser("bench", help="many kidnappings, every planner; resumable; report in DIR")
    b.add_argument("worlds", nargs="+", metavar="WORLD", help="built-in world names or world file paths")
    b.add_argument("--planners", "--planner", dest="planners", default="m3p,random,spin,greedy,entropy",
                   help="comma list (default m3p,random,spin,greedy,entropy); --planner is the same option")
    b.add_argument("--seeds", required=True, help="A:B (half-open range) or a comma list")
    b.add_argument("--workers", type=int, default=1, help="processes for --executor local (default 1)")
    b.add_argument("--executor", choices=["local", "dask"], default="local",
                   help="local: a pool of --workers processes (default); dask: a Dask distributed cluster")
    b.add_argument("--scheduler", help="Dask scheduler address for --executor dask")
    b.add_argument("--max-time", type=_positive, default=300.0, help="simulated seconds per episode")
    b.add_argument("--p-miss", type=_probability, default=0.0, help="faults of the true robot, as for `m3p run`")
    b.add_argument("--false-positive-rate", type=_nonneg, default=0.0,
                   help="expected spurious detections per scan, as for `m3p run`")
    b.add_argument("--noise-scale", type=_positive, default=1.0, help="true noise = K times the modelled, as for `m3p run`")
    b.add_argument("--path-planner", default="grid", choices=["grid", "rrtstar"], help="as for `m3p run`")
    b.add_argument("--weight-model", default="detection", choices=["detection", "paper"], help="as for `m3p run`")
    b.add_argument("--kidnap-at", type=_nonneg, metavar="T", help="kidnap every episode at T s, as for `m3p run`")
    b.add_argument("--kidnap-to", type=_finite, nargs=3, metavar=("X", "Y", "THETA"), help="as for `m3p run`")
    b.add_argument("--config", type=Path, metavar="FILE",
                   help="parameters for every episode, as for `m3p run`; part of an episode's identity")
    b.add_argument("--out", type=Path, required=True, help="directory for episodes.jsonl, report.md and the plots")
    b.add_argument("--keep-runs", action="store_true",
                   help="keep every episode's log and replay.html under OUT/runs (linked from report.html)")
    b.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    rp = sub.add_parser("report", help="rebuild DIR/report.md and plots from DIR/episodes.jsonl")
    rp.add_argument("dir", type=Path, help="a benchmark directory (holding episodes.jsonl)")
    rp.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    wg = sub.add_parser("world", help="generate a world file")
    wsub = wg.add_subparsers(dest="kind", required=True, parser_class=_Parser)
    rooms = wsub.add_parser("rooms", help="a grid of identical rooms with a few unique markers")
    rooms.add_argument("--rows", type=int, required=True, help="rows of rooms (1-20)")
    rooms.add_argument("--cols", type=int, required=True, help="rooms per row (1-20)")
    rooms.add_argument("--seed", type=_seed, default=0, help="places the unique markers (default 0)")
    rooms.add_argument("--out", type=Path, required=True, help="the world file to write (.yaml or .json)")
    rooms.add_argument("--scale", type=float, default=1.0,
                       help="multiply every length, the sensor's range too (default 1: rooms of 1.2 m)")
    rooms.add_argument("--map", action="store_true",
                       help="write the walls as a ROS map_server map (OUT_map.pgm, OUT_map.yaml) with 10 cm walls "
                            "and facing markers, and a world file that names it")
    rooms.add_argument("--resolution", type=float, default=0.05, help="m per map cell with --map (default 0.05)")
    rooms.add_argument("--lidar", action="store_true",
                       help="a robot with a 270-degree lidar and no markers: a post stands where each unique marker was")
    wl = wsub.add_parser("lidar", help="a world for a robot with a lidar and no markers: a post stands in front of "
                                       "each marker whose id is unique, the markers go")
    wl.add_argument("source", help="a built-in world's name or a world file with walls (not a map: edit its image)")
    wl.add_argument("--out", type=Path, required=True, help="the world file to write (.yaml or .json)")
    wl.add_argument("--post", type=float, default=0.3, help="the posts' side, m (default 0.3)")
    f = sub.add_parser("perf", help="speed benchmarks (medians), as JSON with --json")
    f.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    f.add_argument("--repeats", type=int, default=3, help="repeats per figure, the median is printed (default 3)")
    f.add_argument("--scaling", action="store_true",
                   help="instead: replan time and memory against live modes (8-512) and initialization time "
                        "against free area (10-1,000 m^2), each point once in a fresh process (about 10 min)")
    f.add_argument("--config", type=Path, metavar="FILE",
                   help="parameters from a YAML or JSON file, as for run and bench: what they cost on the same "
                        "beliefs (not with --scaling)")
    f.add_argument("--soak", type=float, metavar="HOURS",
                   help="instead: one agent for HOURS of simulated time, kidnapped every 10 minutes and driven by "
                        "an outside driver once localized: recoveries, peak memory per hour, exceptions (JSON)")
    f.add_argument("--soak-world", default="office", metavar="WORLD",
                   help="the world of --soak (default office)")
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        code = _dispatch(args)
    except M3PError as e:
        sys.stderr.write(f"m3p: error: {_in_flags(str(e))}\n")
        code = 2
    except KeyboardInterrupt:
        sys.stderr.write("m3p: interrupted\n")
        code = 130
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # skip interpreter teardown: OMPL's bindings print leak noise there


def _dispatch(args):
    from .world import builtin_worlds, load_world

    if args.cmd == "replay":
        return _replay(args)
    if args.cmd == "view":
        from .viz.replay import write_replay

        for f in ("log.npz", "events.jsonl"):
            if not (args.run_dir / f).exists():
                raise ConfigError(f"{args.run_dir}: no {f} here (write one with `m3p run ... --out DIR`)")
        _writable_dir(args.run_dir, "run_dir")
        print(f"wrote {write_replay(args.run_dir)}")
        return 0
    if args.cmd == "worlds":
        for name, desc in builtin_worlds().items():
            print(f"{name:12s} {desc}")
        return 0
    if args.cmd == "show":
        world = load_world(args.world)
        from .viz.plots import draw_world

        draw_world(world, _writable_file(args.out, (".png", ".pdf", ".svg")))
        print(f"wrote {args.out}")
        return 0
    if args.cmd == "perf" and args.scaling:
        if args.config:
            raise ConfigError("--config: not with --scaling (its points run on the defaults)")
        from .scaling import run_scaling, scaling_markdown

        res = run_scaling(log=lambda s: print(s, file=sys.stderr, flush=True))
        print(json.dumps(res) if args.json else scaling_markdown(res))
        return 0
    if args.cmd == "perf" and args.soak is not None:
        from .config import Config
        from .soak import soak

        if not 0 < args.soak <= 1000:
            raise ConfigError(f"--soak must be in (0, 1000] hours, got {args.soak!r}")
        overrides = read_overrides(args.config) if args.config else None
        config = with_overrides(Config(), overrides, str(args.config)) if overrides else None
        res = soak(load_world(args.soak_world), hours=args.soak, config=config,
                   progress=lambda s: print(s, file=sys.stderr, flush=True))
        print(json.dumps(res, indent=None if args.json else 2))
        return 0 if res["exception"] is None else 1
    if args.cmd == "perf":
        from .config import Config
        from .perf import run_perf

        overrides = read_overrides(args.config) if args.config else None
        config = with_overrides(Config(), overrides, str(args.config)) if overrides else None
        res = run_perf(repeats=max(1, args.repeats), log=lambda s: print(s, file=sys.stderr, flush=True),
                       config=config)
        if overrides:
            res["config"] = overrides
        print(json.dumps(res, indent=None if args.json else 2))
        return 0
    if args.cmd == "bench":
        from .bench import parse_seeds, run_bench
        from .report import bench_json, write_report

        planners = list(dict.fromkeys(p.strip() for p in args.planners.split(",") if p.strip()))
        if (args.kidnap_at is None) != (args.kidnap_to is None):
            raise ConfigError("--kidnap-at and --kidnap-to: give both or neither")
        _writable_dir(args.out)
        episodes = args.out / "episodes.jsonl"
        had_episodes = episodes.is_file() and episodes.stat().st_size > 0  # then its report's commands are kept
        recs = run_bench(args.worlds, planners, parse_seeds(args.seeds), args.out, workers=args.workers,
                         executor=args.executor, scheduler=args.scheduler, max_time=args.max_time,
                         settings=dict(p_miss=args.p_miss, false_positive_rate=args.false_positive_rate,
                                       noise_scale=args.noise_scale, path_planner=args.path_planner,
                                       weight_model=args.weight_model, kidnap_at=args.kidnap_at,
                                       kidnap_to=tuple(args.kidnap_to) if args.kidnap_to else None,
                                       config=read_overrides(args.config) if args.config else None),
                         keep_runs=args.keep_runs)
        cmd = "m3p " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("m3p") else None
        rep = write_report(args.out, command=cmd, add_to_previous=had_episodes)
        print(json.dumps(bench_json(rep.stats)) if args.json
              else f"{len(recs)} episodes; wrote {args.out}/report.md and report.html")
        return _figure_errors(rep.figure_errors)
    if args.cmd == "report":
        from .report import bench_json, write_report

        if not (args.dir / "episodes.jsonl").exists():
            raise ConfigError(f"{args.dir}: no episodes.jsonl here")
        rep = write_report(args.dir)
        print(json.dumps(bench_json(rep.stats)) if args.json else f"wrote {args.dir}/report.md")
        return _figure_errors(rep.figure_errors)
    if args.cmd == "world":
        return _generate_world(args)
    if args.cmd == "demo":
        out = args.out or Path("runs/demo-lidar" if args.lidar else "runs/demo")
        return _run(world_spec="lidar-rooms" if args.lidar else "maze", seed=0,
                    true_pose=DEMO_LIDAR_POSE if args.lidar else DEMO_POSE, planner="m3p", path_planner="grid",
                    weight_model="detection", max_time=300.0, out=out, as_json=False, animation=not args.no_animation)
    return _run(world_spec=args.world, seed=args.seed, true_pose=args.true_pose, planner=args.planner,
                path_planner=args.path_planner, weight_model=args.weight_model, max_time=args.max_time,
                out=args.out, as_json=args.json, animation=not args.no_animation,
                faults=dict(p_miss=args.p_miss, false_positive_rate=args.false_positive_rate,
                            noise_scale=args.noise_scale,
                            kidnap_at=args.kidnap_at,
                            kidnap_to=tuple(args.kidnap_to) if args.kidnap_to is not None else None),
                overrides=read_overrides(args.config) if args.config else None,
                bag=_writable_file(args.bag, (".mcap",), "--bag") if args.bag is not None else None)


def _generate_world(args):
    from .world.generate import rooms_world, with_lidar, write_map_world, write_world

    if args.kind == "lidar":
        return _lidar_world(args)

    if not (1 <= args.rows <= 20 and 1 <= args.cols <= 20):
        raise ConfigError("--rows and --cols: must be between 1 and 20")
    if not (0.5 <= args.scale <= 10):
        raise ConfigError(f"--scale: must be between 0.5 and 10, got {args.scale}")
    if not (0.005 <= args.resolution <= 0.2):
        raise ConfigError(f"--resolution: must be between 0.005 and 0.2 m, got {args.resolution}")
    out = _writable_file(args.out, (".yaml", ".yml") if args.map else (".yaml", ".yml", ".json"))
    wall = 0.1 if args.map else 0.0
    d = rooms_world(args.rows, args.cols, seed=args.seed, scale=args.scale, wall=wall)
    if args.scale != 1.0:
        d["sensor"] = {"max_range": round(1.61 * args.scale, 3)}
    if args.lidar:
        d = with_lidar(d, args.scale)
    written = write_map_world(d, out, args.resolution, wall) if args.map else (write_world(d, out) or [out])
    print("wrote " + ", ".join(map(str, written)))
    return 0


def _lidar_world(args):
    from .world.generate import with_lidar, write_world
    from .world.loader import load_world, world_source

    if not (0.02 <= args.post <= 2.0):
        raise ConfigError(f"--post: must be between 0.02 and 2 m, got {args.post}")
    out = _writable_file(args.out, (".yaml", ".yml", ".json"))
    src = world_source(args.source)
    if "map" in src:
        raise ConfigError(f"{args.source}: a world on a map_server map: its posts belong in the map's image")
    load_world(args.source)  # refuses a malformed world before anything is written
    d = with_lidar(src, post=args.post)
    write_world(d, out)
    print(f"wrote {out} ({len(d['obstacles']) - len(src.get('obstacles', []))} posts)")
    return 0


def _replay(args):
    from .ros2.replay import replay_bag
    from .viz.replay import write_replay
    from .world import load_world

    world = load_world(args.world)
    _writable_dir(args.out)

    def say(line):
        print(line, file=sys.stderr, flush=True)

    s = replay_bag(world, args.bag, args.out, planner=args.planner, seed=args.seed, odom_topic=args.odom_topic,
                   detections_topic=args.detections_topic, scan_topic=args.scan_topic, say=say)
    errors = []
    try:
        write_replay(args.out)
    except Exception as e:  # the replay's files are kept
        errors.append(f"replay.html not written: {type(e).__name__}: {e}")
    if args.json:
        print(json.dumps(s))
    else:
        print(json.dumps(s, indent=2))
        print(f"wrote {args.out}/m3p.mcap, summary.json, log.npz, events.jsonl, replay.html")
        where = f" at {s['pose']}" if s["pose"] else ""
        print(f"localized after {s['time_to_localize_s']} s{where}" if s["localized"] else
              f"not localized: {s['modes_over_time'][-1][1]} modes left after {s['duration_s']} s")
    return _figure_errors(errors)


def _run(world_spec, seed, true_pose, planner, path_planner, weight_model, max_time, out, as_json, animation,
         faults=None, bag=None, overrides=None):
    from .config import Config, TrackerConfig
    from .sim import EpisodeOptions, run_episode
    from .world import load_world

    world = load_world(world_spec)
    if true_pose is None and seed is None and world.start_pose is not None:
        true_pose = tuple(world.start_pose)  # the world's own start, unless a seed asks for a drawn one
    seed = 0 if seed is None else seed
    cfg = with_overrides(Config(tracker=TrackerConfig(weight_model=weight_model), max_time=max_time), overrides or {})
    if out is not None:
        _writable_dir(out)
    progress = (lambda s: print(s, file=sys.stderr, flush=True)) if as_json else (lambda s: print(s, flush=True))
    ep = run_episode(world, cfg, seed=seed, options=EpisodeOptions(
        true_pose=tuple(true_pose) if true_pose is not None else None, planner=planner,
        path_planner=path_planner, out_dir=out, progress=progress, **(faults or {})))
    errors = []
    if out is not None:
        from .viz.plots import write_run_figures

        bar = None
        if animation:
            from tqdm import tqdm

            bar = tqdm(total=120, desc="rendering episode.gif", unit="frame", file=sys.stderr, leave=False)

        def frames_done(i, n):
            bar.total = n
            bar.update(i - bar.n)

        errors = write_run_figures(out, animation=animation, progress=frames_done if bar else None)
        if bar:
            bar.close()
    if bag is not None:
        from .ros2.replay import write_episode_bag

        try:
            write_episode_bag(ep.log.arrays(world), bag)
        except M3PError:
            raise
        except Exception as e:  # the episode's files are kept
            errors.append(f"{bag.name} not written: {type(e).__name__}: {e}")
    if as_json:
        print(json.dumps(ep.summary))
    else:
        s = ep.summary
        print(json.dumps(s, indent=2))
        if out is not None:
            extra = "" if not animation else ", episode.gif"
            print(f"wrote {out}/summary.json, log.npz, events.jsonl, summary.png, modes.png{extra}, replay.html")
        print(verdict(s))
    return _figure_errors(errors)


def _figure_errors(errors) -> int:
    """One line per figure that failed; exit status 1 then (the episodes and summaries are
    written), 0 when every figure was drawn."""
    for e in errors:
        sys.stderr.write(f"m3p: error: {e}\n")
    return 1 if errors else 0


if __name__ == "__main__":
    main()
