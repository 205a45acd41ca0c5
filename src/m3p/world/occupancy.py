"""ROS occupancy maps (map_server / nav2_map_server: a YAML file and a PGM or PNG image).

Read as map_server reads them: ``p = (255 - x) / 255`` (``x / 255`` with ``negate``), with x
the pixel's grey level (colour channels averaged). In "trinary" (the default) and "scale" a cell
is free when ``p < free_thresh``; in "raw" the pixel value is the occupancy in percent (0-100,
above 100 unknown) and a cell is free when ``value / 100 < free_thresh``. A transparent pixel is
unknown, and unknown counts as occupied: the robot may go, and see, only through free cells.

Frames (REP-103): x forward, y left, angles counter-clockwise from +x. ``origin`` is the pose of
the image's lower-left pixel's lower-left corner in the map frame; the image's first row is the
map's top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy import ndimage

from ..errors import WorldError
from ..jit import njit
from .files import read_text_file

MAP_KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}
MODES = ("trinary", "scale", "raw")
MAX_CELLS = 25_000_000


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """occupied (H, W) bool, row 0 the lowest y; origin (x, y, yaw) of cell (0, 0)'s corner."""

    occupied: np.ndarray
    resolution: float
    origin: tuple
    source: str = "<memory>"

    def __post_init__(self):
        # per cell, the nearest occupied cell (row, col index arrays, one cell of "unknown"
        # padding round the map: beyond its edge counts as occupied), for signed_distance
        free = np.pad(~self.occupied, 1, constant_values=False)
        _, idx = ndimage.distance_transform_edt(free, return_indices=True)
        object.__setattr__(self, "_nearest", (idx - 1).astype(np.int32))

    @property
    def shape(self):
        """(rows, cols) of the map's cells."""
        return self.occupied.shape

    def _rot(self):
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        return np.array([[c, -s], [s, c]])

    def to_cells(self, xy) -> np.ndarray:
        """Map-frame points (N, 2) -> continuous (col, row) cell coordinates (N, 2)."""
        d = np.asarray(xy, dtype=float)[:, :2] - np.asarray(self.origin[:2], dtype=float)
        return d @ self._rot() / self.resolution  # R^T d, row-vector form

    def to_world(self, cr) -> np.ndarray:
        """Continuous (col, row) cell coordinates (N, 2) -> map-frame points (N, 2)."""
        return np.asarray(cr, dtype=float) * self.resolution @ self._rot().T + np.asarray(self.origin[:2], dtype=float)

    def extent(self) -> np.ndarray:
        """Axis-aligned [xmin, ymin, xmax, ymax] of the map."""
        H, W = self.shape
        corners = self.to_world(np.array([[0, 0], [W, 0], [W, H], [0, H]], dtype=float))
        return np.array([*corners.min(axis=0), *corners.max(axis=0)])

    def signed_distance(self, points) -> np.ndarray:
        """(N,) distance from each point to the nearest occupied cell (a square), negative
        (minus half a cell) inside one or outside the map. Exact where the nearest occupied cell
        is the nearest of the point's cell or of one of its 8 neighbours (always, but for
        ties within a fraction of a cell)."""
        cr = self.to_cells(points)
        return _signed_distance_kernel(np.ascontiguousarray(cr), self.occupied, self._nearest[0], self._nearest[1],
                                       float(self.resolution))

    def boundary_segments(self) -> np.ndarray:
        """(K, 4) map-frame segments along every edge between an occupied and a free cell
        (maximal straight runs), which block the line of sight."""
        occ = np.pad(self.occupied, 1, constant_values=True)  # beyond the map: unknown
        segs = []
        for axis in (0, 1):
            o = occ if axis == 0 else occ.T
            edge = o[:-1, 1:-1] != o[1:, 1:-1]  # (lines, cells): the edge below line i+1
            e = np.pad(edge, ((0, 0), (1, 1))).astype(np.int8)
            d = np.diff(e, axis=1)
            li, start = np.nonzero(d == 1)
            _, stop = np.nonzero(d == -1)
            a = np.column_stack([start, li, stop, li]).astype(float)  # (along, across) pairs
            segs.append(a if axis == 0 else a[:, [1, 0, 3, 2]])
        s = np.concatenate(segs)  # (col, row) corner coordinates
        p = self.to_world(s[:, :2])
        q = self.to_world(s[:, 2:])
        return np.column_stack([p, q])

    def content_bytes(self) -> bytes:
        """What identifies the map's content for the caches (cells, resolution, origin)."""
        return (np.packbits(self.occupied).tobytes() + repr((self.shape, self.resolution,
                                                             tuple(map(float, self.origin)))).encode())


@njit
def _signed_distance_kernel(cr, occupied, near_r, near_c, res):
    """:meth:`OccupancyGrid.signed_distance` from cell coordinates ``cr`` (N, 2), point by point."""
    H, W = occupied.shape
    out = np.empty(cr.shape[0])
    for i in range(cr.shape[0]):
        x, y = cr[i, 0], cr[i, 1]
        col, row = int(math.floor(x)), int(math.floor(y))
        if col < 0 or col >= W or row < 0 or row >= H or occupied[row, col]:
            out[i] = -0.5 * res
            continue
        best = np.inf
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                r = min(max(row + dr, -1), H) + 1  # into the padded arrays
                c = min(max(col + dc, -1), W) + 1
                nr, nc = near_r[r, c], near_c[r, c]
                gx = max(max(nc - x, 0.0), x - (nc + 1))
                gy = max(max(nr - y, 0.0), y - (nr + 1))
                best = min(best, math.hypot(gx, gy))
        out[i] = best * res
    return out


def load_map(path: Path, label: str) -> OccupancyGrid:
    """Read a map_server YAML file and its image. ``label`` names the field that pointed here
    in error messages (e.g. ``house.yaml: map``)."""
    name = str(path)
    text = read_text_file(path, f"{label}: {name}")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise WorldError(f"{name}: not valid YAML") from None
    if not isinstance(data, dict):
        raise WorldError(f"{name}: top level must be a mapping (a map_server map YAML)")
    for k in data:
        if k not in MAP_KEYS:
            raise WorldError(f"{name}: {k!s} is not a known key (known: {', '.join(sorted(MAP_KEYS))})")
    for k in ("image", "resolution", "origin"):
        if k not in data:
            raise WorldError(f"{name}: {k} is required")
    res = _number(name, "resolution", data["resolution"])
    if res <= 0:
        raise WorldError(f"{name}: resolution must be > 0 m per pixel, got {res}")
    origin = data["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise WorldError(f"{name}: origin must be [x, y, yaw], got {origin!r}"[:200])
    origin = tuple(_number(name, f"origin[{i}]", v) for i, v in enumerate(origin))
    negate = data.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise WorldError(f"{name}: negate must be 0 or 1, got {negate!r}")
    occ_t = _number(name, "occupied_thresh", data.get("occupied_thresh", 0.65))
    free_t = _number(name, "free_thresh", data.get("free_thresh", 0.25))
    if not (0.0 <= free_t <= occ_t <= 1.0):
        raise WorldError(f"{name}: thresholds must satisfy 0 <= free_thresh <= occupied_thresh <= 1, got {free_t}, {occ_t}")
    mode = data.get("mode", "trinary")
    if mode not in MODES:
        raise WorldError(f"{name}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    image = data["image"]
    if not isinstance(image, str) or not image:
        raise WorldError(f"{name}: image must be a file name, got {image!r}")
    img_path = (Path(path).parent / image) if not Path(image).is_absolute() else Path(image)
    grey, alpha = _read_image(img_path, name)
    if mode == "raw":
        free = grey / 100.0 < free_t
    else:
        p = grey / 255.0 if negate else (255.0 - grey) / 255.0
        free = p < free_t
    if alpha is not None:
        free &= alpha >= 255
    return OccupancyGrid(occupied=~free[::-1].copy(), resolution=res, origin=origin, source=name)


def _number(name, field, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise WorldError(f"{name}: {field} must be a finite number, got {v!r}"[:200])
    return float(v)


def _read_image(path: Path, name: str):
    """Grey levels (H, W) float and alpha (H, W) or None, first row at the top."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise WorldError(f"{name}: image {path} does not exist")
    try:
        with Image.open(path) as im:
            if im.width * im.height > MAX_CELLS:
                raise WorldError(f"{name}: image {path.name} has {im.width * im.height} pixels, more than {MAX_CELLS}")
            has_alpha = im.mode in ("RGBA", "LA") or (im.mode == "P" and "transparency" in im.info)
            if im.mode in ("I;16", "I;16B", "I"):
                a = np.asarray(im, dtype=float)
                grey = a * (255.0 / 65535.0) if a.max(initial=0) > 255 else a
                return grey, None
            rgba = np.asarray(im.convert("RGBA"), dtype=float)
    except WorldError:
        raise
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        raise WorldError(f"{name}: image {path.name} is not a readable image ({type(e).__name__})") from None
    grey = rgba[..., :3].mean(axis=-1) if not _is_grey(rgba) else rgba[..., 0]
    return grey, (rgba[..., 3] if has_alpha else None)


def _is_grey(rgba):
    return bool(np.array_equal(rgba[..., 0], rgba[..., 1]) and np.array_equal(rgba[..., 1], rgba[..., 2]))
