"""Landmark sensor: range, bearing and id of every visible landmark (paper V-A).

Visible means range <= max_range, |bearing| <= half_fov and the segment from the robot to the
landmark crosses no wall or obstacle edge (a landmark mounted on a wall face is seen from its
own side only). The simulator, the tracker and the planner all call :meth:`visible`.
Noise: R = diag((eta_r d + sigma_r)^2, (eta_theta d + sigma_theta)^2).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from ..cache import cache_key, load_or_build
from ..geometry import angle_diff, point_segment_distance, wrap_angle
from .. import libm
from . import visibility_kernel


@dataclass(frozen=True)
class Detections:
    """One scan: ids (D,) int, z (D, 2) [range m, bearing rad]."""

    ids: np.ndarray
    z: np.ndarray

    @staticmethod
    def empty():
        return Detections(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))

    def __len__(self):
        return len(self.ids)


def pad_detections(scans, width: int | None = None):
    """List of Detections -> (ids (B, D) with -1 padding, z (B, D, 2))."""
    width = max([len(s) for s in scans] + [0]) if width is None else width
    ids = np.full((len(scans), width), -1, dtype=np.int64)
    z = np.zeros((len(scans), width, 2))
    for b, s in enumerate(scans):
        ids[b, :len(s)] = s.ids
        z[b, :len(s)] = s.z
    return ids, z


class LandmarkSensor:
    """The range-bearing-id sensor of ``world`` (its SensorConfig), with the static visibility
    precomputed and cached; ``noise_scale`` scales the noise of :meth:`sample` (the true robot's
    faults)."""
    def __init__(self, world, noise_scale: float = 1.0):
        self.world = world
        self.cfg = world.sensor
        self.noise_scale = float(noise_scale)
        self.lm_xy = np.asarray(world.landmark_xy, dtype=float)
        self.lm_ids = np.asarray(world.landmark_ids, dtype=np.int64)
        yaw = np.asarray(world.landmark_yaw, dtype=float)
        self._facing = np.isfinite(yaw)  # markers seen only from in front
        self._normal = np.column_stack([np.cos(np.nan_to_num(yaw)), np.sin(np.nan_to_num(yaw))])
        self._cos_incidence = float(np.cos(self.cfg.max_incidence))
        self._tol = float(getattr(world, "occlusion_tolerance", 0.0))
        self._build_occluder_index()

    def with_noise_scale(self, k: float):
        """The same sensor (sharing every precomputed array) with noise scaled by k."""
        other = copy.copy(self)
        other.noise_scale = float(k)
        return other

    # ------------------------------------------------------------ precompute
    def _build_occluder_index(self, margin: float = 0.3):
        """Static precompute of occlusion.

        Rays are at most max_range (+ margin, for the tracker's soft edge) long, so only edges
        within that distance of a landmark can hide it: padded (L, Kmax) into ``_segs``, whose
        last entry is a degenerate segment that never intersects anything.

        On top, a polar map per landmark: ``n_bins`` directions around it, and for each bin the
        least and greatest free distance (ray cast at the bin's two edges and centre). A pose
        closer than the least is visible, farther than the greatest is occluded; only the rare
        pairs in between (near a wall's end) take the exact segment test. Cached on disk.
        """
        occ = self.world.occluders
        L = len(self.lm_xy)
        self._reach = self.cfg.max_range + margin
        dummy = np.array([[1e9, 1e9, 1e9, 1e9]])
        self._segs = np.concatenate([occ, dummy], axis=0)
        if L == 0 or len(occ) == 0:
            self._occ_idx = np.full((L, 1), len(occ), dtype=np.int64)
            self._tmin = self._tmax = self._pvs = None
            return
        near = []  # edges within reach of each landmark, in chunks of landmarks (L x K on a floor)
        for s in range(0, L, 256):
            near += [np.flatnonzero(row) for row in point_segment_distance(self.lm_xy[s:s + 256], occ) <= self._reach]
        kmax = max(1, max(len(k) for k in near))
        idx = np.full((L, kmax), len(occ), dtype=np.int64)
        for l, k in enumerate(near):  # one-off, at construction
            idx[l, :len(k)] = k
        self._occ_idx = idx
        key = cache_key("polar-v3", self.world.content_hash(), self._reach, self.N_BINS, self.PVS_CELL,
                        self.PVS_SHIFT)
        data = load_or_build("visibility", key, self._build_polar)
        self._tmin, self._tmax = data["tmin"], data["tmax"]
        self._pvs = data["pvs"]
        self._pvs_shape = tuple(int(v) for v in data["pvs_shape"])

    N_BINS = 2048
    PVS_CELL = 0.1  # m, cell of the potentially-visible-set grid
    # m: the set holds what a point up to this far from its cell may see, so that the soft
    # edge's sideways test points (the tracker shifts them by at most 0.1 m) keep their views;
    # a pose shifted farther tests every landmark
    PVS_SHIFT = 0.1

    def _build_polar(self):
        nb = self.N_BINS
        phi = -np.pi + np.arange(2 * nb + 1) * (np.pi / nb)  # edges and centres, interleaved
        dirs = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        L = len(self.lm_xy)
        tmin, tmax = np.empty((L, nb), dtype=np.float32), np.empty((L, nb), dtype=np.float32)
        for l in range(L):  # one-off precompute, vectorised over rays and edges
            t = _ray_cast(self.lm_xy[l], dirs, self._segs[self._occ_idx[l]], self._reach, self._tol)
            a, c, b = t[0:-1:2], t[1::2], t[2::2]
            tmin[l] = np.minimum(np.minimum(a, b), c)
            tmax[l] = np.maximum(np.maximum(a, b), c)
        pvs, shape = self._build_pvs(tmax)
        return {"tmin": tmin, "tmax": tmax, "pvs": pvs, "pvs_shape": np.array(shape)}

    def _build_pvs(self, tmax):
        """Potentially visible set per grid cell: the landmarks that some point of the cell may
        see, whatever the heading, from anywhere within PVS_SHIFT of the cell (conservative: the
        grown cell's nearest distance to the landmark against the greatest free distance over
        the polar bins it spans). visible() then
        tests only these, never changing its answer. Returns (pvs (cells, Kc) ascending landmark
        indices padded with L, (nx, ny))."""
        b = self.world.bounds
        c, e = self.PVS_CELL, self.PVS_SHIFT
        nx = max(1, int(np.ceil((b[2] - b[0]) / c)))
        ny = max(1, int(np.ceil((b[3] - b[1]) / c)))
        nb = self.N_BINS
        L = len(self.lm_xy)
        reach_cells = int(np.ceil((self._reach + e) / c)) + 1
        cells, lms = [], []
        for l in range(L):  # one-off precompute, vectorised over the cells within reach of l
            lx, ly = self.lm_xy[l]
            jx = np.arange(max(0, int((lx - b[0]) / c) - reach_cells), min(nx, int((lx - b[0]) / c) + reach_cells + 1))
            jy = np.arange(max(0, int((ly - b[1]) / c) - reach_cells), min(ny, int((ly - b[1]) / c) + reach_cells + 1))
            gx, gy = np.meshgrid(jx, jy, indexing="ij")
            cell = (gx * ny + gy).ravel()  # cell index = ix * ny + iy
            x0, y0 = b[0] + c * gx.ravel() - e, b[1] + c * gy.ravel() - e  # grown cells' lower corners
            w = c + 2 * e
            corners = np.stack([np.stack([x0 + ox, y0 + oy], -1) for ox in (0, w) for oy in (0, w)], 1)
            ddx = np.maximum(np.maximum(x0 - lx, 0.0), lx - (x0 + w))
            ddy = np.maximum(np.maximum(y0 - ly, 0.0), ly - (y0 + w))
            dmin = np.hypot(ddx, ddy)
            ref = libm.arctan2(y0 + w / 2 - ly, x0 + w / 2 - lx)
            ang = ref[:, None] + angle_diff(libm.arctan2(corners[..., 1] - ly, corners[..., 0] - lx), ref[:, None])
            k = np.floor((ang + np.pi) * (nb / (2 * np.pi))).astype(np.int64)
            lo, hi = k.min(axis=1), k.max(axis=1)
            lo_m = np.mod(lo, nb)
            hi_m = lo_m + (hi - lo)  # in [0, 2 nb): the doubled row below covers the wrap
            best = _range_max(np.concatenate([tmax[l], tmax[l]]), lo_m, np.minimum(hi_m, 2 * nb - 1))
            may = (dmin <= self._reach) & ((dmin == 0.0) | (dmin <= best + 1e-6))
            cells.append(cell[may])
            lms.append(np.full(int(may.sum()), l))
        cell = np.concatenate(cells) if cells else np.zeros(0, dtype=np.int64)
        lm = np.concatenate(lms) if lms else np.zeros(0, dtype=np.int64)
        order = np.lexsort((lm, cell))  # by cell, then ascending landmark
        cell, lm = cell[order], lm[order]
        counts = np.bincount(cell, minlength=nx * ny)
        kc = max(1, int(counts.max(initial=0)))
        pvs = np.full((nx * ny, kc), L, dtype=np.int32)
        slot = np.arange(len(cell)) - np.repeat(np.cumsum(counts) - counts, counts)
        pvs[cell, slot] = lm
        return pvs, (nx, ny)

    # ------------------------------------------------------------ the model
    def h(self, x, lm_xy):
        """Noise-free observation (..., 2) of landmarks lm_xy (..., 2) from poses x (..., 3)."""
        x = np.asarray(x, dtype=float)
        d = np.asarray(lm_xy, dtype=float) - x[..., :2]
        r = np.hypot(d[..., 0], d[..., 1])
        b = wrap_angle(libm.arctan2(d[..., 1], d[..., 0]) - x[..., 2])
        return np.stack([r, b], axis=-1)

    def dh_dx(self, x, lm_xy):
        """Jacobian (..., 2, 3) of h with respect to the pose."""
        x = np.asarray(x, dtype=float)
        d = np.asarray(lm_xy, dtype=float) - x[..., :2]
        r2 = np.maximum(d[..., 0] ** 2 + d[..., 1] ** 2, 1e-12)
        r = np.sqrt(r2)
        H = np.zeros(d.shape[:-1] + (2, 3))
        H[..., 0, 0] = -d[..., 0] / r
        H[..., 0, 1] = -d[..., 1] / r
        H[..., 1, 0] = d[..., 1] / r2
        H[..., 1, 1] = -d[..., 0] / r2
        H[..., 1, 2] = -1.0
        return H

    def noise_std(self, r):
        """(..., 2) std of (range, bearing) at range r."""
        r = np.asarray(r, dtype=float)
        c = self.cfg
        return np.stack([c.range_std_growth * r + c.range_std, c.bearing_std_growth * r + c.bearing_std], axis=-1)

    def R(self, r):
        """(..., 2, 2) measurement noise covariance at range r."""
        s = self.noise_std(r)
        R = np.zeros(s.shape[:-1] + (2, 2))
        R[..., 0, 0] = s[..., 0] ** 2
        R[..., 1, 1] = s[..., 1] ** 2
        return R

    # ------------------------------------------------------------ visibility
    def visible(self, poses, range_margin: float = 0.0, bearing_margin: float = 0.0):
        """All (pose, landmark) pairs that are visible.

        poses (N, 3). Returns (pose_idx (P,), lm_idx (P,), z (P, 2)) with z the noise-free
        [range, bearing]. The margins widen the range and field of view (the tracker uses them
        for its soft detection edge); occlusion is exact.
        """
        n, l, z, _ = self._visible(poses, range_margin, bearing_margin, None)
        return n, l, z

    def visible_pairs(self, poses):
        """(pose_idx, lm_idx) of every visible pair: :meth:`visible` without the observations."""
        n, l, _, _ = self._visible(poses, 0.0, 0.0, None, bearings=False)
        return n, l

    def visible_soft(self, poses, range_margin: float, bearing_margin: float, shift):
        """As :meth:`visible` with a soft occlusion edge for uncertain poses (``bearing_margin``
        a scalar or one per pose): each pair is also
        tested from the pose moved sideways (across the line of sight) by +-shift[n] metres.
        Returns (pose_idx, lm_idx, z, clear) with clear = 0.5 (seen from the pose) + 0.25 per
        shifted point it is seen from; pairs seen from none are left out."""
        return self._visible(poses, range_margin, bearing_margin, np.asarray(shift, dtype=float))

    def _visible(self, poses, range_margin, bearing_margin, shift, bearings: bool = True):
        """The compiled visibility (m3p.models.visibility_kernel), every pose's pairs in landmark order."""
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
        rmax = self.cfg.max_range + range_margin
        fov = self.cfg.half_fov + np.broadcast_to(np.asarray(bearing_margin, dtype=float), (len(poses),))
        if len(self.lm_xy) == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e.copy(), np.zeros((0, 2)), np.zeros(0)
        use_pvs, cell = self._pvs_cells(poses, rmax, shift)
        return visibility_kernel.visible_pairs(
            poses, rmax, fov, shift, use_pvs, cell, self._pvs_or_empty, self.lm_xy, self._facing, self._normal,
            self._cos_incidence, self._tmin, self._tmax, self.N_BINS, self._segs, self._occ_idx, self._tol,
            bearings=bearings)

    def _pvs_cells(self, poses, rmax, shift):
        """(use_pvs (N,), cell (N,)): which poses test only their cell's potentially visible
        set, and their cells: those inside the bounds whose test points (``shift`` (N,) or
        None) stay within PVS_SHIFT."""
        N = len(poses)
        use = np.zeros(N, dtype=bool)
        cell = np.zeros(N, dtype=np.int64)
        if self._pvs is None or rmax > self._reach:
            return use, cell
        b = self.world.bounds
        nx, ny = self._pvs_shape
        ix = np.floor((poses[:, 0] - b[0]) / self.PVS_CELL)
        iy = np.floor((poses[:, 1] - b[1]) / self.PVS_CELL)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        if shift is not None:
            inside &= shift <= self.PVS_SHIFT
        use = inside
        cell[use] = (ix[use] * ny + iy[use]).astype(np.int64)
        return use, cell

    @property
    def _pvs_or_empty(self):
        return self._pvs if self._pvs is not None else np.zeros((1, 1), dtype=np.int32)

    def occlusion_arrays(self) -> tuple:
        """What the compiled occlusion test (:func:`m3p.models.visibility_kernel._occluded`)
        reads, as one tuple: (lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol)."""
        f32 = np.zeros((0, 1), dtype=np.float32)
        return (self.lm_xy, f32 if self._tmin is None else self._tmin, f32 if self._tmax is None else self._tmax,
                self.N_BINS, self._segs, self._occ_idx, 1e-9, self._tol)

    def occluded(self, p0, lm_idx):
        """(P,) whether the ray p0[k] -> landmark lm_idx[k] crosses an occluding edge: the
        polar map decides, the exact segment test where it cannot."""
        if len(lm_idx) == 0:
            return np.zeros(0, dtype=bool)
        return visibility_kernel.occluded(p0, lm_idx, self.lm_xy, self._tmin, self._tmax, self.N_BINS, self._segs,
                                          self._occ_idx, self._tol)

    def observe(self, pose) -> Detections:
        """Noise-free scan from one pose (the most likely observation)."""
        n, l, z = self.visible(np.asarray(pose, dtype=float)[None])
        return Detections(self.lm_ids[l], z)

    def observe_batch(self, poses):
        """Noise-free scans of many poses, padded: (ids (N, D) -1 padded, z (N, D, 2))."""
        N = len(poses)
        n, l, z = self.visible(poses)
        counts = np.bincount(n, minlength=N)
        D = int(counts.max()) if N and len(n) else 0
        ids = np.full((N, D), -1, dtype=np.int64)
        zz = np.zeros((N, D, 2))
        if len(n):
            slot = np.arange(len(n)) - np.repeat(np.cumsum(counts) - counts, counts)
            ids[n, slot] = self.lm_ids[l]
            zz[n, slot] = z
        return ids, zz

    def sample(self, pose, *, rng: np.random.Generator, p_miss: float = 0.0,
               false_positive_rate: float = 0.0) -> Detections:
        """A noisy scan of the true robot: visible landmarks with noise (scaled by noise_scale),
        each missed with probability p_miss, plus Poisson(false_positive_rate) spurious ids at
        uniform range and bearing inside the field of view (ids from the map or absent from it)."""
        n, l, z = self.visible(np.asarray(pose, dtype=float)[None])
        std = self.noise_std(z[:, 0]) * self.noise_scale
        noise = rng.standard_normal(z.shape) * std
        zn = z + noise
        zn[:, 1] = wrap_angle(zn[:, 1])
        zn[:, 0] = np.maximum(zn[:, 0], 1e-3)
        ids = self.lm_ids[l]
        if p_miss > 0:
            keep = rng.random(len(ids)) >= p_miss
            ids, zn = ids[keep], zn[keep]
        if false_positive_rate > 0:
            k = rng.poisson(false_positive_rate)
            if k:
                present = np.unique(self.lm_ids) if len(self.lm_ids) else np.zeros(1, dtype=np.int64)
                absent = int(self.lm_ids.max(initial=0)) + 1000
                from_map = rng.random(k) < 0.5
                fid = np.where(from_map, rng.choice(present, k), absent + rng.integers(0, 100, k))
                fz = np.column_stack([rng.uniform(0.1, self.cfg.max_range, k),
                                      rng.uniform(-self.cfg.half_fov, self.cfg.half_fov, k)])
                ids = np.concatenate([ids, fid.astype(np.int64)])
                zn = np.concatenate([zn, fz])
        return Detections(ids.astype(np.int64), zn)


def innovation(z, zhat):
    """z - zhat for (..., 2) [range, bearing], bearing wrapped."""
    d = np.asarray(z, dtype=float) - zhat
    d[..., 1] = angle_diff(np.asarray(z)[..., 1], np.asarray(zhat)[..., 1])
    return d


def _range_max(v, lo, hi):
    """max(v[lo[i]:hi[i] + 1]) for every i, by a sparse table (O(n log n) build, O(1) query)."""
    table = [v]
    while (1 << len(table)) <= len(v):
        prev, w = table[-1], 1 << (len(table) - 1)
        table.append(np.maximum(prev[:-w], prev[w:]))
    length = hi - lo + 1
    j = np.floor(np.log2(np.maximum(length, 1))).astype(np.int64)
    out = np.empty(len(lo), dtype=v.dtype)
    for level in np.unique(j):
        sel = j == level
        t = table[level]
        out[sel] = np.maximum(t[lo[sel]], t[hi[sel] - (1 << level) + 1])
    return out


def _ray_cast(origin, dirs, segs, reach, tol: float = 0.0):
    """Free distance (R,) from origin along unit directions dirs (R, 2) to the first segment of
    segs (K, 4), capped at reach. Hits within max(tol, 1e-9) m of the origin (a landmark on a
    wall) do not count."""
    q = segs[None, :, 0:2] - origin[None, None, :]
    sv = segs[None, :, 2:4] - segs[None, :, 0:2]
    r = dirs[:, None, :]
    denom = r[..., 0] * sv[..., 1] - r[..., 1] * sv[..., 0]
    parallel = np.abs(denom) < 1e-14
    denom = np.where(parallel, 1.0, denom)
    t = (q[..., 0] * sv[..., 1] - q[..., 1] * sv[..., 0]) / denom
    u = (q[..., 0] * r[..., 1] - q[..., 1] * r[..., 0]) / denom
    hit = (~parallel) & (t > max(tol, 1e-9)) & (u >= 0.0) & (u <= 1.0)
    t = np.where(hit, t, np.inf).min(axis=1)
    return np.minimum(t, reach)
