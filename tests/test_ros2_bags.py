"""Recorded ROS 2 data both ways (issue 12, section 3): a simulated episode written as a bag,
replayed through a fresh agent, localizes where the live one did; bad bags are one line."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("rosbags")

from m3p.ros2.bag import BagError, McapWriter, read_cycles  # noqa: E402
from m3p.ros2 import DETECTIONS, ODOMETRY, detections_msg, odometry_msg  # noqa: E402
from m3p.world.generate import rooms_world, write_map_world  # noqa: E402

M3P = [sys.executable, "-m", "m3p.cli"]


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    d = tmp_path_factory.mktemp("building")
    write_map_world(rooms_world(2, 3, seed=0, wall=0.1), d / "b.yaml", resolution=0.05, thickness=0.1)
    return d / "b.yaml"


def _cli(*args, cwd):
    return subprocess.run(M3P + list(args), capture_output=True, text=True, cwd=cwd, timeout=600)


def _live(world, tmp_path):
    """``m3p run`` of ``world``, seed 1, recording live/episode.mcap: its summary (localized, correct)."""
    live = _cli("run", str(world), "--seed", "1", "--out", "live", "--bag", "live/episode.mcap",
                "--no-animation", "--json", cwd=tmp_path)
    assert live.returncode == 0, live.stderr
    s_live = json.loads(live.stdout)
    assert s_live["localized"] and s_live["correct"]
    return s_live


def _replayed(world, tmp_path, s_live):
    """``m3p replay`` of live/episode.mcap: its summary, checked to localize correctly at the live
    run's time and pose."""
    rp = _cli("replay", "live/episode.mcap", "--world", str(world), "--out", "rp", "--json", cwd=tmp_path)
    assert rp.returncode == 0, rp.stderr
    s = json.loads(rp.stdout)
    assert s["localized"] and s["correct"]
    assert s["localized_at_stamp_s"] == pytest.approx(s_live["time_to_localize_s"], abs=1e-6)
    ev = [json.loads(line) for line in (tmp_path / "live" / "events.jsonl").read_text().splitlines()]
    assert np.allclose(s["pose"], next(e["pose"] for e in ev if e["type"] == "localized"), atol=1e-6)
    return s


def test_a_recorded_episode_replays_to_the_same_localization(building, tmp_path):
    s = _replayed(building, tmp_path, _live(building, tmp_path))
    assert s["ground_truth"]
    assert s["modes_over_time"][-1][1] == 1
    for f in ("m3p.mcap", "summary.json", "log.npz", "replay.html"):
        assert (tmp_path / "rp" / f).stat().st_size > 0
    # the replay's own bag holds what a ROS user opens: the pose, the modes, the commands
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "rp" / "m3p.mcap"]) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
        last = None
        for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == "/m3p/pose"]):
            last = r.deserialize(raw, c.msgtype)
    assert topics == {"/m3p/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
                      "/m3p/modes": "geometry_msgs/msg/PoseArray", "/m3p/cmd_vel": "geometry_msgs/msg/Twist"}
    assert (last.pose.pose.position.x, last.pose.pose.position.y) == pytest.approx(tuple(s["pose"][:2]), abs=1e-6)


def _bag(path, odo_stamps, det_stamps, class_id="3"):
    """Header stamps as given; the bag's receive times in the order given."""
    with McapWriter(path) as w:
        for k, t in enumerate(odo_stamps):
            w.write("/odom", ODOMETRY, 1.0 + 0.001 * k, odometry_msg(w.make, t, (0, 0, 0), 0.2, 0.1))
        for k, t in enumerate(det_stamps):
            m = detections_msg(w.make, t, [3], np.array([[1.0, 0.1]]))
            m.detections[0].results[0].hypothesis.class_id = class_id
            w.write("/landmarks", DETECTIONS, 1.0 + 0.001 * k, m)


def test_odometry_between_scans_becomes_each_cycles_motion(tmp_path):
    _bag(tmp_path / "a.mcap", [0.05 * k for k in range(1, 41)], [0.1 * k for k in range(1, 21)])
    c = read_cycles(tmp_path / "a.mcap")
    assert len(c.cycles) == 20 and c.cycles[0].odometry is None
    v, w, dt = c.cycles[5].odometry
    assert (v, w, dt) == pytest.approx((0.2, 0.1, 0.1))
    d = c.cycles[3].detections[0]
    assert d.id == 3 and d.range == pytest.approx(1.0) and d.bearing == pytest.approx(0.1)


def test_class_ids_that_are_not_integers_are_counted_and_skipped(tmp_path):
    _bag(tmp_path / "a.mcap", [0.1, 0.2, 0.3], [0.1, 0.2, 0.3], class_id="door_sign")
    c = read_cycles(tmp_path / "a.mcap")
    assert c.skipped == {"detections without an integer class id": 3}
    assert all(not cy.detections for cy in c.cycles)


@pytest.mark.parametrize("make_bag, words", [
    (lambda p: _bag(p, [0.1, 0.2], [0.1, 0.3, 0.2]), "/landmarks stamps go backwards"),
    (lambda p: p.write_text("not a bag"), "cannot read as a ROS 2 bag"),
])
def test_a_bad_bag_is_one_line(tmp_path, building, make_bag, words):
    make_bag(tmp_path / "x.mcap")
    with pytest.raises(BagError, match=words):
        read_cycles(tmp_path / "x.mcap")
    r = _cli("replay", "x.mcap", "--world", str(building), "--out", "o", cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and words in r.stderr, r.stderr


def test_a_missing_topic_names_the_topics_there(tmp_path):
    _bag(tmp_path / "a.mcap", [0.1, 0.2], [0.1, 0.2])
    with pytest.raises(BagError, match=r"no topic /scan_markers \(topics: /landmarks, /odom\)"):
        read_cycles(tmp_path / "a.mcap", detections_topic="/scan_markers")


def test_the_rclpy_node_is_wiring_only():
    import ast
    from pathlib import Path

    import m3p.ros2

    src = (Path(m3p.ros2.__file__).parent / "node.py").read_text()
    mods = set()
    for n in ast.walk(ast.parse(src)):
        if isinstance(n, ast.Import):
            mods |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            mods.add(n.module)
    assert mods <= {"__future__", "argparse", "rclpy", "rclpy.node", "geometry_msgs", "nav_msgs.msg", "vision_msgs.msg",
                    "sensor_msgs.msg",
                    "m3p.agent", "m3p.ros2", "m3p.world"}, mods


@pytest.fixture(scope="module")
def lidar_rooms(tmp_path_factory):
    """2 x 2 look-alike rooms for a laser robot (a post where each unique marker was), no markers."""
    from m3p.world.generate import rooms_world, with_lidar, write_world

    out = tmp_path_factory.mktemp("lidar") / "rooms.yaml"
    write_world(with_lidar(rooms_world(2, 2, seed=0)), out)
    return out


def test_a_recorded_lidar_episode_replays_to_the_same_localization(lidar_rooms, tmp_path):
    s_live = _live(lidar_rooms, tmp_path)  # seed 1: a start that needs motion and replans
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "live" / "episode.mcap"]) as r:
        con = next(c for c in r.connections if c.topic == "/scan")
        steps = len(np.load(tmp_path / "live" / "log.npz")["t"])
        assert con.msgtype == "sensor_msgs/msg/LaserScan" and con.msgcount == steps
        first = r.deserialize(next(r.messages(connections=[con]))[2], con.msgtype)
    assert len(first.ranges) == 271 and first.angle_min == pytest.approx(-2.356)
    s = _replayed(lidar_rooms, tmp_path, s_live)
    assert s["scans"] == steps and s_live["replans"] >= 1


def test_laser_scans_clock_the_cycles_each_with_the_latest_detections_before_it(tmp_path):
    from m3p.models.lidar import LaserScan
    from m3p.ros2 import LASER_SCAN, laser_scan_msg

    with McapWriter(tmp_path / "a.mcap") as w:
        for k in range(1, 41):
            w.write("/odom", ODOMETRY, 0.05 * k, odometry_msg(w.make, 0.05 * k, (0, 0, 0), 0.2, 0.0))
        for k in range(1, 11):  # scans at 0.2 s, detections at 0.07 s
            w.write("/scan", LASER_SCAN, 0.2 * k, laser_scan_msg(w.make, 0.2 * k, LaserScan([1.0, np.inf, 2.0], -0.5, 0.5,
                                                                                            0.1, 5.0)))
        for k in range(1, 29):
            w.write("/landmarks", DETECTIONS, 0.07 * k, detections_msg(w.make, 0.07 * k, [k], np.array([[1.0, 0.1]])))
    c = read_cycles(tmp_path / "a.mcap", scan_topic="/scan")
    assert len(c.cycles) == 10 and [cy.t for cy in c.cycles] == pytest.approx([0.2 * k for k in range(1, 11)])
    assert [cy.detections[0].id for cy in c.cycles[:3]] == [2, 5, 8]  # 0.14 s, 0.35 s, 0.56 s
    assert c.cycles[1].odometry == pytest.approx((0.2, 0.0, 0.2))
    assert np.array_equal(c.cycles[0].laser.valid, [True, False, True]) and c.cycles[0].laser.angle_increment == 0.5
    assert c.skipped["detection messages followed by another before the next laser scan"] == 28 - 10
    only_scans = read_cycles(tmp_path / "a.mcap", detections_topic="/none", scan_topic="/scan")
    assert len(only_scans.cycles) == 10 and not any(cy.detections for cy in only_scans.cycles)
    with pytest.raises(BagError, match="no topic /lidar"):
        read_cycles(tmp_path / "a.mcap", detections_topic="/none", scan_topic="/lidar")
