"""Which pairs of modes are close enough to merge: every pair (i < j) whose squared Mahalanobis
distance d^2 = r^T (P_i + P_j)^-1 r is below the threshold (r the pose residual, heading wrapped).

Candidates first: for S positive definite, r^T S^-1 r >= r_k^2 / S_kk, so a merging pair is
within sqrt(threshold * S_kk) <= sqrt(2 threshold max P_kk) in every coordinate, a box of one
unit in coordinates scaled by that bound (periodic in heading). Each candidate is then tested
exactly, by a compiled search over a grid of unit cells (a mode against the modes of its own and
the neighbouring cells, tested as it goes: a dense prior's 10^7 candidates never exist at once);
``tests/test_kernels.py`` holds it to a KD-tree's pairs.
"""

from __future__ import annotations


import numpy as np

from ..geometry import TWO_PI, pose_residual, wrap_scalar
from ..jit import njit



def close_pairs(means, covs, threshold):
    """Every pair (i < j) with d^2 < threshold: (i, j) arrays, in no particular order."""
    M = len(means)
    if M <= 256:
        i, j = np.triu_indices(M, 1)
        close = _close(means, covs, i, j, threshold)
        return i[close], j[close]
    pts, th_box, periodic = _scaled(means, covs, threshold)
    return _grid_search(pts, th_box, periodic, means, covs, threshold)


def _scaled(means, covs, threshold):
    """Poses in units of the candidate box: (points (M, 3), the heading's period in those
    units, whether heading is searched at all: not where its box exceeds a half turn)."""
    scale = np.sqrt(2.0 * threshold * covs[:, [0, 1, 2], [0, 1, 2]].max(axis=0))
    scale = np.maximum(scale, 1e-12)
    th_box = TWO_PI / scale[2]
    pts = np.column_stack([(means[:, 0] - means[:, 0].min()) / scale[0],
                           (means[:, 1] - means[:, 1].min()) / scale[1],
                           np.mod((means[:, 2] + np.pi) / scale[2], th_box)])
    pts[:, 2] = np.where(pts[:, 2] >= th_box, 0.0, pts[:, 2])  # round-off at the seam
    return pts, th_box, th_box > 2.0  # else every heading is a neighbour


def _grid_search(pts, th_box, periodic, means, covs, threshold):
    """The compiled search: unit cells in x and y and, where periodic, heading cells of at
    least a unit (the last takes the remainder of the period), keyed and sorted."""
    n_th = int(np.floor(th_box)) if periodic else 1
    cx, cy = np.floor(pts[:, 0]).astype(np.int64), np.floor(pts[:, 1]).astype(np.int64)
    ct = np.minimum(np.floor(pts[:, 2]).astype(np.int64), n_th - 1) if periodic else np.zeros(len(pts), np.int64)
    ny = int(cy.max()) + 2
    key = (cx * ny + cy) * n_th + ct
    order = np.argsort(key, kind="stable")
    keys, start = np.unique(key[order], return_index=True)
    start = np.append(start, len(order)).astype(np.int64)
    t_offsets = np.unique(np.mod(np.array([-1, 0, 1]), n_th))  # heading neighbours, no duplicate
    return _grid_pairs(order, keys, start, ny, n_th, t_offsets, means, covs, float(threshold))


@njit
def _grid_pairs(order, keys, start, ny, n_th, t_offsets, means, covs, threshold):
    n_cells = keys.shape[0]
    cap = max(1024, 4 * order.shape[0])
    out_i, out_j = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    n = 0
    for c in range(n_cells):
        k = keys[c]
        t, y, x = k % n_th, (k // n_th) % ny, k // (n_th * ny)
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dt in t_offsets:
                    k2 = ((x + dx) * ny + (y + dy)) * n_th + (t + dt) % n_th
                    if k2 < k or y + dy < 0 or y + dy >= ny:
                        continue  # (a pair of cells is visited from its lower key)
                    c2 = np.searchsorted(keys, k2)
                    if c2 < n_cells and keys[c2] == k2:
                        out_i, out_j, n = _cell_pairs(c, c2, order, start, means, covs, threshold, out_i, out_j, n)
    return out_i[:n], out_j[:n]


@njit(inline="always")
def _cell_pairs(c, c2, order, start, means, covs, threshold, out_i, out_j, n):
    """The close pairs between cells c and c2 (within c, each pair once), appended from n;
    returns the buffers (doubled when full) and the new count."""
    for a in range(start[c], start[c + 1]):
        b0 = a + 1 if c2 == c else start[c2]
        for b in range(b0, start[c2 + 1]):
            i, j = order[a], order[b]
            if _close_one(means, covs, i, j, threshold):
                if n == out_i.shape[0]:
                    out_i, out_j = _grow(out_i, 2 * n), _grow(out_j, 2 * n)
                out_i[n], out_j[n] = min(i, j), max(i, j)
                n += 1
    return out_i, out_j, n


@njit
def _grow(a, cap):
    b = np.empty(cap, dtype=a.dtype)
    b[:a.shape[0]] = a
    return b


def _quad_form(a, b, c, d, e, f, x, y, z):
    """r^T S^-1 r for the symmetric S = [[a, b, c], [b, d, e], [c, e, f]] and r = (x, y, z), by
    the adjugate: on arrays (the numpy path) and, compiled, on numbers (the grid search), the
    same operations in the same order."""
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    q = A * x * x + D * y * y + F * z * z + 2.0 * (B * x * y + C * x * z + E * y * z)
    return q / det


_quad_form_one = njit(inline="always")(_quad_form)


@njit(inline="always")
def _close_one(means, covs, i, j, threshold):
    """:func:`_close` of one pair."""
    q = _quad_form_one(covs[i, 0, 0] + covs[j, 0, 0], covs[i, 0, 1] + covs[j, 0, 1], covs[i, 0, 2] + covs[j, 0, 2],
                       covs[i, 1, 1] + covs[j, 1, 1], covs[i, 1, 2] + covs[j, 1, 2], covs[i, 2, 2] + covs[j, 2, 2],
                       means[i, 0] - means[j, 0], means[i, 1] - means[j, 1], wrap_scalar(means[i, 2] - means[j, 2]))
    return q < threshold


def _close(means, covs, i, j, threshold):
    return _quad_inv_3x3(covs[i] + covs[j], pose_residual(means[i], means[j])) < threshold


def _quad_inv_3x3(S, r):
    """r^T S^-1 r for stacks of symmetric (3, 3) S and (3,) r (batched np.linalg.solve on 10^5
    tiny systems costs more than the arithmetic)."""
    return _quad_form(S[:, 0, 0], S[:, 0, 1], S[:, 0, 2], S[:, 1, 1], S[:, 1, 2], S[:, 2, 2], r[:, 0], r[:, 1], r[:, 2])
