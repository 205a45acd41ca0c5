"""World generators: the `office` built-in and `m3p world rooms` (issue 3).

Both produce plain world dictionaries in the documented format (validated by the loader like any
file). Markers sit 5 mm off the wall face they are mounted on, so each is seen from its own side.
``write_map_world`` turns a generated world into a ROS map_server map (PGM + YAML) and a world
file that names it, with facing markers on the walls' faces (``m3p world rooms --map``).
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import yaml

from ..geometry import point_segment_distance

E = 0.005  # m, marker offset from its wall face
DOOR = 0.4  # m


def _room(x0, y0, w, h, flip: bool, ids, off: float = E, door: float = DOOR):
    """Walls and markers of one room [x0, x0+w] x [y0, y0+h] with its door in the bottom wall
    (flip: in the top wall, the room rotated by a half turn, so every room looks the same from
    its door). Markers sit ``off`` from their wall's line and carry the yaw their face points
    to. Returns (walls, landmarks)."""
    cx, cy = x0 + w / 2, y0 + h / 2

    def place(px, py):  # room-local (door at the bottom) -> world
        if flip:
            px, py = 2 * cx - px, 2 * cy - py
        return round(px, 6), round(py, 6)

    d0, d1 = x0 + w / 2 - door / 2, x0 + w / 2 + door / 2
    segs = [((x0, y0), (d0, y0)), ((d1, y0), (x0 + w, y0)), ((x0, y0 + h), (x0 + w, y0 + h)),
            ((x0, y0), (x0, y0 + h)), ((x0 + w, y0), (x0 + w, y0 + h))]
    walls = [[*place(*a), *place(*b)] for a, b in segs]
    up, down, right, left = np.pi / 2, -np.pi / 2, 0.0, np.pi
    local = [  # inside: back wall, side walls, beside the door
        (ids[0], x0 + 0.25 * w, y0 + h - off, down), (ids[1], x0 + 0.5 * w, y0 + h - off, down),
        (ids[2], x0 + 0.75 * w, y0 + h - off, down),
        (ids[3], x0 + off, y0 + 0.35 * h, right), (ids[4], x0 + off, y0 + 0.75 * h, right),
        (ids[5], x0 + w - off, y0 + 0.5 * h, left),
        (ids[6], x0 + 0.15 * w, y0 + off, up), (ids[7], x0 + 0.85 * w, y0 + off, up),
        # outside, on the corridor face beside the door
        (ids[8], x0 + 0.2 * w, y0 - off, down), (ids[9], x0 + 0.8 * w, y0 - off, down),
    ]
    lms = [{"id": int(i), "x": place(x, y)[0], "y": place(x, y)[1],
            "yaw": round(float(np.arctan2(np.sin(a + np.pi * flip), np.cos(a + np.pi * flip))), 6)}
           for i, x, y, a in local]
    return walls, lms


def office_world(n_offices: int = 6) -> dict:
    """A long corridor with n identical offices on each side (the upper row is the lower row
    turned by a half turn), a repeating pattern of corridor markers, and the two ends told apart
    by unique markers on the end walls."""
    w, h, c = 1.2, 1.4, 0.8
    L = n_offices * w
    walls, lms = [], []
    ids = list(range(1, 11))
    for k in range(n_offices):
        for ww, ll in (_room(k * w, 0.0, w, h, flip=True, ids=ids),  # below, door at its top
                       _room(k * w, h + c, w, h, flip=False, ids=ids)):  # above, door at its bottom
            walls += ww
            lms += ll
    walls += [[0, 0, L, 0], [L, 0, L, 2 * h + c], [L, 2 * h + c, 0, 2 * h + c], [0, 2 * h + c, 0, 0]]
    # corridor end walls are the outer walls at x = 0 and x = L between y = h and h + c
    for k in range(n_offices):  # repeating corridor pattern between the doors, period two offices
        pid = 20 + (k % 2)
        lms.append({"id": pid, "x": round(k * w + 0.5 * w, 6), "y": round(h + E, 6)})
        lms.append({"id": pid, "x": round((n_offices - 1 - k) * w + 0.5 * w, 6), "y": round(h + c - E, 6)})
    lms += [{"id": 90, "x": E, "y": round(h + 0.3 * c, 6)}, {"id": 91, "x": E, "y": round(h + 0.7 * c, 6)},
            {"id": 92, "x": round(L - E, 6), "y": round(h + 0.5 * c, 6)}]
    return {"name": "office", "bounds": [0.0, 0.0, round(L, 6), round(2 * h + c, 6)], "walls": walls,
            "landmarks": _dedupe(_thin(lms)), "robot": {"radius": 0.1},
            "start_pose": [round(0.5 * w, 6), round(h + c + 0.5 * h, 6), round(np.pi / 2, 6)]}


def rooms_world(rows: int, cols: int, seed: int = 0, n_unique: int | None = None, scale: float = 1.0,
                wall: float = 0.0) -> dict:
    """rows x cols identical rooms. Each row of rooms opens (doors in the bottom walls) onto a
    corridor beneath it; a corridor up the left side joins the row corridors. Repeated markers
    inside the rooms and beside the doors; a few unique markers (ids 100, 101, ...) at seeded
    random places on the corridor walls. ``scale`` multiplies every length (rooms of 1.2 m at
    1); ``wall`` (m) is the walls' thickness the markers are mounted on (0: thin walls)."""
    rng = np.random.default_rng(seed)
    w, h, c, v = 1.2 * scale, 1.2 * scale, 0.7 * scale, 0.7 * scale
    off = E + wall / 2
    W, H = v + cols * w, rows * (h + c)
    walls, lms = [], []
    ids = list(range(1, 11))
    for r in range(rows):
        for k in range(cols):
            ww, ll = _room(v + k * w, r * (h + c) + c, w, h, flip=False, ids=ids, off=off, door=DOOR * scale)
            walls += ww
            lms += ll
    walls += [[0, 0, W, 0], [W, 0, W, H], [W, H, 0, H], [0, H, 0, 0]]
    up, right = round(np.pi / 2, 6), 0.0
    for r in range(rows):  # the same marker on each corridor's far wall below every door
        for k in range(cols):
            lms.append({"id": 20, "x": round(v + k * w + 0.5 * w, 6), "y": round(r * (h + c) + off, 6), "yaw": up})
    n_unique = max(2, (rows * cols) // 4) if n_unique is None else n_unique
    for u in range(n_unique):
        if rng.random() < 0.3:  # on the left corridor's outer wall
            lms.append({"id": 100 + u, "x": round(off, 6), "y": round(float(rng.uniform(0.2, H - 0.2)), 6),
                        "yaw": right})
        else:  # on a row corridor's far wall, between doors
            r, k = int(rng.integers(rows)), int(rng.integers(cols))
            x = v + k * w + float(rng.choice([0.2, 0.8])) * w
            lms.append({"id": 100 + u, "x": round(x, 6), "y": round(r * (h + c) + off, 6), "yaw": up})
    if wall == 0.0:
        lms = _thin(lms)
    return {"name": f"rooms-{rows}x{cols}-s{seed}", "bounds": [0.0, 0.0, round(W, 6), round(H, 6)],
            "walls": walls, "landmarks": _dedupe(lms), "robot": {"radius": 0.1},
            "start_pose": [round(v + 0.5 * w, 6), round(c + 0.5 * h, 6), round(np.pi / 2, 6)]}


LIDAR = {"angle_min": -2.356, "angle_max": 2.356, "beams": 271, "range_min": 0.05, "range_max": 8.0, "range_std": 0.02}
POST = 0.3  # m: the side of the post in front of each unique marker in a lidar world (2 of 60 beams at 2 m, 4 at 1 m)


def with_lidar(d: dict, scale: float = 1.0, post: float | None = None) -> dict:
    """``d`` (a world's dict) for a robot with a 270-degree lidar and no marker detector: a
    square post of side ``post`` m (default POST x ``scale``) stands in front of each marker
    whose id is unique in the world, and the markers go, so that the laser tells look-alike
    places apart where the unique markers did (their walls alone repeat)."""
    posts = []
    side = POST * scale if post is None else float(post)
    walls = np.asarray(d["walls"], dtype=float).reshape(-1, 4)
    counts = collections.Counter(lm["id"] for lm in d["landmarks"])
    for lm in d["landmarks"]:
        if counts[lm["id"]] > 1 or len(walls) == 0:
            continue
        p = np.array([lm["x"], lm["y"]], dtype=float)
        a, b = _nearest_wall(walls, p)
        t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        out = (p - (a + t * (b - a))) / max(float(np.hypot(*(p - (a + t * (b - a))))), 1e-12)  # off its wall's face
        cx, cy = (float(v) for v in p + out * (0.5 * side + E))
        h = 0.5 * side
        posts.append([[round(cx + a * h, 6), round(cy + b * h, 6)] for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return {**d, "name": d.get("name", "world") + "-lidar", "obstacles": d.get("obstacles", []) + posts,
            "landmarks": [], "lidar": dict(LIDAR)}


def _nearest_wall(walls, p):
    """The ends (a, b) of the wall segment nearest the point p."""
    k = int(np.argmin(point_segment_distance(p[None], walls)[0]))
    return walls[k, :2], walls[k, 2:]


def map_image(walls, bounds, resolution: float, thickness: float) -> np.ndarray:
    """A map_server image (uint8, first row the top) of thick walls: 0 occupied, 254 free."""
    b = np.asarray(bounds, dtype=float)
    W = int(round((b[2] - b[0]) / resolution))
    H = int(round((b[3] - b[1]) / resolution))
    xs = b[0] + (np.arange(W) + 0.5) * resolution
    ys = b[1] + (np.arange(H) + 0.5) * resolution
    occ = np.zeros((H, W), dtype=bool)  # row 0 = lowest y here
    half = thickness / 2
    for x1, y1, x2, y2 in np.asarray(walls, dtype=float):
        c0, c1 = np.searchsorted(xs, min(x1, x2) - half - resolution), np.searchsorted(xs, max(x1, x2) + half + resolution)
        r0, r1 = np.searchsorted(ys, min(y1, y2) - half - resolution), np.searchsorted(ys, max(y1, y2) + half + resolution)
        gx, gy = np.meshgrid(xs[c0:c1], ys[r0:r1])
        d = point_segment_distance(np.column_stack([gx.ravel(), gy.ravel()]), np.array([[x1, y1, x2, y2]]))[:, 0]
        occ[r0:r1, c0:c1] |= (d <= half).reshape(gx.shape)
    return np.where(occ[::-1], 0, 254).astype(np.uint8)


def write_map_world(d: dict, path: Path, resolution: float = 0.05, thickness: float = 0.1) -> list:
    """Write ``d``'s walls as a map_server map beside ``path`` (NAME_map.pgm, NAME_map.yaml)
    and the world file at ``path`` naming it (``map:``; bounds from the map). Returns the
    paths written."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stem = path.stem + "_map"
    img = map_image(d["walls"], d["bounds"], resolution, thickness)
    Image.fromarray(img, mode="L").save(path.parent / f"{stem}.pgm")
    meta = {"image": f"{stem}.pgm", "resolution": resolution, "origin": [float(d["bounds"][0]), float(d["bounds"][1]), 0.0],
            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.25, "mode": "trinary"}
    (path.parent / f"{stem}.yaml").write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
    world = {k: v for k, v in d.items() if k not in ("walls", "bounds")}
    world = {"name": d["name"], "map": f"{stem}.yaml", **{k: v for k, v in world.items() if k != "name"}}
    write_world(world, path)
    return [path.parent / f"{stem}.pgm", path.parent / f"{stem}.yaml", path]


def _thin(lms):
    """Markers on thin walls: each is seen from its side of the wall, no facing needed."""
    return [{k: v for k, v in lm.items() if k != "yaw"} for lm in lms]


def _dedupe(lms, tol=0.002):
    out = []
    for l in lms:
        if all(abs(l["x"] - o["x"]) > tol or abs(l["y"] - o["y"]) > tol for o in out):
            out.append(l)
    return out


def write_world(d: dict, path: Path):
    """Write a generated world's dict as a YAML world file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".json":
        import json

        path.write_text(json.dumps(d, indent=1) + "\n")
    else:
        path.write_text(yaml.safe_dump(d, sort_keys=False, default_flow_style=None))
