"""End to end: episodes, determinism across processes, the CLI and bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import m3p
from m3p.sim import EpisodeOptions, run_episode
from m3p.world import load_world

M3P = [sys.executable, "-m", "m3p.cli"]


def _ok(s):
    return s["correct"] and s["collisions"] == 0


@pytest.mark.parametrize("pose", [(3.4, 0.6, -1.57), (0.38, 3.1, 1.57)])
def test_maze_from_the_authors_poses_localizes_correctly(maze, cfg, pose):
    s = run_episode(maze, cfg, seed=0, options=EpisodeOptions(true_pose=pose)).summary
    assert _ok(s), f"replay: m3p run maze --true-pose {' '.join(map(str, pose))} --seed 0 -> {s}"
    assert 8 <= s["initial_modes"] <= 12  # one per room; the tempered init may keep a room's twin


def test_maze_random_kidnappings_localize(maze, cfg):
    # seeds 1-10, counting only the episodes the planner had to decide (the initialization
    # left two modes or more): M3P is correct on 96 of the 100 published seeds
    runs = {s: run_episode(maze, cfg, seed=s).summary for s in range(1, 11)}
    planned = {s: r for s, r in runs.items() if r["initial_modes"] >= 2}
    good = [s for s, r in planned.items() if _ok(r) and r["replans"] >= 1]
    assert len(planned) >= 6, f"only {sorted(planned)} needed the planner"
    assert len(good) >= len(planned) - 1, f"correct for seeds {good} of {sorted(planned)}; replay: m3p run maze --seed N"


def test_four_rooms_localizes(cfg):
    w = load_world("four-rooms")
    good = 0
    for seed in (0, 1):
        s = run_episode(w, cfg, seed=seed).summary
        good += _ok(s)
    assert good == 2


def _cli(*args, cwd=None):
    env = dict(os.environ)
    return subprocess.run(M3P + list(args), capture_output=True, text=True, cwd=cwd, env=env, timeout=600)


@pytest.mark.parametrize("faults", [[], ["--p-miss", "0.2", "--false-positive-rate", "0.1", "--noise-scale", "1.5",
                                         "--kidnap-at", "20", "--kidnap-to", "0.38", "3.1", "1.57"]])
def test_same_seed_same_summary_in_two_processes(tmp_path, faults):
    outs = []
    for _ in range(2):
        r = _cli("run", "maze", "--seed", "6", "--json", "--max-time", "60", *faults)
        assert r.returncode == 0, r.stderr
        s = json.loads(r.stdout)
        for k in ("wall_s", "planning_wall_s", "peak_rss_mb"):  # the machine's, not the episode's
            s.pop(k)
        outs.append(s)
    assert outs[0] == outs[1]


def test_demo_runs_and_writes_its_figures(tmp_path):
    r = _cli("demo", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    d = tmp_path / "runs" / "demo"
    for f in ("summary.json", "summary.png", "modes.png", "episode.gif", "log.npz", "events.jsonl"):
        assert (d / f).stat().st_size > 0, f
    s = json.loads((d / "summary.json").read_text())
    assert s["correct"] and s["collisions"] == 0


def test_the_lidar_demo_localizes_by_the_laser_alone_and_its_replay_holds_the_scans(tmp_path):
    r = _cli("demo", "--lidar", "--no-animation", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    d = tmp_path / "runs" / "demo-lidar"
    s = json.loads((d / "summary.json").read_text())
    assert s["world"] == "lidar-rooms" and s["correct"] and s["certified"] and s["collisions"] == 0
    from m3p.viz.replay import replay_data

    steps = replay_data(d)["steps"]
    assert all(st["scan"] is not None and st["det"] == [] for st in steps)


def test_json_mode_prints_exactly_one_object(tmp_path):
    r = _cli("run", "maze", "--true-pose", "3.4", "0.6", "-1.57", "--json", "--out", str(tmp_path / "o"), "--no-animation")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for k in ("world", "planner", "seed", "true_start", "initial_modes", "localized", "correct", "final_error_m",
              "final_heading_error_rad", "time_to_localize_s", "path_length_m", "replans", "collisions",
              "planning_wall_s", "wall_s", "software"):
        assert k in s
    assert "replan" in r.stderr
    # what made it: the versions of this process's libraries (the CLI's subprocess runs the same venv)
    import numba
    import scipy

    assert s["software"]["numpy"] == np.__version__ and s["software"]["scipy"] == scipy.__version__
    assert s["software"]["numba"] == numba.__version__ and s["software"]["m3p"] == m3p.__version__
    assert s["software"]["cpu"] and s["software"]["python"].count(".") == 2


def test_worlds_and_show(tmp_path):
    r = _cli("worlds")
    assert r.returncode == 0 and "maze" in r.stdout and "four-rooms" in r.stdout
    r = _cli("show", "four-rooms", "--out", str(tmp_path / "w.png"))
    assert r.returncode == 0 and (tmp_path / "w.png").stat().st_size > 0


BAD = {
    "empty.yaml": ("", "empty"),
    "unknown.yaml": ("bounds: [0, 0, 1, 1]\nlandmarks: []\nlandmark: []\n", "landmark is not a known key"),
    "missing.yaml": ("walls: []\n", "bounds is required"),
    "nan.yaml": ("bounds: [0, 0, .nan, 1]\nlandmarks: []\n", "bounds[2] must be a finite number"),
    "negradius.yaml": ("bounds: [0, 0, 1, 1]\nlandmarks: []\nrobot: {radius: -0.1}\n", "robot.radius must be > 0"),
    "negrange.yaml": ("bounds: [0, 0, 1, 1]\nlandmarks: []\nsensor: {max_range: -1}\n", "sensor.max_range must be > 0"),
    "tag.yaml": ("!!python/object/apply:os.system ['echo hi']\n", "not valid YAML"),
    "badtype.yaml": ("bounds: [0, 0, 1, 1]\nlandmarks: [{id: 1, x: a, y: 0.5}]\n", "landmarks[0].x must be a finite number"),
    "outside.yaml": ("bounds: [0, 0, 1, 1]\nlandmarks: [{id: 1, x: 3, y: 0.5}]\n", "outside the bounds"),
    "zerowall.yaml": ("bounds: [0, 0, 1, 1]\nlandmarks: []\nwalls: [[0.5, 0.5, 0.5, 0.5]]\n", "walls[0] has zero length"),
    "badjson.json": ('{"bounds": [0, 0, 1, 1], ', "not valid YAML/JSON"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_worlds_exit_2_with_a_clear_line(tmp_path, name):
    text, expect = BAD[name]
    p = tmp_path / name
    p.write_text(text)
    r = _cli("run", str(p), "--json")
    assert r.returncode == 2, (r.stdout, r.stderr)
    last = r.stderr.strip().splitlines()[-1]
    assert str(p) in last and expect in last, last
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("args,expect", [
    (["run", "maze", "--seed", "-1"], "--seed"),
    (["run", "maze", "--true-pose", "2.28", "1.89", "0"], "in collision"),
    (["run", "maze", "--true-pose", "9", "9", "0"], "outside the bounds"),
    (["run", "maze", "--max-time", "nan"], "--max-time"),
    (["run", "no-such-world"], "no such file"),
    (["run", "maze", "--p-miss", "1.5"], "--p-miss"),
    (["run", "maze", "--false-positive-rate", "-1"], "--false-positive-rate"),
    (["run", "maze", "--noise-scale", "0"], "--noise-scale"),
    (["run", "maze", "--kidnap-at", "10"], "--kidnap-to"),
    (["run", "maze", "--kidnap-at", "-1", "--kidnap-to", "0.38", "3.1", "1.57"], "--kidnap-at"),
    (["run", "maze", "--kidnap-at", "10", "--kidnap-to", "2.28", "1.89", "0"], "--kidnap-to"),
    (["bench", "maze", "--seeds", "0:1", "--p-miss", "2", "--out", "/tmp/m3p-bad-bench"], "--p-miss"),
    (["bench", "maze", "--seeds", "5:2", "--out", "/tmp/m3p-bad-bench"], "--seeds: in A:B, A must be below B"),
    (["bench", "maze", "--seeds", "0:1", "--kidnap-at", "9", "--out", "/tmp/m3p-bad-bench"], "--kidnap-to"),
    (["bench", "maze", "--seeds", "0:1", "--kidnap-at", "9", "--kidnap-to", "2.28", "1.89", "0",
      "--out", "/tmp/m3p-bad-bench"], "--kidnap-to"),
    (["run", "maze", "--max", "3"], "unrecognized arguments: --max"),
    (["show", "maze", "--out", "/tmp/m3p-bad.xyz"], "must end in .png"),
    (["bench", "maze", "--seeds", "x:y", "--out", "/tmp/m3p-bad-bench"], "--seeds"),
    (["bench", "maze", "--planners", "m3p,nope", "--seeds", "0:1", "--out", "/tmp/m3p-bad-bench"], "--planners"),
    (["report", "/nonexistent-dir"], "episodes.jsonl"),
    (["run", "maze", "--config", "/nonexistent/params.yaml"], "/nonexistent/params.yaml: cannot read"),
    (["bench", "maze", "--seeds", "0:1", "--config", "/nonexistent/params.yaml", "--out", "/tmp/m3p-bad-bench"],
     "/nonexistent/params.yaml: cannot read"),
    (["perf", "--config", "/nonexistent/params.yaml"], "/nonexistent/params.yaml: cannot read"),
    (["perf", "--scaling", "--config", "docs/configs/calibrated.yaml"], "--config: not with --scaling"),
])
def test_bad_options_exit_2(args, expect):
    r = _cli(*args)
    assert r.returncode == 2
    assert expect in r.stderr.strip().splitlines()[-1]
    assert "Traceback" not in r.stderr


def test_run_starts_at_the_worlds_start_pose_unless_a_seed_or_a_pose_is_given():
    from m3p.world import load_world

    start = load_world("four-rooms").start_pose
    plain = json.loads(_cli("run", "four-rooms", "--max-time", "0.5", "--json").stdout)
    seeded = json.loads(_cli("run", "four-rooms", "--seed", "0", "--max-time", "0.5", "--json").stdout)
    assert np.allclose(plain["true_start"], start, atol=1e-6)
    assert not np.allclose(seeded["true_start"], start, atol=1e-3)


def test_perf_measures_with_the_parameters_of_a_config_file(tmp_path, monkeypatch, capsys):
    import m3p.cli
    import m3p.perf

    seen = {}

    def fake_run_perf(repeats, log, config=None):
        seen["config"] = config
        return {"replan_maze_8_modes_s": 0.1}

    monkeypatch.setattr(m3p.perf, "run_perf", fake_run_perf)
    f = tmp_path / "params.yaml"
    f.write_text("planner: {objective: entropy_rate}\ntracker: {temper_model: calibrated}\n")
    assert m3p.cli._dispatch(m3p.cli.build_parser().parse_args(["perf", "--json", "--config", str(f)])) == 0
    assert seen["config"].planner.objective == "entropy_rate"
    assert seen["config"].tracker.temper_model == "calibrated"
    assert seen["config"].tracker.likelihood_temper == m3p.config.TrackerConfig().likelihood_temper
    out = json.loads(capsys.readouterr().out)
    assert out["config"] == {"planner": {"objective": "entropy_rate"}, "tracker": {"temper_model": "calibrated"}}
    assert m3p.cli._dispatch(m3p.cli.build_parser().parse_args(["perf", "--json"])) == 0
    assert seen["config"] is None and "config" not in json.loads(capsys.readouterr().out)
