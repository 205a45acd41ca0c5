"""Your own building: ROS map_server maps and markers with a facing (issue 12, sections 1-2)."""

import math
import subprocess
import sys

import numpy as np
import pytest
import yaml
from PIL import Image

from m3p.errors import WorldError
from m3p.world import load_world
from m3p.world.generate import rooms_world, write_map_world
from m3p.world.loader import world_from_dict
from m3p.world.occupancy import OccupancyGrid


def _write_map(tmp_path, pixels, **meta):
    """A map_server map from grey levels (first row the top) and YAML fields."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8), mode="L").save(tmp_path / "m.pgm")
    d = {"image": "m.pgm", "resolution": 0.1, "origin": [1.0, -2.0, 0.0], "negate": 0,
         "occupied_thresh": 0.65, "free_thresh": 0.25, **meta}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(d))
    o = d["origin"]
    lm = {"id": 1, "x": o[0] + 0.01, "y": o[1] + 0.01}  # a marker in the first cell, inside any map here
    (tmp_path / "w.yaml").write_text(yaml.safe_dump({"map": "m.yaml", "landmarks": [lm]}))
    return tmp_path / "w.yaml"


def test_cells_read_as_map_server_reads_them_unknown_counting_as_occupied(tmp_path):
    # top row: occupied (0), unknown (205, as map_saver writes it with free_thresh 0.196),
    # free (254); bottom row free, free, occupied
    w = load_world(_write_map(tmp_path, [[0, 205, 254], [254, 254, 0]], free_thresh=0.196))
    occ = w.occupancy.occupied  # row 0 is the lowest y: the image's bottom row
    assert occ.tolist() == [[False, False, True], [True, True, False]]
    assert np.allclose(w.bounds, [1.0, -2.0, 1.3, -1.8])  # bounds default to the map's extent
    neg = load_world(_write_map(tmp_path, [[0, 205, 254], [254, 254, 0]], negate=1, free_thresh=0.196))
    assert neg.occupancy.occupied.tolist() == [[True, True, False], [False, True, True]]


def test_clearance_is_the_distance_to_the_nearest_occupied_cell(tmp_path):
    rng = np.random.default_rng(3)
    px = np.where(rng.random((30, 40)) < 0.08, 0, 254)
    w = load_world(_write_map(tmp_path, px, resolution=0.05, origin=[-1.0, 0.5, 0.0]))
    g = w.occupancy
    pts = np.column_stack([rng.uniform(w.bounds[0], w.bounds[2], 400), rng.uniform(w.bounds[1], w.bounds[3], 400)])
    rows, cols = np.nonzero(g.occupied)
    lo = np.column_stack([cols, rows]) * g.resolution + [-1.0, 0.5]  # each occupied square's corner
    gap = np.maximum(np.maximum(lo[None] - pts[:, None], 0.0), pts[:, None] - (lo[None] + g.resolution))
    exact = np.hypot(gap[..., 0], gap[..., 1]).min(axis=1)
    b = w.bounds  # the map's edge counts as occupied beyond it
    exact = np.minimum(exact, np.min([pts[:, 0] - b[0], b[2] - pts[:, 0], pts[:, 1] - b[1], b[3] - pts[:, 1]], axis=0))
    got = w.clearance(pts)
    inside = exact > 0
    assert np.allclose(got[inside], exact[inside], atol=1e-9)
    assert (got[~inside] < 0).all()


def test_a_rotated_map_puts_its_cells_where_its_origin_says():
    occ = np.zeros((4, 6), dtype=bool)
    occ[0, 0] = True  # the cell at the origin corner
    g = OccupancyGrid(occ, 0.5, (2.0, 1.0, math.pi / 2))
    inside_cell = np.array([[2.0 - 0.25, 1.0 + 0.25]])  # a quarter turn: +x of the grid is +y of the map
    assert g.signed_distance(inside_cell)[0] < 0
    assert np.allclose(g.to_world(g.to_cells(np.array([[0.3, 4.0]]))), [[0.3, 4.0]])


def test_occupied_cells_block_sight_and_motion(tmp_path):
    px = np.full((20, 20), 254)
    px[:, 10] = 0  # a wall down the middle (x in [2.0, 2.1])
    w = load_world(_write_map(tmp_path, px))
    from m3p.models.sensor import LandmarkSensor

    w2 = world_from_dict({"landmarks": [{"id": 1, "x": 2.5, "y": -1.0}], "map": "m.yaml"},
                         source=str(tmp_path / "w.yaml"), base_dir=tmp_path)
    s = LandmarkSensor(w2)
    assert len(s.observe([2.9, -1.0, math.pi]).ids) == 1  # same side: seen
    assert len(s.observe([1.5, -1.0, 0.0]).ids) == 0  # behind the wall: hidden
    assert w.in_collision(np.array([[2.05, -1.0]]))[0]
    assert not w.in_collision(np.array([[1.5, -1.0]]))[0]


def test_a_marker_with_a_facing_is_seen_only_from_in_front():
    d = {"bounds": [0, 0, 4, 4], "landmarks": [{"id": 1, "x": 2.0, "y": 2.0, "yaw": 0.0}],
         "sensor": {"max_incidence_deg": 60}}
    from m3p.models.sensor import LandmarkSensor

    s = LandmarkSensor(world_from_dict(d))
    assert len(s.observe([3.0, 2.0, math.pi]).ids) == 1  # head on
    assert len(s.observe([2.0 + math.cos(0.9), 2.0 + math.sin(0.9), 0.9 + math.pi]).ids) == 1  # 52 degrees off
    assert len(s.observe([2.0 + math.cos(1.2), 2.0 + math.sin(1.2), 1.2 + math.pi]).ids) == 0  # 69 degrees off
    assert len(s.observe([1.0, 2.0, 0.0]).ids) == 0  # from behind
    d["landmarks"][0].pop("yaw")  # without a facing: seen from every side, as before
    assert len(LandmarkSensor(world_from_dict(d)).observe([1.0, 2.0, 0.0]).ids) == 1


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "m3p.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.mark.parametrize("mutate, field", [
    (lambda d, p: d.update(image="nope.pgm"), "image"),
    (lambda d, p: d.update(resolution=-0.05), "resolution"),
    (lambda d, p: d.update(origin=[0, 0]), "origin"),
    (lambda d, p: d.update(mode="fancy"), "mode"),
    (lambda d, p: (p / "m.pgm").write_text("this is not an image\n"), "image"),
])
def test_a_bad_map_is_one_line_naming_the_file_and_field(tmp_path, mutate, field):
    world = _write_map(tmp_path, np.full((5, 5), 254))
    meta = yaml.safe_load((tmp_path / "m.yaml").read_text())
    mutate(meta, tmp_path)
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(meta))
    r = _cli("show", str(world), "--out", str(tmp_path / "x.png"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "m.yaml" in lines[0] and field in lines[0], lines
    with pytest.raises(WorldError):
        load_world(world)


def test_a_generated_building_map_loads_with_its_facing_markers(tmp_path):
    d = rooms_world(2, 3, seed=0, wall=0.1)
    paths = write_map_world(d, tmp_path / "b.yaml", resolution=0.05, thickness=0.1)
    assert [p.name for p in paths] == ["b_map.pgm", "b_map.yaml", "b.yaml"]
    w = load_world(tmp_path / "b.yaml")
    assert w.occupancy.shape == (round(d["bounds"][3] / 0.05), round(d["bounds"][2] / 0.05))
    assert np.isfinite(w.landmark_yaw).all() and len(w.walls) == 0 and len(w.map_walls) > 0
    assert not w.in_collision(np.array(d["start_pose"])[None])[0]


def test_a_kidnapped_robot_localizes_correctly_in_a_map_server_building(tmp_path):
    """A localized robot kidnapped (2x3 look-alike rooms, map at 5 cm, facing markers) localizes
    correctly again; three seeds, each kidnapped 10 s after its first localization (the same
    seed's episode without the kidnapping says when: one seed fixes the episode)."""
    from m3p.config import Config
    from m3p.sim import EpisodeOptions, run_episode

    write_map_world(rooms_world(2, 3, seed=0, wall=0.1), tmp_path / "b.yaml", resolution=0.05, thickness=0.1)
    w = load_world(tmp_path / "b.yaml")
    for seed in (0, 1, 2):
        first = run_episode(w, Config(max_time=200.0), seed=seed).summary
        assert first["localized"] and first["correct"], first
        to = w.sample_free(1, rng=np.random.default_rng(1000 + seed), margin=0.05)[0]
        ep = run_episode(w, Config(max_time=first["time_to_localize_s"] + 400.0), seed=seed,
                         options=EpisodeOptions(kidnap_at=first["time_to_localize_s"] + 10.0,
                                                kidnap_to=tuple(map(float, to))))
        s = ep.summary
        # localized (the runner requires it after the kidnapping) correctly, from a new
        # initialization: the detector's alarm came with the kidnapping, or just before it
        # (a false alarm on an errand)
        assert s["localized"] and s["correct"] and s["reinits"] >= 1, s
        assert s["kidnap_detected"] or s["false_alarms"] == 1, s
