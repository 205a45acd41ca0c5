"""Expected confusion of candidate targets: which other modes a target would not tell apart.

For a candidate target pose v of mode i, mode j is confused with i when, after the same
relative motion, j would stand at v_j = mu_j (+) (mu_i (-) v) and neither view surely sees an id
that the other cannot possibly see (mirror-image modes a few millimetres and a milliradian off
each other must not be told apart by a landmark on the edge of the range, the field of view or
a wall's end). A v_j in collision cannot be reached by hypothesis j: it tells j apart.

:func:`expected_confusion` sums the confused modes' weights for every candidate.
:func:`ranked_confusion` serves target selection, which ranks candidates by (tells no mode
apart, Alg. 2 weight, confusion, distance) and keeps the first k: it visits the other modes
heaviest first, in blocks that double, sets a candidate aside once k fully evaluated ones surely
rank before it (a partial sum of weights is a lower bound), and does this for the candidates of
many modes at once, so that each block is one visibility pass over every mode's poses. On the
first belief of rooms 8 x 8 (52 modes) it looks at 0.47 of the (candidate, mode) pairs.
"""

from __future__ import annotations

import numpy as np

from ..geometry import se2_between, se2_compose

EDGE_RANGE = 0.1  # m
EDGE_BEARING = np.radians(3.0)
EDGE_SHIFT = 0.03  # m, sideways test points for occlusion
FIRST_ROWS = 4  # other modes looked at first, for every candidate, before any is set aside
SURE_MARGIN = 1e-9  # a partial sum of weights is trusted to this (it is exact to about 1e-15)
SCAN_APART = 0.3  # m: a beam whose expected range differs this much between two poses tells them apart
SCAN_APART_BEAMS = 0.05  # the share of the beams (3 at least) that must: a telling item a scan


def expected_confusion(belief, i, poses, id_values, world, sensor, lidar=None):
    """(n,) for candidate target poses of mode i (n, 3): the total weight of the other modes
    that the target would not tell apart from i (by the ids in view, and where ``lidar`` (a
    LidarSensor) is given, by the expected scans)."""
    cf = _Confusion(belief, np.full(len(poses), i), poses, id_values, world, sensor, lidar)
    cols = np.arange(len(poses))
    cf.visit(cols, 0, cf.R)
    return cf.confusion(i, cols)


def ranked_confusion(belief, modes, poses, id_values, world, sensor, alg2, dist, k, lidar=None):
    """[conf (n_p,)] for the candidates ``poses[p]`` (n_p, 3) of mode ``modes[p]`` with their
    Alg. 2 weights ``alg2[p]`` and distances ``dist[p]``: :func:`expected_confusion` to the bit
    where a candidate may rank among the first ``k``, +inf where it surely does not (so the
    first k are the same)."""
    if not len(poses):
        return []
    sizes = [len(p) for p in poses]
    starts = np.concatenate([[0], np.cumsum(sizes)])
    mode_of = np.repeat(np.asarray(modes, dtype=np.int64), sizes)
    cf = _Confusion(belief, mode_of, np.concatenate(poses), id_values, world, sensor, lidar)
    a2, dd = np.concatenate(alg2), np.concatenate(dist)
    total = belief.weights.sum() - belief.weights[mode_of]
    probs = [np.arange(starts[p], starts[p + 1]) for p in range(len(poses))]
    first = min(FIRST_ROWS, cf.R)
    cf.visit(np.arange(len(mode_of)), 0, first)
    lead = [g[np.lexsort((dd[g], cf.partial[g], a2[g]))[:2 * k]] for g in probs]
    cf.visit(np.sort(np.concatenate(lead)), first, cf.R)
    alive = np.ones(len(mode_of), dtype=bool)
    upto = first
    while True:
        for g in probs:
            alive[g] &= (cf.seen[g] == cf.R) | ~_set_aside(cf.seen[g] == cf.R, cf.partial[g], a2[g], dd[g],
                                                             total[g], k)
        if upto >= cf.R:
            break
        cols = np.flatnonzero(alive & (cf.seen < cf.R))
        cf.visit(cols, upto, min(cf.R, 2 * upto))
        upto = min(cf.R, 2 * upto)
    out = []
    for m, g in zip(modes, probs):
        conf = cf.confusion(m, g)
        conf[~alive[g]] = np.inf
        out.append(conf)
    return out


def _set_aside(complete, partial, alg2, dist, total, k):
    """(n,) candidates that at least k complete candidates telling some mode apart surely rank
    before: a lower Alg. 2 weight, or the same and a confusion below this one's lower bound,
    or the same and none at all while this one is farther (ties: the lower index)."""
    d = np.flatnonzero(complete & (partial < total - 1e-6))
    if len(d) < k:
        return np.zeros(len(partial), dtype=bool)
    idx = np.arange(len(partial))
    a2, pc = alg2[:, None], partial[:, None]
    eq = alg2[d][None, :] == a2
    before = (alg2[d][None, :] < a2) | (eq & (partial[d][None, :] + SURE_MARGIN < pc))
    before |= eq & (partial[d][None, :] == 0.0) & ((dist[d][None, :] < dist[:, None])
                                                   | ((dist[d][None, :] == dist[:, None]) & (d[None, :] < idx[:, None])))
    return before.sum(axis=1) >= k


class _Confusion:
    """Candidate poses (G, 3), each of a mode ``mode_of[g]``, against that mode's R = M - 1
    other modes, heaviest first (row r of candidate g is mode ``others[mode_of[g], r]``). Blocks
    of rows are visited for sets of candidates; ``same[r, g]``, ``partial[g]`` (the weight of
    the confused modes among rows visited) and ``seen[g]`` (rows visited: always a prefix)."""

    def __init__(self, belief, mode_of, poses, id_values, world, sensor, lidar=None):
        M = len(belief)
        self.belief, self.mode_of, self.R = belief, mode_of, M - 1
        w = belief.weights
        heavy = np.argsort(-w, kind="stable")  # row i: every mode but i, heaviest first
        self.others = np.broadcast_to(heavy, (M, M))[heavy[None, :] != np.arange(M)[:, None]].reshape(M, M - 1)
        self.rel = se2_between(belief.means[mode_of], poses)  # (G, 3) motion in the mode's frame
        self.id_values, self.world, self.sensor = id_values, world, sensor
        self.sure, self.may = _views(sensor, poses, id_values)  # sorted keys pose * I + id column
        self.lidar = lidar
        self.scans = lidar.ranges(poses) if lidar is not None else None  # (G, K) the expected ranges
        G = len(poses)
        self.same = np.ones((self.R, G), dtype=bool)
        self.partial = np.zeros(G)
        self.seen = np.zeros(G, dtype=np.int64)

    def visit(self, cols, lo, hi):
        """Rows lo:hi for candidates ``cols`` (sorted), whose rows before lo are visited."""
        if hi <= lo or len(cols) == 0:
            return
        js = self.others[self.mode_of[cols], lo:hi].T  # (reps, n) the modes j
        block = self._same(js, cols)
        self.same[lo:hi, cols] = block
        self.partial[cols] += (self.belief.weights[js] * block).sum(axis=0)
        self.seen[cols] = hi

    def confusion(self, i, cols):
        """(len(cols),) the confused weight of mode i's candidates ``cols`` (every row
        visited), summed as one product over the other modes in index order."""
        rows = np.argsort(self.others[i], kind="stable")  # index order of the other modes
        return self.belief.weights[self.others[i][rows]] @ self.same[np.ix_(rows, cols)]

    def _same(self, js, cols):
        I, (reps, n) = len(self.id_values), js.shape
        sure_i, may_i = _restricted(self.sure, cols, I, len(self.rel)), _restricted(self.may, cols, I, len(self.rel))
        flat = se2_compose(self.belief.means[js], self.rel[cols][None, :, :]).reshape(-1, 3)
        sure_j, may_j = _views(self.sensor, flat, self.id_values)  # over flat = rep * n + pose
        apart = np.zeros(len(flat), dtype=bool)
        q = sure_j // I  # an id j surely sees that i cannot possibly see from the same pose
        apart[q[~_holds(may_i, (q % n) * I + sure_j % I)]] = True
        q = (np.arange(reps)[:, None] * n + sure_i[None, :] // I).ravel()  # and the other way round
        apart[q[~_holds(may_j, q * I + np.tile(sure_i % I, reps))]] = True
        if self.lidar is not None:
            apart |= scans_differ(self.scans[np.tile(cols, reps)], self.lidar.ranges(flat), self.lidar.cfg.range_max)
        return (~apart & ~self.world.in_collision(flat)).reshape(reps, n)


def scans_differ(a, b, range_max: float) -> np.ndarray:
    """(N,) whether expected scans a and b (N, K) tell their poses apart: at least
    ``SCAN_APART_BEAMS`` of the beams (and 3) differ by ``SCAN_APART`` m or more (inf, no
    return, counting as range_max), so that two poses a few mm or mrad apart, whose scans differ
    at a corner's edge, are not told apart."""
    d = np.abs(np.minimum(a, range_max) - np.minimum(b, range_max)) >= SCAN_APART
    return d.sum(axis=1) >= max(3, SCAN_APART_BEAMS * a.shape[1])


def _views(sensor, poses, id_values):
    """Two sets of (pose, id) pairs from one visibility pass, as sorted unique keys
    pose * I + (the id's column in id_values): the ids pose n surely sees (from every test
    point, range and field of view shrunk by the edges) and possibly sees (from any test point,
    widened by them)."""
    n, l, z, clear = sensor.visible_soft(poses, EDGE_RANGE, EDGE_BEARING, np.full(len(poses), EDGE_SHIFT))
    sc = sensor.cfg
    sure = (clear >= 1.0) & (z[:, 0] <= sc.max_range - EDGE_RANGE) & (np.abs(z[:, 1]) <= sc.half_fov - EDGE_BEARING)
    keys = n * len(id_values) + np.searchsorted(id_values, sensor.lm_ids[l])
    return np.unique(keys[sure]), np.unique(keys)


def _holds(sorted_keys, keys) -> np.ndarray:
    """(K,) whether each of ``keys`` is in ``sorted_keys`` (sorted, unique)."""
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), dtype=bool)
    k = np.searchsorted(sorted_keys, keys)
    return (k < len(sorted_keys)) & (sorted_keys[np.minimum(k, len(sorted_keys) - 1)] == keys)


def _restricted(keys, cols, I, n):
    """Sorted keys pose * I + id column, kept for the poses ``cols`` (sorted) and renumbered
    0..len(cols)-1 in their order."""
    if len(cols) == n:
        return keys
    new = np.full(n, -1, dtype=np.int64)
    new[cols] = np.arange(len(cols))
    p = new[keys // I]
    keep = p >= 0
    return p[keep] * I + keys[keep] % I
