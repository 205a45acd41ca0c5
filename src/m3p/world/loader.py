"""The one loader of world files (YAML or JSON, safe loading only), validated on load.

Every problem raises WorldError whose message names the file, the field and what was wrong:
``maze.yaml: landmarks[3].x must be a finite number, got 'a'``.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from ..config import LidarConfig, MotionConfig, SensorConfig
from ..errors import ConfigError, WorldError
from ..geometry import polygon_edges, segments_intersect_proper
from .files import read_text_file
from .occupancy import load_map
from .world import World

TOP_KEYS = {"name", "map", "bounds", "walls", "obstacles", "landmarks", "robot", "sensor", "motion", "start_pose",
            "lidar"}
SENSOR_KEYS = {  # file key -> (config field, degrees?)
    "max_range": ("max_range", False),
    "half_fov_deg": ("half_fov", True),
    "range_std": ("range_std", False),
    "range_std_growth": ("range_std_growth", False),
    "bearing_std_deg": ("bearing_std", True),
    "bearing_std_growth_deg": ("bearing_std_growth", True),
    "max_incidence_deg": ("max_incidence", True),
}
LIDAR_KEYS = {k: (k, False) for k in ("angle_min", "angle_max", "beams", "range_min", "range_max", "range_std")}
MOTION_KEYS = {k: (k, False) for k in (
    "dt", "max_speed", "max_turn_rate", "speed_std", "speed_std_growth", "turn_rate_std", "turn_rate_std_growth")}
BUILTIN = {"maze": "maze.yaml", "four-rooms": "four_rooms.yaml", "office": "office.yaml",
           "lidar-rooms": "lidar_rooms.yaml"}


def builtin_worlds() -> dict:
    """Names of the built-in worlds -> one-line descriptions."""
    out = {}
    for name in BUILTIN:
        w = load_world(name)
        out[name] = (f"{len(w.landmark_ids)} landmarks ({len(np.unique(w.landmark_ids))} ids, "
                     f"{len(w.unique_ids)} unique), {len(w.walls)} walls, bounds {list(map(float, w.bounds))}"
                     + (f", {len(w.obstacles)} obstacles, a lidar" if w.lidar is not None else ""))
    return out


def load_world(spec: str | Path) -> World:
    """Load a built-in world by name or a world file by path."""
    spec = str(spec)
    data = world_source(spec)
    if spec in BUILTIN:
        return world_from_dict(data, source=spec, default_name=spec)
    path = Path(spec)
    return world_from_dict(data, source=str(path), default_name=path.stem, base_dir=path.parent)


def world_source(spec: str | Path) -> dict:
    """The mapping a built-in world's or a world file's text holds (not yet checked)."""
    spec = str(spec)
    if spec in BUILTIN:
        return _parse(resources.files("m3p.world").joinpath("data", BUILTIN[spec]).read_text(), spec)
    path = Path(spec)
    label = str(path)
    if not path.exists():
        raise WorldError(f"{label}: no such file, and not a built-in world (built-ins: {', '.join(BUILTIN)})")
    return _parse(read_text_file(path, label), label)


def _parse(text: str, label: str):
    if not text.strip():
        raise WorldError(f"{label}: file is empty")
    try:
        data = yaml.safe_load(text)  # JSON is YAML; safe_load refuses tags that build objects
    except yaml.YAMLError as e:
        where = ""
        mark = getattr(e, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(e, "problem", None) or type(e).__name__
        raise WorldError(f"{label}: not valid YAML/JSON{where}: {problem}") from None
    except (RecursionError, ValueError, TypeError) as e:
        raise WorldError(f"{label}: not valid YAML/JSON: {type(e).__name__}") from None
    if not isinstance(data, dict):
        raise WorldError(f"{label}: top level must be a mapping, got {type(data).__name__}")
    return data


def _num(label, field, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WorldError(f"{label}: {field} must be a finite number, got {_short(v)}")
    if not math.isfinite(v):
        raise WorldError(f"{label}: {field} must be a finite number, got {v}")
    return float(v)


def _short(v):
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _numlist(label, field, v, n=None):
    if not isinstance(v, (list, tuple)):
        raise WorldError(f"{label}: {field} must be a list of numbers, got {_short(v)}")
    if n is not None and len(v) != n:
        raise WorldError(f"{label}: {field} must have {n} numbers, got {len(v)}")
    return [_num(label, f"{field}[{i}]", x) for i, x in enumerate(v)]


def _mapping(label, field, v, allowed):
    if not isinstance(v, dict):
        raise WorldError(f"{label}: {field} must be a mapping, got {_short(v)}")
    for k in v:
        if k not in allowed:
            raise WorldError(f"{label}: {field}.{k} is not a known key (known: {', '.join(sorted(allowed))})")
    return v


def _section(label, name, data, keys, cls):
    if data is None:
        return cls()
    _mapping(label, name, data, keys)
    kw = {}
    for k, v in data.items():
        fname, deg = keys[k]
        x = _num(label, f"{name}.{k}", v)
        kw[fname] = math.radians(x) if deg else x
        if type(getattr(cls, fname, None)) is int and x.is_integer():  # a count (lidar.beams)
            kw[fname] = int(x)
    try:
        return cls(**kw)
    except ConfigError as e:
        msg = str(e)
        for k, (fname, deg) in keys.items():  # speak of the file's key, not the internal one
            if msg.startswith(f"{name}.{fname} ") and deg:
                msg = f"{name}.{k} must be in its legal range (got {data[k]!r} degrees): " + msg
        raise WorldError(f"{label}: {msg}") from None


def world_from_dict(data: dict, source: str = "<memory>", default_name: str = "world",
                    base_dir: Path | None = None) -> World:
    """Validate a parsed world mapping and build the World. ``base_dir``: where a ``map:``
    path is relative to (the world file's folder)."""
    label = source
    if not isinstance(data, dict):
        raise WorldError(f"{label}: top level must be a mapping, got {type(data).__name__}")
    for k in data:
        if k not in TOP_KEYS:
            raise WorldError(f"{label}: {k!s} is not a known key (known: {', '.join(sorted(TOP_KEYS))})")
    occupancy = _occupancy(label, data.get("map"), base_dir)
    for k in ("bounds", "landmarks"):
        if k not in data and not (k == "bounds" and occupancy is not None) and not (k == "landmarks" and "lidar" in data):
            raise WorldError(f"{label}: {k} is required")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or len(name) > 200:
        raise WorldError(f"{label}: name must be a non-empty string, got {_short(name)}")

    b = _numlist(label, "bounds", data["bounds"], 4) if "bounds" in data else [float(v) for v in occupancy.extent()]
    if not (b[0] < b[2] and b[1] < b[3]):
        raise WorldError(f"{label}: bounds must be [xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax, got {b}")
    bounds = np.array(b)

    def inside(x, y):
        return b[0] <= x <= b[2] and b[1] <= y <= b[3]

    walls_in = data.get("walls") or []
    if not isinstance(walls_in, list):
        raise WorldError(f"{label}: walls must be a list of [x1, y1, x2, y2], got {_short(walls_in)}")
    walls = []
    for i, w in enumerate(walls_in):
        s = _numlist(label, f"walls[{i}]", w, 4)
        if math.hypot(s[2] - s[0], s[3] - s[1]) < 1e-9:
            raise WorldError(f"{label}: walls[{i}] has zero length")
        walls.append(s)
    walls = np.array(walls, dtype=float).reshape(-1, 4)

    obs_in = data.get("obstacles") or []
    if not isinstance(obs_in, list):
        raise WorldError(f"{label}: obstacles must be a list of polygons, got {_short(obs_in)}")
    obstacles = []
    for i, poly in enumerate(obs_in):
        if not isinstance(poly, list) or len(poly) < 3:
            raise WorldError(f"{label}: obstacles[{i}] must be a list of at least 3 [x, y] points")
        pts = np.array([_numlist(label, f"obstacles[{i}][{j}]", p, 2) for j, p in enumerate(poly)])
        area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
        if abs(area) < 1e-12:
            raise WorldError(f"{label}: obstacles[{i}] has zero area")
        if segments_intersect_proper(polygon_edges(pts)):
            raise WorldError(f"{label}: obstacles[{i}] is self-intersecting")
        obstacles.append(pts)

    lms = data.get("landmarks", [])
    if not isinstance(lms, list):
        raise WorldError(f"{label}: landmarks must be a list of {{id, x, y}}, got {_short(lms)}")
    ids, xy, yaw = [], [], []
    for i, lm in enumerate(lms):
        _mapping(label, f"landmarks[{i}]", lm, {"id", "x", "y", "yaw"})
        for k in ("id", "x", "y"):
            if k not in lm:
                raise WorldError(f"{label}: landmarks[{i}].{k} is required")
        lid = lm["id"]
        if isinstance(lid, bool) or not isinstance(lid, int) or lid < 0 or lid > 2**31 - 1:
            raise WorldError(f"{label}: landmarks[{i}].id must be an integer >= 0, got {_short(lid)}")
        x = _num(label, f"landmarks[{i}].x", lm["x"])
        y = _num(label, f"landmarks[{i}].y", lm["y"])
        if not inside(x, y):
            raise WorldError(f"{label}: landmarks[{i}] at ({x}, {y}) is outside the bounds {b}")
        ids.append(lid)
        xy.append((x, y))
        yaw.append(_num(label, f"landmarks[{i}].yaw", lm["yaw"]) if lm.get("yaw") is not None else math.nan)
    ids = np.array(ids, dtype=np.int64)
    xy = np.array(xy, dtype=float).reshape(-1, 2)
    if len(xy) > 1:
        key = np.round(xy / 1e-6).astype(np.int64)
        _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
        if (counts > 1).any():
            dup = int(first[np.argmax(counts > 1)])
            raise WorldError(f"{label}: landmarks[{dup}] shares its position with another landmark")

    robot = data.get("robot") or {}
    _mapping(label, "robot", robot, {"radius"})
    radius = _num(label, "robot.radius", robot.get("radius", 0.08))
    if radius <= 0:
        raise WorldError(f"{label}: robot.radius must be > 0, got {radius}")

    sensor = _section(label, "sensor", data.get("sensor"), SENSOR_KEYS, SensorConfig)
    motion = _section(label, "motion", data.get("motion"), MOTION_KEYS, MotionConfig)
    lidar = _section(label, "lidar", data["lidar"], LIDAR_KEYS, LidarConfig) if data.get("lidar") is not None else None

    world = World(bounds=bounds, walls=walls, obstacles=tuple(obstacles), landmark_ids=ids,
                  landmark_xy=xy, robot_radius=radius, sensor=sensor, motion=motion,
                  name=name, source=source, occupancy=occupancy,
                  landmark_yaw=np.array(yaw, dtype=float), lidar=lidar)
    if data.get("start_pose") is not None:
        sp = np.array(_numlist(label, "start_pose", data["start_pose"], 3))
        check_pose(world, sp, f"{label}: start_pose")
        object.__setattr__(world, "start_pose", sp)
    return world


def _occupancy(label, spec, base_dir):
    """The world file's ``map:`` (a map_server YAML path, relative to the world file)."""
    if spec is None:
        return None
    if not isinstance(spec, str) or not spec:
        raise WorldError(f"{label}: map must be the path of a map_server YAML file, got {_short(spec)}")
    path = Path(spec)
    if not path.is_absolute():
        if base_dir is None:
            raise WorldError(f"{label}: map {spec!r} is relative, but this world has no folder to resolve it in")
        path = Path(base_dir) / path
    if not path.exists():
        raise WorldError(f"{label}: map {path} does not exist")
    return load_map(path, f"{label}: map")


def check_pose(world: World, pose, what: str):
    """Raise WorldError if a pose is outside the bounds or in collision."""
    b = world.bounds
    x, y = float(pose[0]), float(pose[1])
    if not all(math.isfinite(float(v)) for v in pose):
        raise WorldError(f"{what} must be finite, got {list(map(float, pose))}")
    if not (b[0] <= x <= b[2] and b[1] <= y <= b[3]):
        raise WorldError(f"{what} ({x}, {y}) is outside the bounds {list(map(float, b))}")
    if world.in_collision(np.array([[x, y]]))[0]:
        raise WorldError(f"{what} ({x}, {y}) is in collision (robot radius {world.robot_radius} m)")
