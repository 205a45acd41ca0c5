import json

import numpy as np
import pytest

from m3p.bench import parse_seeds, read_episodes, run_bench
from m3p.errors import ConfigError
from m3p.report import bench_json, time_all, wilson, write_report
from m3p.world import load_world, world_from_dict
from m3p.world.generate import office_world, rooms_world

WORLD = None  # set by the fixture: a small generated world keeps the episodes quick


@pytest.fixture(autouse=True)
def _small_world(tmp_path_factory):
    global WORLD
    if WORLD is None:
        from m3p.world.generate import write_world
        path = tmp_path_factory.mktemp("worlds") / "two-rooms.yaml"
        write_world(rooms_world(1, 2, seed=0), path)
        WORLD = str(path)


def test_seed_syntax():
    assert parse_seeds("3:6") == [3, 4, 5]
    assert parse_seeds("1,5,9") == [1, 5, 9]
    assert parse_seeds("5,1,5") == [5, 1]  # a duplicate runs once
    for bad in ["", "a:b", "5:5", "-1,2"]:
        with pytest.raises(ConfigError):
            parse_seeds(bad)
    with pytest.raises(ConfigError, match="A must be below B"):
        parse_seeds("5:2")


def test_wilson_interval_matches_the_textbook():
    lo, hi = wilson(95, 100)
    assert lo == pytest.approx(0.8882, abs=1e-3) and hi == pytest.approx(0.9785, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)
    for n in range(1, 60):  # the interval always holds the rate (a planner at 100% or 0% too)
        for k in range(n + 1):
            lo, hi = wilson(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0


def _records(world, planner, correct, n=4):
    return [{"world": world, "planner": planner, "seed": s, "correct": correct, "localized": True,
             "collisions": 0, "time_to_localize_s": 5.0 + s if correct else None, "replans": 2,
             "planning_wall_s": 0.4, "path_length_m": 1.0, "sim_time_s": 10.0, "oracle_ratio": 1.5,
             "replan_detail": [[8, 0.2], [2, 0.1]]} for s in range(n)]


def test_report_of_planners_at_100_and_0_percent_draws_every_figure(tmp_path):
    recs = _records("w", "m3p", True) + _records("w", "spin", False)
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    rep = write_report(tmp_path)
    assert rep.figure_errors == []
    assert rep.stats["w"]["m3p"]["success_rate"] == 1.0 and rep.stats["w"]["spin"]["success_rate"] == 0.0
    for f in ("report.md", "success.png", "time_to_localize.png", "planning_time.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_the_report_says_which_installs_made_its_episodes(tmp_path):
    a = {"m3p": "0.1.0", "python": "3.11.2", "numpy": "2.4.6", "scipy": "1.17.1", "numba": "0.68.1",
         "machine": "x86_64", "cpu": "CPU A"}
    recs = _records("w", "m3p", True) + _records("w", "spin", False)
    for k, r in enumerate(recs):
        if k < 5:
            r["software"] = a
        elif k < 7:
            r["software"] = dict(a, numpy="1.26.4")
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    write_report(tmp_path)
    md, html = (tmp_path / "report.md").read_text(), (tmp_path / "report.html").read_text()
    for text in (md, html):
        assert "numpy 2.4.6, scipy 1.17.1, numba 0.68.1, x86_64, CPU A: 5 episodes." in text
        assert "numpy 1.26.4, scipy 1.17.1, numba 0.68.1, x86_64, CPU A: 2 episodes." in text
        assert "1 episode of this table did not record what made them" in text


def test_redrawing_a_report_keeps_the_command_that_made_it(tmp_path):
    recs = _records("w", "m3p", True)
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    cmd = "m3p bench w --planners m3p --seeds 0:4 --out d"
    write_report(tmp_path, command=cmd)
    write_report(tmp_path)  # as `m3p report DIR` does
    assert f"Command:\n\n```\n{cmd}\n```" in (tmp_path / "report.md").read_text()
    assert cmd in (tmp_path / "report.html").read_text()
    (tmp_path / "report.md").unlink()
    write_report(tmp_path)  # none to keep: no command block
    assert "Command:" not in (tmp_path / "report.md").read_text()


def test_a_report_names_every_command_that_added_episodes_to_its_directory(tmp_path):
    recs = _records("w", "m3p", True)
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    first = "m3p bench w --planners m3p --seeds 0:4 --out d"
    faults = "m3p bench w --planners m3p --seeds 0:4 --p-miss 0.2 --out d"
    write_report(tmp_path, command=first)
    write_report(tmp_path, command=faults, add_to_previous=True)
    write_report(tmp_path, command=first, add_to_previous=True)  # resumed: named once
    write_report(tmp_path)  # redrawn by `m3p report DIR`
    md = (tmp_path / "report.md").read_text()
    assert f"Commands:\n\n```\n{first}\n{faults}\n```" in md
    assert faults in (tmp_path / "report.html").read_text()
    write_report(tmp_path, command=faults)  # a directory that had no episodes: its own command only
    assert f"Command:\n\n```\n{faults}\n```" in (tmp_path / "report.md").read_text()


def test_a_failing_figure_costs_neither_the_report_nor_the_episodes(tmp_path, monkeypatch, capsys):
    from m3p import cli, report

    recs = _records("w", "m3p", True)
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))

    def broken(*a):
        raise ValueError("drawing failed")

    monkeypatch.setitem(report.FIGURES, "success.png", broken)
    monkeypatch.setattr(cli.os, "_exit", lambda code: (_ for _ in ()).throw(SystemExit(code)))
    with pytest.raises(SystemExit) as ex:
        cli.main(["report", str(tmp_path), "--json"])
    assert ex.value.code == 1
    out, err = capsys.readouterr()
    assert json.loads(out)["worlds"]["w"]["planners"]["m3p"]["success_rate"] == 1.0
    assert err.strip().splitlines() == ["m3p: error: success.png not written: ValueError: drawing failed"]
    assert "success.png not written" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "time_to_localize.png").exists() and len(read_episodes(tmp_path / "episodes.jsonl")) == 4


def test_bench_records_as_it_goes_resumes_and_reports(tmp_path):
    out = tmp_path / "b"
    recs = run_bench([WORLD], ["m3p", "spin"], [0], out, max_time=10.0, progress=False)
    assert len(recs) == 2
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2
    r = json.loads(lines[0])
    for k in ("world", "planner", "seed", "correct", "time_to_localize_s", "oracle_time_s", "replan_detail"):
        assert k in r
    # an interrupted run: keep one record and a torn second line, then run the same command
    (out / "episodes.jsonl").write_text(lines[0] + "\n" + lines[1][:25])
    again = run_bench([WORLD], ["m3p", "spin"], [0], out, max_time=10.0, progress=False)
    assert len(again) == 2
    assert len(read_episodes(out / "episodes.jsonl")) == 2  # one kept, one rerun, the torn line skipped
    same = {(x["planner"], x["seed"]): x["correct"] for x in recs}
    assert {(x["planner"], x["seed"]): x["correct"] for x in again} == same  # seeds fix the episodes
    rep = write_report(out)
    assert rep.figure_errors == []
    js = bench_json(rep.stats)
    p = js["worlds"][WORLD]["planners"]["m3p"]
    assert {"episodes", "success_rate", "median_time_to_localize_s", "median_oracle_ratio",
            "collisions", "median_replan_wall_s"} <= set(p)
    assert p["false_alarms_per_hour"] is not None
    assert p["episodes"] == 1
    for f in ("report.md", "success.png", "time_to_localize.png", "planning_time.png"):
        assert (out / f).stat().st_size > 0


def test_a_failing_episode_is_recorded_and_the_others_go_on(tmp_path, monkeypatch):
    import m3p.sim

    real = m3p.sim.run_episode

    def flaky(world, cfg, seed=0, options=None):
        if seed == 1:
            raise RuntimeError("boom")
        return real(world, cfg, seed=seed, options=options)

    monkeypatch.setattr(m3p.sim, "run_episode", flaky)
    recs = run_bench([WORLD], ["spin"], [0, 1, 2], tmp_path, max_time=2.0, progress=False)
    errs = [r for r in recs if "error" in r]
    assert [r["seed"] for r in errs] == [1] and "boom" in errs[0]["error"]
    assert len(recs) == 3
    # a rerun retries the failed one only
    monkeypatch.setattr(m3p.sim, "run_episode", real)
    recs = run_bench([WORLD], ["spin"], [0, 1, 2], tmp_path, max_time=2.0, progress=False)
    assert not any("error" in r for r in recs)
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 4


def test_faults_are_part_of_an_episodes_identity(tmp_path):
    faults = {"p_miss": 0.2, "false_positive_rate": 0.1, "noise_scale": 1.5}
    plain = run_bench([WORLD], ["spin"], [0], tmp_path, max_time=3.0, progress=False)
    faulty = run_bench([WORLD], ["spin"], [0], tmp_path, max_time=3.0, settings=faults, progress=False)
    assert len(plain) == len(faulty) == 1
    assert faulty[0]["p_miss"] == 0.2 and plain[0]["p_miss"] == 0.0
    assert len(read_episodes(tmp_path / "episodes.jsonl")) == 2  # both kept, neither skipped the other
    again = run_bench([WORLD], ["spin"], [0], tmp_path, max_time=3.0, settings=faults, progress=False)
    assert again == faulty and len(read_episodes(tmp_path / "episodes.jsonl")) == 2  # resumed: nothing rerun
    stats = write_report(tmp_path).stats
    assert set(stats[WORLD]) == {"spin", "spin (miss 0.2, fp 0.1, noise x1.5)"}
    with pytest.raises(ConfigError, match="settings"):
        run_bench([WORLD], ["spin"], [0], tmp_path, settings={"p_mis": 0.2}, progress=False)
    # the other settings are part of the identity too, and name the label
    paper = run_bench([WORLD], ["spin"], [0], tmp_path, max_time=3.0, settings={"weight_model": "paper"},
                      progress=False)
    assert paper[0]["weight_model"] == "paper" and len(read_episodes(tmp_path / "episodes.jsonl")) == 3
    assert "spin (paper weights)" in write_report(tmp_path).stats[WORLD]



def test_parameters_of_a_config_file_are_part_of_an_episodes_identity(tmp_path):
    from m3p.config import Config
    from m3p.config_file import with_overrides
    from m3p.sim import EpisodeOptions, run_episode

    # the same parameters written two ways (1 and 1.0, another order) are one setting
    cfg_a = {"tracker": {"likelihood_temper": 1}, "planner": {"local_motions": True}}
    cfg_b = {"planner": {"local_motions": True}, "tracker": {"likelihood_temper": 1.0}}
    plain = run_bench([WORLD], ["m3p"], [0], tmp_path, max_time=3.0, progress=False)
    full = run_bench([WORLD], ["m3p"], [0], tmp_path, max_time=3.0, settings={"config": cfg_a}, progress=False)
    again = run_bench([WORLD], ["m3p"], [0], tmp_path, max_time=3.0, settings={"config": cfg_b}, progress=False)
    assert again == full and len(read_episodes(tmp_path / "episodes.jsonl")) == 2  # resumed: nothing rerun
    assert full[0]["config"] == cfg_a and "config" not in plain[0]
    # the record is the episode those parameters give
    ep = run_episode(load_world(WORLD), with_overrides(Config(max_time=3.0), cfg_a), seed=0,
                     options=EpisodeOptions(planner="m3p"))
    assert full[0]["true_start"] == ep.summary["true_start"]
    assert full[0]["time_to_localize_s"] == ep.summary["time_to_localize_s"]
    assert full[0]["replans"] == ep.summary["replans"]
    labels = set(write_report(tmp_path).stats[WORLD])
    assert labels == {"m3p", "m3p (planner.local_motions=true, tracker.likelihood_temper=1)"}
    with pytest.raises(ConfigError, match="settings: config: planner.lookahed: unknown parameter"):
        run_bench([WORLD], ["m3p"], [1], tmp_path, settings={"config": {"planner": {"lookahed": 0.2}}}, progress=False)
    assert len(read_episodes(tmp_path / "episodes.jsonl")) == 2  # refused before any episode ran


@pytest.mark.parametrize("text,expect", [
    ("planner: {objective: fastest}", "planner.objective must be"),
    ("planner: {lookahed: 0.2}", "planner.lookahed: unknown parameter"),
    ("sensor: {max_range: 2}", "sensor: not a section here (the world's own"),
    ("planner: {local_motions: 1}", "planner.local_motions: must be true or false"),
    ("tracker: {likelihood_temper: high}", "tracker.likelihood_temper: must be a number"),
    ("tracker: {weight_model: paper}", "set by the option --weight-model"),
    ("tracker: {likelihood_temper: 2}", "tracker.likelihood_temper must be <= 1"),
    ("tracker: {gate: chi2}", "tracker.gate: unknown parameter"),  # variants that lost are gone
    ("planner: {objective: rate}", "planner.objective must be one of 'gain', 'entropy_rate'"),
    ("planner: {rate_offset: 2.0}", "planner.rate_offset is used only when planner.objective is 'entropy_rate'"),
    ("tracker: {calibration_decay: 0.9}", "tracker.calibration_decay is used only when tracker.temper_model is"),
    ("[1, 2]", "must be a mapping of sections"),
    ("planner: [1, 2", "not YAML or JSON"),
])
def test_a_bad_config_file_is_refused_naming_the_file_and_the_field(tmp_path, text, expect):
    from m3p.config_file import read_overrides

    p = tmp_path / "params.yaml"
    p.write_text(text + "\n")
    with pytest.raises(ConfigError) as e:
        read_overrides(p)
    assert str(p) in str(e.value) and expect in str(e.value), str(e.value)

def test_dask_executor_against_a_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        recs = run_bench([WORLD], ["spin", "m3p"], [0], tmp_path, executor="dask",
                         scheduler=cluster.scheduler_address, max_time=10.0, progress=False)
    assert sorted(r["planner"] for r in recs) == ["m3p", "spin"]
    assert not any("error" in r for r in recs)
    local = run_bench([WORLD], ["spin", "m3p"], [0], tmp_path / "local", max_time=10.0, progress=False)
    def key(rs):
        return sorted((r["planner"], r["correct"], r["time_to_localize_s"], r["path_length_m"]) for r in rs)

    assert key(recs) == key(local)  # the same episodes wherever they run


def test_dask_needs_a_reachable_scheduler(tmp_path):
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError):
        run_bench([WORLD], ["spin"], [0], tmp_path, executor="dask", scheduler=None, progress=False)


def test_generated_rooms_world_has_identical_rooms_and_a_few_unique_markers():
    d = rooms_world(4, 4, seed=3)
    w = world_from_dict(d)
    ids, counts = np.unique(w.landmark_ids, return_counts=True)
    assert counts[ids == 1][0] == 16  # one per room
    assert 2 <= len(w.unique_ids) <= 6
    assert rooms_world(4, 4, seed=3) == d  # the seed fixes it
    assert rooms_world(4, 4, seed=4) != d


def test_office_world_ends_are_told_apart_only_by_unique_markers():
    w = load_world("office")
    assert w.name == "office"
    assert set(w.unique_ids.tolist()) == {90, 91, 92}
    assert world_from_dict(office_world()).content_hash() == w.content_hash()


@pytest.mark.parametrize("planner", ["random", "spin", "greedy", "entropy"])
def test_baselines_run_and_never_leave_the_free_space_for_long(maze, cfg, planner):
    import dataclasses

    from m3p.sim import EpisodeOptions, run_episode

    c = dataclasses.replace(cfg, max_time=40.0)
    ep = run_episode(maze, c, seed=1, options=EpisodeOptions(planner=planner, oracle=True))
    s = ep.summary
    assert s["planner"] == planner and s["replans"] >= 1
    assert s["oracle_time_s"] is None or s["oracle_time_s"] > 0
    assert s["collisions"] <= 5


def test_the_bench_command_adds_its_command_to_a_directory_that_had_episodes(tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("m3p")
    exe = str(exe) if exe.exists() else shutil.which("m3p")
    assert exe, "the m3p entry point is not installed"
    out = tmp_path / "b"
    cmds = [[exe, "bench", "four-rooms", "--planners", "spin", "--seeds", s, "--max-time", "0.5", "--workers", "1",
             "--out", str(out)] for s in ("0:1", "1:2")]
    for c in cmds:
        r = subprocess.run(c, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    md = (out / "report.md").read_text()
    assert "Commands:" in md and "--seeds 0:1" in md and "--seeds 1:2" in md
    (out / "episodes.jsonl").unlink()  # a fresh start in the same directory
    r = subprocess.run(cmds[1], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    md = (out / "report.md").read_text()
    assert "Command:" in md and "--seeds 0:1" not in md and "--seeds 1:2" in md


def test_the_all_episodes_times_count_a_failure_at_its_time_limit():
    ok = {"correct": True, "collisions": 0, "localized": True, "max_time_s": 300.0}
    rs = [dict(ok, time_to_localize_s=t) for t in (10.0, 20.0, 30.0)]
    rs += [dict(ok, correct=False, time_to_localize_s=5.0),  # wrong: fast, yet counted at the limit
           dict(ok, collisions=1, time_to_localize_s=8.0)]  # a contact: likewise
    t = time_all(rs)
    assert t["mean"] == pytest.approx((10 + 20 + 30 + 300 + 300) / 5)
    assert t["median"] == 30.0 and t["p90"] == pytest.approx(300.0)
    assert time_all([]) is None
