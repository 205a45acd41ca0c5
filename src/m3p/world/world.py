"""The World: static geometry and landmarks, with collision and clearance queries."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from ..config import LidarConfig, MotionConfig, SensorConfig
from ..geometry import nearest_segment_distance, point_segment_distance, points_in_polygons, polygon_edges
from ..jit import njit
from .occupancy import OccupancyGrid


@dataclass(frozen=True, eq=False)
class World:
    """A planar map.

    bounds: (4,) [xmin, ymin, xmax, ymax], m; the region the robot centre may occupy
        (shrunk by the robot radius).
    walls: (K, 4) thin wall segments [x1, y1, x2, y2].
    obstacles: tuple of (P, 2) solid polygons.
    landmark_ids: (L,) int appearance signatures (may repeat); landmark_xy: (L, 2).
    landmark_yaw: (L,) direction each marker's face points (rad), NaN for a marker seen from
        every side (sensor.max_incidence bounds the angle it is seen at).
    occupancy: an OccupancyGrid (a ROS map) whose occupied cells block motion and sight, or None.
    lidar: the robot's laser scanner (a LidarConfig), or None for a robot with markers only.
    """

    bounds: np.ndarray
    walls: np.ndarray
    obstacles: tuple
    landmark_ids: np.ndarray
    landmark_xy: np.ndarray
    robot_radius: float = 0.08
    sensor: SensorConfig = field(default_factory=SensorConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    start_pose: np.ndarray | None = None
    name: str = "world"
    source: str = "<memory>"
    occupancy: OccupancyGrid | None = None
    landmark_yaw: np.ndarray | None = None
    lidar: LidarConfig | None = None

    def __post_init__(self):
        if self.landmark_yaw is None:
            object.__setattr__(self, "landmark_yaw", np.full(len(self.landmark_ids), np.nan))
        edges = [np.asarray(self.walls, dtype=float).reshape(-1, 4)]
        edges += [polygon_edges(p) for p in self.obstacles]
        b = self.bounds
        box = np.array([[b[0], b[1], b[2], b[1]], [b[2], b[1], b[2], b[3]],
                        [b[2], b[3], b[0], b[3]], [b[0], b[3], b[0], b[1]]], dtype=float)
        object.__setattr__(self, "colliders", np.concatenate(edges + [box], axis=0))  # the map's cells aside
        sides = np.cumsum([0] + [len(p) for p in self.obstacles])  # the obstacles' edges among the colliders
        object.__setattr__(self, "_solid", (np.concatenate(edges[1:] + [np.zeros((0, 4))]), sides))
        map_walls = self.occupancy.boundary_segments() if self.occupancy is not None else np.zeros((0, 4))
        object.__setattr__(self, "map_walls", map_walls)
        object.__setattr__(self, "occluders", np.concatenate(edges + [map_walls], axis=0))
        object.__setattr__(self, "_grid_cache", {})

    @property
    def occlusion_tolerance(self) -> float:
        """m: a wall this close to a marker, on the ray's marker end, does not hide it. A
        surveyed marker on a map's wall may sit up to a cell inside the wall's pixels."""
        return 1.5 * self.occupancy.resolution if self.occupancy is not None else 0.0

    # ----------------------------------------------------------------- identity
    def content_hash(self) -> str:
        """A hash of everything that changes what the robot sees or where it may go."""
        h = hashlib.sha256()
        for arr in (self.bounds, self.walls, self.landmark_ids, self.landmark_xy):
            a = np.ascontiguousarray(arr)
            h.update(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
        for p in self.obstacles:
            h.update(np.ascontiguousarray(p, dtype=float).tobytes())
        if np.isfinite(self.landmark_yaw).any():
            h.update(np.ascontiguousarray(self.landmark_yaw).tobytes())
        if self.occupancy is not None:
            h.update(self.occupancy.content_bytes())
        h.update(json.dumps([self.robot_radius, repr(self.sensor), repr(self.motion)]).encode())
        if self.lidar is not None:
            h.update(repr(self.lidar).encode())
        return h.hexdigest()[:16]

    @property
    def unique_ids(self) -> np.ndarray:
        """The landmark ids that occur once in the map."""
        ids, counts = np.unique(self.landmark_ids, return_counts=True)
        return ids[counts == 1]

    # ---------------------------------------------------------------- geometry
    def clearance(self, points) -> np.ndarray:
        """Exact distance (N,) from each point to the nearest wall, obstacle edge or bound;
        negative inside a solid obstacle or outside the bounds."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        return self._clearance(pts, self.colliders)

    def _clearance(self, pts, colliders):
        """:meth:`clearance` with the nearest-edge search over ``colliders`` only (the caller
        guarantees the nearest collider of every point is among them)."""
        d = nearest_segment_distance(pts, colliders)
        b = self.bounds
        outside = (pts[:, 0] < b[0]) | (pts[:, 0] > b[2]) | (pts[:, 1] < b[1]) | (pts[:, 1] > b[3])
        if len(self.obstacles):
            outside |= points_in_polygons(pts, *self._solid)
        d = np.where(outside, -d, d)
        if self.occupancy is not None:
            d = np.minimum(d, self.occupancy.signed_distance(pts))
        return d

    def in_collision(self, points, margin: float = 0.0) -> np.ndarray:
        """(N,) True where a robot disc of radius ``robot_radius + margin`` touches anything.
        Exact; where a clearance grid is already cached, only points whose cell cannot decide
        (clearance is 1-Lipschitz: within half a cell diagonal of the centre's) are computed."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        need = self.robot_radius + margin
        cached = [k for k in self._grid_cache if k * np.sqrt(0.5) + self.occlusion_tolerance < need]
        if not cached or len(pts) < 64:
            return self.clearance(pts) < need
        grid, origin, res = self.clearance_grid(min(cached))
        out, unsure = _grid_decide(np.ascontiguousarray(pts), grid, float(origin[0]), float(origin[1]), float(res),
                                   float(res * np.sqrt(0.5)), float(need))
        unsure = np.flatnonzero(unsure)
        if len(unsure):
            out[unsure] = self.clearance(pts[unsure]) < need
        return out

    def clearance_grid(self, resolution: float):
        """Exact clearance at the centres of a grid of cells (cached): (grid (nx, ny), origin, res)."""
        key = round(float(resolution), 6)
        if key not in self._grid_cache:
            b = self.bounds
            nx = int(np.ceil((b[2] - b[0]) / resolution))
            ny = int(np.ceil((b[3] - b[1]) / resolution))
            xs = b[0] + (np.arange(nx) + 0.5) * resolution
            ys = b[1] + (np.arange(ny) + 0.5) * resolution
            gx, gy = np.meshgrid(xs, ys, indexing="ij")
            self._grid_cache[key] = self._clearance_tiles(gx, gy, resolution)
        return self._grid_cache[key], self.bounds[:2].copy(), float(resolution)

    def _clearance_tiles(self, gx, gy, resolution, tile: int = 50):
        """Exact clearance at grid points, tile by tile (tile x tile cells), each tile against
        the colliders that can be nearest to one of its points: those whose distance to the
        tile's centre is within a tile diagonal of the nearest one's (a point is at most half a
        diagonal from the centre). O(cells) on a floor with walls everywhere, not cells x walls."""
        nx, ny = gx.shape
        out = np.empty((nx, ny))
        half_diag = 0.5 * tile * resolution * np.sqrt(2.0)
        for i in range(0, nx, tile):
            for j in range(0, ny, tile):
                px, py = gx[i:i + tile, j:j + tile], gy[i:i + tile, j:j + tile]
                centre = np.array([[0.5 * (px.min() + px.max()), 0.5 * (py.min() + py.max())]])
                dc = point_segment_distance(centre, self.colliders)[0]
                near = self.colliders[dc <= dc.min() + 2.0 * half_diag + 1e-9]
                pts = np.column_stack([px.ravel(), py.ravel()])
                out[i:i + tile, j:j + tile] = self._clearance(pts, near).reshape(px.shape)
        return out

    def free_mask_grid(self, resolution: float, margin: float = 0.0):
        """Conservative free-space grid: True where every point of the cell is collision free."""
        grid, origin, res = self.clearance_grid(resolution)
        half_diag = res * np.sqrt(0.5)
        return grid - half_diag >= self.robot_radius + margin, origin, res

    def sample_free(self, n: int, *, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """n poses (n, 3) uniform over collision-free positions and headings."""
        b = self.bounds
        out = np.empty((0, 2))
        tries = 0
        while len(out) < n:
            tries += 1
            if tries > 200:
                raise ValueError("could not sample free space: is the world blocked?")
            m = max(2 * (n - len(out)), 256)
            p = np.column_stack([rng.uniform(b[0], b[2], m), rng.uniform(b[1], b[3], m)])
            out = np.concatenate([out, p[~self.in_collision(p, margin)]])
        th = rng.uniform(-np.pi, np.pi, n)
        return np.column_stack([out[:n], th])


@njit
def _grid_decide(pts, grid, ox, oy, res, half_diag, need):
    """World.in_collision's use of the clearance grid, point by point: (surely in collision,
    not decided by the cell: the exact clearance is needed). Outside the grid: in collision."""
    n = pts.shape[0]
    nx, ny = grid.shape
    out = np.zeros(n, dtype=np.bool_)
    unsure = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        ix = int(math.floor((pts[i, 0] - ox) / res))
        iy = int(math.floor((pts[i, 1] - oy) / res))
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            out[i] = True
            continue
        g = grid[ix, iy]
        out[i] = g + half_diag < need
        unsure[i] = not out[i] and g - half_diag < need
    return out, unsure
