"""Kidnapped again: bumper evidence, the kidnap detector, re-initialization (issue 4)."""

import numpy as np
import pytest

from m3p.belief import GaussianMixtureBelief, MultiHypothesisTracker
from m3p.belief.consistency import KidnapDetector
from m3p.belief.tracker import StepInfo
from m3p.config import DetectorConfig, TrackerConfig
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.sim import EpisodeOptions, run_episode
from m3p.sim.robot import TrueRobot
from m3p.rng import make_streams

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])


def test_a_bump_favours_the_modes_that_expected_it(maze):
    tr = MultiHypothesisTracker(UnicycleModel(maze.motion), LandmarkSensor(maze), TrackerConfig())
    # mode 0 a hair from the bottom wall facing it; mode 1 in the open, facing the same way
    near = [3.4, maze.bounds[1] + maze.robot_radius + 0.005, -np.pi / 2]
    free = np.array(maze.sample_free(1, rng=np.random.default_rng(0), margin=0.5)[0])
    free[2] = -np.pi / 2
    b = GaussianMixtureBelief.uniform(np.array([near, free]), P0)
    nb = tr.bump(b, np.array([0.25, 0.0]), maze)
    assert nb.weights[0] / nb.weights[1] == pytest.approx(1.0 / tr.cfg.bump_free_likelihood)
    assert np.isclose(nb.weights.sum(), 1.0) and len(nb) == 2  # evidence only: nobody removed here


def test_a_bump_moves_the_modes_that_foresaw_it_to_the_wall(maze):
    """A contact conditions each mode that foresaw it on where the wall is: a mode that put the
    wall 1.5 cm beyond the robot's reach moves at least that far toward it and grows surer
    across the wall; one that already reached it moves less (its far tail is cut); one in the
    open keeps its mean."""
    tr = MultiHypothesisTracker(UnicycleModel(maze.motion), LandmarkSensor(maze), TrackerConfig())
    r, y0 = maze.robot_radius, maze.bounds[1]
    u = np.array([0.25, 0.0])
    step = 0.25 * maze.motion.dt  # facing the bottom wall: the step's length toward it
    short = [3.4, y0 + r + step + 0.015, -np.pi / 2]  # the step would stop 1.5 cm short
    touching = [3.6, y0 + r + step - 0.01, -np.pi / 2]
    free = np.array(maze.sample_free(1, rng=np.random.default_rng(0), margin=0.5)[0])
    b = GaussianMixtureBelief.uniform(np.array([short, touching, free]), P0)
    foreseen = tr.bump_foreseen(b, u, maze)
    assert foreseen.tolist() == [True, True, False]
    nb = tr.bump(b, u, maze, foreseen=foreseen)
    moved = b.means[:, 1] - nb.means[:, 1]  # toward the wall (-y)
    assert 0.015 <= moved[0] <= 0.03 and abs(nb.means[0, 0] - short[0]) < 1e-9
    assert nb.covs[0, 1, 1] < 0.5 * P0[1, 1]
    assert 0.0 < moved[1] < 0.6 * moved[0]
    np.testing.assert_array_equal(nb.means[2], b.means[2])


def _info(n_matched, unexplained):
    return StepInfo(n_matched=np.asarray(n_matched), unexplained=np.asarray(unexplained, dtype=float))


def test_detector_fires_only_when_no_mode_explains_the_scans():
    det = KidnapDetector(DetectorConfig())
    # one mode of two explains everything: never fires
    assert not any(det.update(_info([3, 0], [0, 3])) for _ in range(500))
    # the odd miss and clutter of a tracked robot: never fires
    rng = np.random.default_rng(1)
    fired = [det.update(_info([rng.integers(1, 4)], [rng.random() < 0.25])) for _ in range(5000)]
    assert not any(fired)
    # nothing explained any more: fires within a few scans, then restarts
    steps = next(k for k in range(1, 50) if det.update(_info([0, 0], [3, 2])))
    assert steps <= 6 and det.statistic == 0.0
    assert not KidnapDetector(DetectorConfig(enabled=False)).update(_info([0], [100]))


def _track(world, tracker, truth, belief, steps, seed, **faults):
    """Scans of a still robot at ``truth`` fed to the tracker; returns the detector's alarms."""
    streams = make_streams(seed)
    robot = TrueRobot(world, UnicycleModel(world.motion, noise_scale=faults.pop("noise_scale", 1.0)),
                      tracker.sensor, truth, streams, **faults)
    det = KidnapDetector(DetectorConfig())
    alarms = []
    for k in range(steps):
        belief, info = tracker.step(belief, np.zeros(2), robot.scan())
        if det.update(info):
            alarms.append(k)
    return alarms


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detector_is_quiet_on_a_faulty_sensor_and_fires_after_a_kidnapping(maze, seed):
    sensor = LandmarkSensor(maze)
    tr = MultiHypothesisTracker(UnicycleModel(maze.motion), sensor, TrackerConfig())
    rng = np.random.default_rng(seed)
    poses = maze.sample_free(40, rng=rng, margin=0.05)
    seen = [p for p in poses if len(sensor.observe(p)) >= 2][:2]
    truth, elsewhere = seen
    faults = dict(p_miss=0.2, false_positive_rate=0.1, noise_scale=1.5)
    b = GaussianMixtureBelief.uniform(truth[None], P0)
    assert _track(maze, tr, truth, b, 300, seed, **faults) == []  # 30 s of bad scans, no alarm
    wrong = GaussianMixtureBelief.uniform(elsewhere[None], P0)
    alarms = _track(maze, tr, truth, wrong, 30, seed, **faults)
    assert alarms and alarms[0] <= 10, alarms  # within a second


def test_kidnapped_after_localizing_it_notices_and_localizes_again(maze, cfg):
    opt = EpisodeOptions(true_pose=(3.4, 0.6, -1.57), kidnap_at=40.0, kidnap_to=(0.38, 3.1, 1.57))
    s = run_episode(maze, cfg.__class__(max_time=200.0), seed=21, options=opt).summary
    replay = "m3p run maze --true-pose 3.4 0.6 -1.57 --kidnap-at 40 --kidnap-to 0.38 3.1 1.57 --seed 21"
    assert s["kidnap_detected"] and s["kidnap_detect_delay_s"] <= 2.0, f"{replay} -> {s}"
    assert s["correct"] and s["time_to_localize_s"] > 40.0, f"{replay} -> {s}"
    assert s["false_alarms"] == 0 and s["reinits"] >= 1


@pytest.mark.parametrize("failure", ["no path", "crash"])
def test_planner_failures_fall_back_to_the_safe_action_and_are_logged(maze, cfg, monkeypatch, tmp_path, failure):
    import json

    from m3p.errors import PlanningError
    from m3p.planning.paths import GridPlanner

    def broken(self, search, goal):
        if failure == "no path":
            raise PlanningError("no path to the target")
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(GridPlanner, "path", broken)
    opt = EpisodeOptions(true_pose=(3.4, 0.6, -1.57), out_dir=tmp_path)
    s = run_episode(maze, cfg.__class__(max_time=15.0), seed=0, options=opt).summary
    assert s["collisions"] == 0  # the fallback turns in place, safe for every hypothesis
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    falls = [e for e in events if e["type"] == "fallback"]
    assert falls, "no fallback event"
    expect = "no candidate" if failure == "no path" else "planner error: ZeroDivisionError"
    assert all(expect in e["reason"] for e in falls), falls[0]


def test_a_replan_past_its_wall_clock_cap_is_cut_short_scored_and_logged(maze, cfg, tmp_path):
    import dataclasses
    import json

    tight = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, rollout_wall_cap=1e-6),
                                max_time=8.0)
    opt = EpisodeOptions(true_pose=(3.4, 0.6, -1.57), out_dir=tmp_path)
    run_episode(maze, tight, seed=0, options=opt)
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    cut = [e for e in events if e["type"] == "rollouts_truncated"]
    replans = [e for e in events if e["type"] == "replan" and e["candidates"]]
    assert cut and replans and all(e["step"] == 1 for e in cut)
    assert all(np.isfinite(c["score"]) for e in replans for c in e["candidates"])


def test_a_correct_mode_missing_a_landmark_on_its_view_edge_does_not_fire():
    # the robot sees nothing; its mode, 0.05 rad off, expects a landmark just inside the field
    # of view, scan after scan (maze seed 74 fired so): those misses are not sure ones
    from m3p.world import world_from_dict

    w = world_from_dict({"bounds": [0, 0, 4, 2], "landmarks": [{"id": 1, "x": 2.0, "y": 1.0}]})
    sensor = LandmarkSensor(w)
    tr = MultiHypothesisTracker(UnicycleModel(w.motion), sensor, TrackerConfig())
    fov = sensor.cfg.half_fov
    truth = np.array([1.0, 1.0, -(fov + 0.02)])
    assert len(sensor.observe(truth)) == 0
    mode = truth + [0.0, 0.0, 0.05]
    b = GaussianMixtureBelief.uniform(mode[None], np.diag([0.01 ** 2, 0.01 ** 2, 0.03 ** 2]))
    _, info = tr.update_only(b, sensor.observe(truth))
    assert info.n_predicted[0] == 1  # it does expect the landmark
    assert _track(w, tr, truth, b, 300, 0) == []


def test_the_bump_test_fires_on_bumps_no_mode_foresaw_and_scans_do_not_outweigh_it():
    det = KidnapDetector(DetectorConfig())
    explained = _info([3], [0])  # a scan the belief explains in full
    # a quarter of the bumps surprising every mode (five times the nominal rate): never fires
    assert not any(det.update(explained, k % 4 != 0) for k in range(400))  # (foreseen?)
    det = KidnapDetector(DetectorConfig())
    for _ in range(4):  # four surprises in a row, each followed by scans that match
        assert not det.update(_info([3], [0]), False)
        assert not any(det.update(explained) for _ in range(100))
    assert det.update(explained, False) and det.cause == "bumps"  # the fifth fires
    assert det.statistic == det.bump_statistic == 0.0


def _two_rooms_one_door_closed():
    """Two identical rooms side by side, the same markers in each; the right room's door (in
    its bottom wall) is closed, so only there does a robot facing the door bump into it."""
    from m3p.world.generate import rooms_world
    from m3p.world.loader import world_from_dict

    d = rooms_world(1, 2, seed=0)
    d["walls"].append([2.3, 0.7, 2.7, 0.7])
    return world_from_dict(d, source="two-rooms")


@pytest.mark.parametrize("belief_in", ["the other room", "the true room"])
def test_bumps_that_no_mode_foresaw_send_the_agent_back_to_global_localization(belief_in):
    from m3p import LocalizationAgent
    from m3p.agent import LOCALIZED

    world = _two_rooms_one_door_closed()
    truth = np.array([2.5, 0.85, -np.pi / 2])  # right room, facing its closed door
    mean = truth - [1.2, 0.0, 0.0] if belief_in == "the other room" else truth  # left: its door is open
    agent = LocalizationAgent(world, "m3p", seed=0)
    agent.belief, agent.phase = GaussianMixtureBelief.uniform(mean[None], P0), LOCALIZED
    sensor, rng = LandmarkSensor(world), np.random.default_rng(0)
    for k in range(30):  # the robot pushes into the door: no motion, the bumper fires each cycle
        agent._last_cmd = np.array([0.2, 0.0])
        agent.step(sensor.sample(truth, rng=rng), odometry=(0.0, 0.0, 0.1), bumped=True)
        if agent.phase == "initializing":
            break
    alarms = [e for e in agent.events if e["type"] == "kidnap_suspected"]
    if belief_in == "the true room":
        assert alarms == [] and agent.phase == LOCALIZED
    else:  # the scans match the wrong room's markers; only the bumps say it is lost
        assert [e["cause"] for e in alarms] == ["bumps"] and k == 4, (k, agent.events)


def test_a_back_off_that_bumps_too_turns_in_place_then_replans():
    from m3p import LocalizationAgent
    from m3p.agent import LOCALIZING

    world = _two_rooms_one_door_closed()
    agent = LocalizationAgent(world, "m3p", seed=0)
    truth = np.array([1.3, 1.3, np.pi / 2])  # the two rooms' modes see the same markers
    agent.belief = GaussianMixtureBelief.uniform(np.array([truth, truth + [1.2, 0.0, 0.0]]), P0)
    agent.phase, agent._last_cmd = LOCALIZING, np.array([0.2, 0.0])
    sensor = LandmarkSensor(world)
    back = agent.step(sensor.observe(truth), odometry=(0.0, 0.0, 0.1), bumped=True)  # the forward step was blocked
    assert back.v < 0 and back.omega == 0
    turn = agent.step(sensor.observe(truth), odometry=(0.0, 0.0, 0.1), bumped=True)  # and so was the way back
    assert turn.v == 0 and turn.omega > 0
    turned, cmd, commands = 0.0, turn, []
    while not any(e["type"] == "replan" for e in agent.events):  # a quarter turn, then a replan
        commands.append((cmd.v, cmd.omega))
        turned += cmd.omega * 0.1
        truth[2] += cmd.omega * 0.1
        cmd = agent.step(sensor.observe(truth), odometry=(0.0, cmd.omega, 0.1))
    assert all(v == 0 and w > 0 for v, w in commands) and turned == pytest.approx(np.pi / 2, abs=0.07)
    assert [e["reason"] for e in agent.events if e["type"] == "replan"] == ["backed off"]
