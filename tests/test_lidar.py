"""The lidar's pieces: the scan type, the world's ``lidar:`` block and the ray caster."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from m3p import LaserScan, load_world
from m3p.errors import ScanError, WorldError
from m3p.geometry import pose_residual
from m3p.models.lidar import LidarSensor
from m3p.world.generate import rooms_world, write_map_world
from m3p.world.loader import world_from_dict
from reference import cast_rays

LIDAR = {"angle_min": -2.356, "angle_max": 2.356, "beams": 271, "range_min": 0.05, "range_max": 8.0,
         "range_std": 0.02}
BOX = {"name": "box", "bounds": [0, 0, 4, 3], "landmarks": [],
       "walls": [[0, 0, 4, 0], [4, 0, 4, 3], [4, 3, 0, 3], [0, 3, 0, 0], [2, 0, 2, 1.5]], "lidar": LIDAR}


def test_a_scan_reads_no_return_as_ros_does():
    s = LaserScan([1.0, math.inf, math.nan, 0.01, 9.0, 8.0, 0.05], -1.0, 0.5, 0.05, 8.0)
    assert s.valid.tolist() == [True, False, False, False, False, True, True]
    assert np.allclose(s.angles, -1.0 + 0.5 * np.arange(7))


@pytest.mark.parametrize("kw, field", [
    (dict(angle_increment=math.nan), "angle_increment"),
    (dict(range_min=2.0, range_max=1.0), "range_max"),
    (dict(ranges="far"), "ranges"),
    (dict(angle_min=None), "angle_min"),
])
def test_a_malformed_scan_is_refused_naming_its_field(kw, field):
    args = dict(ranges=[1.0, 2.0], angle_min=0.0, angle_increment=0.1, range_min=0.1, range_max=5.0) | kw
    with pytest.raises(ScanError, match=f"LaserScan.{field}"):
        LaserScan(**args)


def test_a_world_carries_its_lidar_and_needs_no_markers():
    w = world_from_dict({k: v for k, v in BOX.items() if k != "landmarks"}, source="box.yaml")
    assert w.lidar.beams == 271 and isinstance(w.lidar.beams, int) and len(w.landmark_ids) == 0
    assert math.isclose(w.lidar.angle_increment, 4.712 / 270)
    assert load_world("maze").lidar is None


@pytest.mark.parametrize("change, message", [
    ({"beams": 2.5}, "lidar.beams must be an integer"),
    ({"range_max": 0.01}, "lidar.range_max must be > lidar.range_min"),
    ({"angle_max": -3.0}, "lidar.angle_max must be > lidar.angle_min"),
    ({"range_std": 0}, "lidar.range_std must be > 0"),
    ({"fov": 1}, "lidar.fov is not a known key"),
])
def test_a_bad_lidar_block_names_the_file_and_field(change, message):
    with pytest.raises(WorldError, match=f"box.yaml: {message}"):
        world_from_dict(BOX | {"lidar": LIDAR | change}, source="box.yaml")


def test_the_ranges_are_the_distances_to_the_walls():
    s = LidarSensor(world_from_dict(BOX))
    r = s.ranges(np.array([[1.0, 1.0, 0.0], [3.0, 2.0, math.pi / 2]]), np.array([0, math.pi / 2, math.pi, math.pi / 4]))
    # from (1, 1): the wall x = 2 at 1 m; y = 3 at 2 m; x = 0 at 1 m; 45 degrees passes over the
    # half wall (it ends at y = 1.5) to y = 3 at x = 3; from (3, 2) facing +y: the top wall,
    # over the half wall to x = 0, the floor, the top wall at x = 2
    assert np.allclose(r[0], [1.0, 2.0, 1.0, 2.0 * math.sqrt(2)])
    assert np.allclose(r[1], [1.0, 3.0, 2.0, math.sqrt(2)])
    assert np.isinf(s.grid.cast(np.array([[1.0, 1.0, 0.0]]), np.array([math.pi / 2]), 1.5)).all()


@pytest.mark.parametrize("which", ["maze", "map"])
def test_the_ray_caster_agrees_with_every_edge_tested(which, tmp_path):
    if which == "maze":
        w = world_from_dict(yaml.safe_load(_maze_file().read_text()) | {"lidar": LIDAR}, source="maze")
    else:  # a map_server building: its occupied cells' edges
        write_map_world(rooms_world(2, 2, seed=3, wall=0.1), tmp_path / "b.yaml", resolution=0.05, thickness=0.1)
        w = world_from_dict(yaml.safe_load((tmp_path / "b.yaml").read_text()) | {"lidar": LIDAR},
                            source="b.yaml", base_dir=tmp_path)
    s = LidarSensor(w)
    rng = np.random.default_rng(0)
    poses = w.sample_free(40, rng=rng)
    got = s.ranges(poses)
    want = cast_rays(w.occluders, poses, s.angles, w.lidar.range_max)
    assert np.isfinite(got).mean() > 0.5
    assert np.array_equal(np.isinf(got), np.isinf(want))
    assert np.allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-9)


def test_the_true_scan_is_the_ranges_with_their_noise_and_repeats_for_a_seed():
    s = LidarSensor(world_from_dict(BOX))
    pose = np.array([1.0, 1.0, 0.3])
    a = s.sample(pose, rng=np.random.default_rng(4))
    assert np.array_equal(a.ranges, s.sample(pose, rng=np.random.default_rng(4)).ranges)
    err = np.concatenate([s.sample(pose, rng=np.random.default_rng(k)).ranges - s.ranges(pose[None])[0]
                          for k in range(40)])
    assert abs(err.mean()) < 0.002 and 0.018 < err.std() < 0.022 and a.valid.all()


def _maze_file():
    from importlib import resources

    return resources.files("m3p.world").joinpath("data", "maze.yaml")


def _maze_with_lidar():
    return world_from_dict(yaml.safe_load(_maze_file().read_text()) | {"lidar": LIDAR}, source="maze")


def test_the_scan_update_agrees_with_its_reference():
    from m3p.belief.scan_update import ScanModel
    from m3p.config import ScanConfig
    from reference import scan_match

    w = _maze_with_lidar()
    sensor, model = LidarSensor(w), ScanModel(w, ScanConfig())
    rng = np.random.default_rng(5)
    truths = w.sample_free(3, rng=rng)
    scans = [model.beams(sensor.sample(t, rng=rng)) for t in truths]
    angles = scans[0][1]
    means = np.vstack([truths + rng.normal(0, [0.05, 0.05, 0.03], (3, 3)), w.sample_free(3, rng=rng)])
    covs = np.repeat(np.diag([0.01, 0.01, 0.004])[None], 6, axis=0)
    mix = np.array([0, 1, 2, 0, 1, 2])
    got = model.update(means, covs, mix, np.vstack([s[0] for s in scans]), angles, 0.5)
    for f in range(6):
        want = scan_match(model, means[f], covs[f], scans[mix[f]][0], angles, 0.5)
        for g, e in zip(got, want):
            assert np.allclose(g[f], e, rtol=1e-7, atol=1e-9)


def test_a_mode_near_the_truth_is_matched_to_it_and_outweighs_other_places():
    from m3p.belief.scan_update import ScanModel
    from m3p.config import ScanConfig

    w = _maze_with_lidar()
    sensor, model = LidarSensor(w), ScanModel(w, ScanConfig())
    rng = np.random.default_rng(11)
    for truth in w.sample_free(20, rng=rng):  # 20 poses: a statement over poses, not one
        r, a = model.beams(sensor.sample(truth, rng=rng))
        off = truth + np.r_[rng.normal(0, 0.05, 2), rng.normal(0, 0.03)]
        others = w.sample_free(5, rng=rng)
        means = np.vstack([off, others])
        covs = np.repeat(np.diag([0.01, 0.01, 0.01])[None], 6, axis=0)
        m, P, gain, ll, items, _ = model.update(means, covs, np.zeros(6, dtype=np.int64), r[None], a, 1.0)
        err = np.r_[m[0, :2] - truth[:2], math.remainder(m[0, 2] - truth[2], 2 * math.pi)]
        assert np.hypot(*err[:2]) < 0.03 and abs(err[2]) < 0.03, (truth, m[0])
        assert err @ np.linalg.solve(P[0], err) < 25.0  # its covariance covers its error (chi2, 3 dof, far tail)
        # a pose whose view differs from the truth's (a tenth of the beams by 15 cm) is told
        # apart; one matched onto a look-alike of the truth's view (the maze has many) need not be
        views = sensor.ranges(m, a)
        same = np.isclose(views, sensor.ranges(truth[None], a), atol=0.15, rtol=0) | (np.isinf(views) & np.isinf(
            sensor.ranges(truth[None], a)))
        other = (1.0 - same.mean(axis=1))[1:] > 0.1
        assert (gain[0] > gain[1:][other] + 10.0).all() and (items[0] <= items[1:][other]).all()


def test_the_global_initialization_from_one_scan_holds_the_truth():
    from m3p.belief.scan_init import scan_prior
    from m3p.belief.scan_update import ScanModel
    from m3p.config import ScanConfig

    w = _maze_with_lidar()
    sensor, model = LidarSensor(w), ScanModel(w, ScanConfig())
    rng = np.random.default_rng(21)
    counts = []
    for truth in w.sample_free(10, rng=rng):  # any pose of the maze, not one
        b = scan_prior(model, w, *model.beams(sensor.sample(truth, rng=rng)), temper=0.3, delta_w=0.01)
        e = pose_residual(b.means, truth)
        d2 = np.einsum("na,nab,nb->n", e, np.linalg.inv(b.covs), e)
        # a mode a few cm from the truth whose covariance covers it (chi2, 3 dof, 99.9%)
        assert ((np.hypot(e[:, 0], e[:, 1]) < 0.05) & (d2 < 16.0)).any(), truth
        assert np.isclose(b.weights.sum(), 1.0)
        counts.append(len(b))
    # the maze's rooms look alike in fours and eights: several modes, never the grid's thousands
    assert 1 <= min(counts) and max(counts) <= 64


@pytest.mark.parametrize("seed", range(3))
def test_the_tracker_follows_a_driven_robot_by_its_scans_alone(seed):
    from m3p.belief import GaussianMixtureBelief
    from m3p.belief.scan_update import ScanModel
    from m3p.belief.tracker import MultiHypothesisTracker
    from m3p.config import ScanConfig, TrackerConfig
    from m3p.models.motion import UnicycleModel
    from m3p.models.sensor import Detections, LandmarkSensor

    w = world_from_dict(yaml.safe_load(_maze_file().read_text()) | {"lidar": LIDAR, "landmarks": []}, source="maze")
    lidar, model, motion = LidarSensor(w), ScanModel(w, ScanConfig()), UnicycleModel(w.motion)
    tracker = MultiHypothesisTracker(motion, LandmarkSensor(w), TrackerConfig(), model)
    rng = np.random.default_rng(seed)
    pose = w.sample_free(1, rng=rng, margin=0.2)[0]
    b = GaussianMixtureBelief(pose[None] + [0.03, -0.02, 0.02], np.diag([0.05, 0.05, 0.05])[None] ** 2,
                              np.zeros(1), np.zeros(1), np.arange(1))
    for t in range(150):
        u = np.array([0.3, 0.4 * math.sin(t / 15)])
        nxt = motion.sample(pose, u, rng=rng)
        if w.in_collision(nxt[None], margin=0.05)[0]:
            u = np.array([0.0, 0.5])
            nxt = motion.sample(pose, u, rng=rng)
        pose = nxt
        b, _ = tracker.step(b, u, Detections.empty(), scan=model.beams(lidar.sample(pose, rng=rng)))
        e = pose_residual(b.means[0], pose)
        assert np.hypot(e[0], e[1]) < 0.03 and abs(e[2]) < 0.04, (t, e)


def _lidar_rooms(second_box):
    """Two closed 3.5 x 3 m rooms side by side, walls only, each with a box: the left one's at
    (0.6, 0.5), the right one's at ``second_box`` (its lower-left corner), seen by a lidar."""
    def box(x, y):
        return [[x, y], [x + 0.4, y], [x + 0.4, y + 0.4], [x, y + 0.4]]

    walls = [[0, 0, 7, 0], [7, 0, 7, 3], [7, 3, 0, 3], [0, 3, 0, 0], [3.5, 0, 3.5, 3]]
    return world_from_dict({"name": "lidar-rooms", "bounds": [0, 0, 7, 3], "walls": walls,
                            "obstacles": [box(0.6, 0.5), box(*second_box)], "landmarks": [], "lidar": LIDAR})


@pytest.mark.parametrize("seed", range(4))  # a start drawn from either room
def test_a_lidar_robot_in_two_identical_closed_rooms_says_it_cannot_tell(seed):
    from m3p.config import Config
    from m3p.sim import run_episode

    s = run_episode(_lidar_rooms((4.1, 0.5)), Config(max_time=60.0), seed=seed).summary
    assert not s["localized"] and s["ambiguous"]
    places = np.array(s["ambiguous_places"])
    assert (places[:, 0] < 3.5).any() and (places[:, 0] > 3.5).any()


@pytest.mark.parametrize("seed", range(4))
def test_a_lidar_robot_localizes_by_its_scans_alone_where_the_rooms_differ(seed):
    from m3p.config import Config
    from m3p.sim import run_episode

    s = run_episode(_lidar_rooms((5.0, 2.2)), Config(max_time=60.0), seed=seed).summary
    assert s["localized"] and s["correct"] and s["certified"] and s["collisions"] == 0


def test_generated_rooms_for_a_lidar_robot_put_a_post_where_each_unique_marker_was(tmp_path):
    import subprocess
    import sys

    from m3p.world.generate import rooms_world

    out = tmp_path / "r.yaml"
    subprocess.run([sys.executable, "-m", "m3p.cli", "world", "rooms", "--rows", "2", "--cols", "3", "--lidar",
                    "--out", str(out)], check=True, capture_output=True)
    w = load_world(out)
    unique = [lm for lm in rooms_world(2, 3, seed=0)["landmarks"] if lm["id"] >= 100]
    assert w.lidar is not None and len(w.landmark_ids) == 0 and len(w.obstacles) == len(unique) >= 2
    from m3p.geometry import rays_cross

    for lm, post in zip(unique, w.obstacles):  # each post stands in front of its marker, on its face's side
        c = post.mean(axis=0)
        assert 0.1 < np.hypot(*(c - [lm["x"], lm["y"]])) < 0.2
        assert not rays_cross(c[None], np.array([[lm["x"], lm["y"]]]), w.walls[None])[0]
        b = w.bounds
        assert b[0] < c[0] < b[2] and b[1] < c[1] < b[3]


def test_a_view_that_tells_lidar_rooms_apart_is_found_however_far_it_is():
    """In 2 x 2 look-alike rooms whose only differences are posts in the corridors, every node
    sees walls: the nodes weighed must reach the corridors, not only the nearest ones."""
    from m3p.agent import make_context
    from m3p.belief import GaussianMixtureBelief
    from m3p.config import Config
    from m3p.planning.targets import views_tell_apart
    from m3p.world.generate import rooms_world, with_lidar

    w = world_from_dict(with_lidar(rooms_world(2, 2, seed=0)), source="rooms-2x2-lidar")
    ctx = make_context(w, Config())
    rooms = np.array([[1.3, 1.48], [2.5, 1.48], [2.5, 3.38]])  # three rooms, the same place in each (the layout's)
    cov = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])
    for th in (-2.5, 0.0, 1.6):
        b = GaussianMixtureBelief.uniform(np.column_stack([rooms, np.full(3, th)]), cov)
        assert views_tell_apart(b, ctx.graph, w, ctx.sensor, ctx.cfg.neighbourhood_radius, ctx.grid, ctx.lidar), th


@pytest.mark.parametrize("truth", [(2.2, 1.5, -2.62), (1.2, 2.0, -1.9), (2.6, 0.8, 3.0)])
def test_a_belief_that_pruned_the_truth_takes_it_back_from_the_look_alike_places(truth):
    """The belief holds only the mirror room's pose, which sees no box where the truth sees one;
    the look-alike places still track the truth: the belief takes it back, and the answer is
    the truth, never the mirror."""
    from m3p import LocalizationAgent
    from m3p.belief import GaussianMixtureBelief
    from m3p.belief.lookalikes import LookAlikes
    from m3p.config import Config

    w = _lidar_rooms((5.0, 2.2))
    truth = np.array(truth)
    mirror = truth + [3.5, 0.0, 0.0]
    lidar, rng = LidarSensor(w), np.random.default_rng(5)
    agent = LocalizationAgent(w, "m3p", seed=0, config=Config())
    cmd = agent.step([], scan=lidar.sample(truth, rng=rng))
    while agent.phase == "initializing":
        assert cmd.v == 0.0
        cmd = agent.step([], (0.0, 0.0, 0.1), scan=lidar.sample(truth, rng=rng))
    cov = np.diag([0.02, 0.02, 0.02]) ** 2
    agent.lookalikes = LookAlikes(GaussianMixtureBelief.uniform(np.array([truth, mirror]), cov))
    agent.belief = GaussianMixtureBelief(mirror[None], cov[None], np.zeros(1), np.zeros(1), np.array([7]))
    for _ in range(30):  # the robot stands still
        agent.observe([], (0.0, 0.0, 0.1), scan=lidar.sample(truth, rng=rng))
        assert not (agent.localized and agent.estimate.x > 3.5)
    e = pose_residual(agent.belief.means, truth)
    assert (np.hypot(e[:, 0], e[:, 1]) < 0.05).any()
    assert agent.localized and abs(agent.estimate.x - truth[0]) < 0.05


def test_a_return_short_of_the_wall_a_pose_expects_counts_against_it_even_beside_a_wall():
    """A shelf 0.12 m deep along a wall, seen at a glancing angle: its returns land within the
    outlier distance of the wall, yet they stop short of where a map without the shelf puts the
    wall, which tells that map's pose from the pose in the map that holds it."""
    from m3p.belief.scan_update import ScanModel
    from m3p.config import ScanConfig

    room = {"name": "room", "bounds": [0, 0, 4, 3], "walls": [[0, 0, 4, 0], [4, 0, 4, 3], [4, 3, 0, 3], [0, 3, 0, 0]],
            "landmarks": [], "lidar": LIDAR}
    shelf = [[1.5, 0.0], [2.3, 0.0], [2.3, 0.12], [1.5, 0.12]]
    bare, shelved = world_from_dict(room), world_from_dict(room | {"obstacles": [shelf]})
    cfg = ScanConfig(max_beams=271)
    rng = np.random.default_rng(3)
    pose = np.array([0.5, 0.3, -0.2])  # the shelf's end and top from 1-2 m, along the wall
    r, a = ScanModel(shelved, cfg).beams(LidarSensor(shelved).sample(pose, rng=rng))
    cov = np.diag([0.01, 0.01, 0.01])[None] ** 2
    items = [ScanModel(w, cfg).update(pose[None], cov, np.zeros(1, dtype=np.int64), r[None], a, 1.0)[4][0]
             for w in (shelved, bare)]
    assert items[0] <= 1 and items[1] >= items[0] + 6, items


def test_the_global_initialization_keeps_the_truth_where_a_look_alike_fits_the_scan_better():
    """The office's walls are point-symmetric: a scan matches the truth and its mirror, and
    residuals (a corner's edge, a wall's grazing beam) can favour the mirror by several nats (at
    the first pose, by 6 nats, enough to drop the truth on weight alone); the truth stays among
    the first modes (so the places the certificate tests hold it), from that pose and others."""
    from m3p.belief.scan_init import scan_prior
    from m3p.belief.scan_update import ScanModel
    from m3p.config import Config

    w = load_world(Path(__file__).resolve().parents[1] / "docs" / "worlds" / "office-lidar.yaml")
    cfg = Config()
    sensor, model = LidarSensor(w), ScanModel(w, cfg.scan)
    rng = np.random.default_rng(29)
    poses = np.vstack([np.repeat([[1.392289, 1.953794, 1.038492]], 4, axis=0), w.sample_free(6, rng=rng, margin=0.15)])
    for truth in poses:
        b = scan_prior(model, w, *model.beams(sensor.sample(truth, rng=rng)), cfg.init.likelihood_temper,
                       cfg.tracker.delta_w)
        e = pose_residual(b.means, truth)
        assert ((np.hypot(e[:, 0], e[:, 1]) < 0.05) & (np.abs(e[:, 2]) < 0.05)).any(), truth


def test_a_scan_match_lands_within_half_a_centimetre_of_the_truth():
    """The likelihood field's distances are within half a cell of the walls', and a match settles
    up to that far off: a look-alike place's pose then sits off the truth by enough for beams
    that graze a corner to count against it, scan after scan, until its mirror is certified.
    From 200 free poses in each world, started ~2 cm and ~10 mrad off, the match lands at a
    median within 7 mm of the truth (with the 2 cm field: 8-10 mm)."""
    from m3p.belief.scan_update import ScanModel
    from m3p.config import ScanConfig

    for name in ("office-lidar", "maze-lidar", "rooms-4x4-lidar"):
        w = load_world(Path(__file__).resolve().parents[1] / "docs" / "worlds" / f"{name}.yaml")
        rng = np.random.default_rng(11)
        truth = w.sample_free(200, rng=rng, margin=0.25)
        start = truth + np.column_stack([rng.normal(0.0, 0.02, (200, 2)), rng.normal(0.0, 0.01, 200)])
        model, sensor = ScanModel(w, ScanConfig()), LidarSensor(w)
        scans = [model.beams(sensor.sample(p, rng=rng)) for p in truth]
        ranges, angles = np.array([r for r, _ in scans]), scans[0][1]
        cov = np.repeat(np.diag([0.05, 0.05, 0.05])[None] ** 2, 200, axis=0)
        e = pose_residual(model.update(start, cov, np.arange(200), ranges, angles, 1.0)[0], truth)
        assert np.median(np.hypot(e[:, 0], e[:, 1])) <= 0.007, name
