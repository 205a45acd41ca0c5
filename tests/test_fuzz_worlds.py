"""Fuzz: 1,200 generated malformed worlds. Each must be refused with a WorldError (the CLI turns
it into exit status 2 and one line) whose message names the file and is short; never another
exception, a hang or a crash. A sample also goes through the real CLI."""

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from m3p.errors import WorldError
from m3p.world import load_world

VALID = {
    "name": "fuzz",
    "bounds": [0.0, 0.0, 4.0, 3.0],
    "walls": [[0.0, 1.5, 1.5, 1.5], [2.5, 1.5, 4.0, 1.5]],
    "obstacles": [[[3.0, 0.3], [3.5, 0.3], [3.5, 0.8]]],
    "landmarks": [{"id": 1, "x": 0.5, "y": 1.505}, {"id": 2, "x": 1.0, "y": 1.505}, {"id": 1, "x": 3.0, "y": 1.505}],
    "robot": {"radius": 0.1},
    "sensor": {"max_range": 1.6, "half_fov_deg": 18.0},
    "motion": {"dt": 0.1, "max_speed": 0.5},
    "start_pose": [0.5, 0.5, 0.0],
}

BAD_VALUES = [None, "abc", [], {}, [1, 2], float("nan"), float("inf"), -1.0, 0.0, True, "1e400", [[1]]]


def _mutations(rng):
    """One malformed world per call: (text, suffix). Every mutation breaks a documented rule."""
    d = copy.deepcopy(VALID)
    kind = int(rng.integers(16))
    if kind == 0:  # a required key missing
        d.pop(["bounds", "landmarks"][int(rng.integers(2))])
    elif kind == 1:  # an unknown key, at the top or in a section
        where = [d, d["sensor"], d["motion"], d["robot"], d["landmarks"][0]][int(rng.integers(5))]
        where["x_" + "".join(rng.choice(list("abcdefgh"), 5))] = 1
    elif kind == 2:  # a wrong type or a non-finite number in a numeric field
        sec, key = [("sensor", "max_range"), ("sensor", "half_fov_deg"), ("motion", "dt"), ("motion", "max_speed"),
                    ("robot", "radius")][int(rng.integers(5))]
        d[sec][key] = [None, "abc", [], {}, float("nan"), float("inf"), -1.0, True][int(rng.integers(8))]
    elif kind == 3:  # bounds malformed or empty
        d["bounds"] = [[0, 0, 4], [4, 3, 0, 0], [0, 0, 0, 3], "0 0 4 3", [0, 0, float("nan"), 3]][int(rng.integers(5))]
    elif kind == 4:  # a zero-length wall
        x, y = float(rng.uniform(0.2, 3.8)), float(rng.uniform(0.2, 2.8))
        d["walls"].append([x, y, x, y])
    elif kind == 5:  # a wall with a bad shape or value
        d["walls"].append([[1, 2, 3], [1, 2, 3, "x"], [1, 2, 3, float("inf")], "wall"][int(rng.integers(4))])
    elif kind == 6:  # a self-intersecting polygon (bow tie)
        x, y = float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.2, 1.0))
        d["obstacles"].append([[x, y], [x + 0.4, y + 0.4], [x + 0.4, y], [x, y + 0.4]])
    elif kind == 7:  # a polygon with too few or malformed vertices
        d["obstacles"].append([[[1, 1], [2, 2]], [[1, 1], [2], [3, 3]], [[1, 1], [2, "a"], [3, 1]]][int(rng.integers(3))])
    elif kind == 8:  # a landmark outside the bounds
        d["landmarks"].append({"id": 5, "x": float(rng.uniform(4.5, 50)), "y": 1.0})
    elif kind == 9:  # two landmarks at one spot
        l = dict(d["landmarks"][int(rng.integers(3))])
        d["landmarks"].append(l)
    elif kind == 10:  # a landmark with a bad id or field
        d["landmarks"].append([{"id": "seven", "x": 1, "y": 1}, {"id": 1.5, "x": 1, "y": 1}, {"x": 1, "y": 1},
                               {"id": 3, "x": None, "y": 1}, "lm"][int(rng.integers(5))])
    elif kind == 11:  # a start pose off the map, in a wall's way or malformed
        d["start_pose"] = [[50, 50, 0], [1, 1], [1, 1, "a"], [3.2, 0.4, 0.0]][int(rng.integers(4))]
    elif kind == 12:  # YAML that tries to construct objects
        tag = ["!!python/object/apply:os.system ['echo hacked']", "!!python/name:os.system", "!!binary aGVsbG8="]
        return f"bounds: [0, 0, 4, 3]\nlandmarks: []\nname: {tag[int(rng.integers(3))]}\n", ".yaml"
    elif kind == 13:  # empty, whitespace, a bare scalar, or a list at the top
        return ["", "   \n", "42\n", "- 1\n- 2\n", "null\n"][int(rng.integers(5))], ".yaml"
    elif kind == 14:  # truncated or broken syntax
        text = yaml.safe_dump(d)
        cut = int(rng.integers(1, max(2, len(text) // 2)))
        return text[:cut] + ["\n{[", "\nbounds: [0, 0,\n", "\n\t- ]", "\n'open"][int(rng.integers(4))], ".yaml"
    else:  # a section of the wrong type
        d[["sensor", "motion", "robot", "walls", "landmarks"][int(rng.integers(5))]] = [
            "text", 3, [1, 2], {"a": 1}][int(rng.integers(4))]
    if rng.random() < 0.5:
        return json.dumps(d, allow_nan=True), ".json"
    return yaml.safe_dump(d, sort_keys=False), ".yaml"


def test_fuzz_1200_malformed_worlds_are_refused_with_a_short_message(tmp_path):
    rng = np.random.default_rng(20261213)
    accepted = []
    for k in range(1200):
        text, suffix = _mutations(rng)
        p = tmp_path / f"w{k}{suffix}"
        p.write_text(text)
        try:
            load_world(p)
        except WorldError as e:
            msg = str(e)
            assert str(p) in msg, msg
            assert len(msg) < 400 and "\n" not in msg, msg
        else:
            accepted.append(text)
    # a mutation that happens to be legal (e.g. a list section that parses) would show here
    assert not accepted, accepted[:3]


def test_huge_and_binary_files_are_refused(tmp_path):
    big = tmp_path / "big.yaml"
    line = "  - {id: 1, x: 0.5, y: 0.5}\n"
    big.write_text("bounds: [0, 0, 4, 3]\nlandmarks:\n" + line * (21 * 1024 * 1024 // len(line)))
    with pytest.raises(WorldError, match="big.yaml"):
        load_world(big)
    binf = tmp_path / "bin.yaml"
    binf.write_bytes(b"\xff\xfe\x00garbage\x80\x81")
    with pytest.raises(WorldError, match="bin.yaml"):
        load_world(binf)


def test_a_sample_of_fuzzed_worlds_exits_2_through_the_cli(tmp_path):
    rng = np.random.default_rng(7)
    for k in range(12):
        text, suffix = _mutations(rng)
        p = tmp_path / f"c{k}{suffix}"
        p.write_text(text)
        r = subprocess.run([sys.executable, "-m", "m3p.cli", "run", str(p), "--json"], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2, (text[:200], r.stderr[-300:])
        assert "Traceback" not in r.stderr
        assert str(p) in r.stderr.strip().splitlines()[-1]
