"""The on-disk cache is an optimisation, never trusted: corrupt, truncated or mismatched files
are rebuilt, and nothing is unpickled."""

import numpy as np

from m3p.cache import cache_dir, cache_key, load_or_build


def test_corrupt_truncated_and_foreign_cache_files_are_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("M3P_CACHE_DIR", str(tmp_path))
    calls = []

    def build():
        calls.append(1)
        return {"a": np.arange(5.0)}

    key = cache_key("t", 1)
    assert np.array_equal(load_or_build("unit", key, build)["a"], np.arange(5.0))
    path = cache_dir() / f"unit-{key}.npz"
    assert path.exists() and len(calls) == 1
    assert np.array_equal(load_or_build("unit", key, build)["a"], np.arange(5.0)) and len(calls) == 1
    for bad in (b"garbage", path.read_bytes()[:40], b""):
        path.write_bytes(bad)
        assert np.array_equal(load_or_build("unit", key, build)["a"], np.arange(5.0))
    assert len(calls) == 4
    # a valid file stored under another key (another world, other parameters) is not trusted
    other = cache_key("t", 2)
    (cache_dir() / f"unit-{other}.npz").write_bytes(path.read_bytes())
    load_or_build("unit", other, build)
    assert len(calls) == 5
    # an object array would need pickle: refused, rebuilt
    with open(path, "wb") as fh:
        np.savez(fh, __key__=np.array(key), a=np.array([{"x": 1}], dtype=object))
    assert np.array_equal(load_or_build("unit", key, build)["a"], np.arange(5.0))
    assert len(calls) == 6


def test_a_corrupt_visibility_cache_does_not_change_what_is_seen(maze, tmp_path, monkeypatch):
    from m3p.models import LandmarkSensor

    monkeypatch.setenv("M3P_CACHE_DIR", str(tmp_path))
    poses = maze.sample_free(500, rng=np.random.default_rng(1))
    ref = LandmarkSensor(maze).visible(poses)
    files = list(cache_dir().glob("visibility-*.npz"))
    assert files
    for f in files:
        f.write_bytes(b"not an npz")
    again = LandmarkSensor(maze).visible(poses)
    for a, b in zip(ref, again):
        assert np.array_equal(a, b)
