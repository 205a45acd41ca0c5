"""Picking target states for the modes (paper IV-B.1, Alg. 2, Eq. findtargetnodes).

For mode i: N_i = graph nodes within radius R of mu_i. Alg. 2's weight of a node v in N_i is
the total weight of its edges into the other modes' neighbourhoods,
    w_i(v) = sum_{j != i} sum_{p in N_j} W[v, p]   (computed as W @ C^T, C the membership matrix).
The smallest weight wins. The authors' code broke ties by node index and picked targets that
could not tell the last two modes apart; here ties go to what is actually expected: if the
robot were at mode j and made the same relative motion, it would reach v_j = mu_j (+) (mu_i (-) v);
a node is worth more when the ids seen at v_j differ from those seen at v for more (weight of)
modes j. Then the shorter straight-line distance wins. A node that is expected to tell no mode
apart is ranked after every node that tells some apart, and R doubles (up to the map's size)
while no node of N_i tells any mode apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..geometry import se2_between, se2_compose


@dataclass
class Target:
    mode: int  # index of the mode in the belief
    node: int  # index of the graph node
    pose: np.ndarray  # (3,)
    alg2_weight: float
    confusion: float  # weight of other modes expected to see the same ids there
    radius: float  # R used


def select_targets(belief, graph, world, sensor, radius: float, per_mode: int = 1, shortlist: int = 300):
    """Targets for every mode of the belief: a list (per mode) of up to ``per_mode`` Targets."""
    M = len(belief)
    mu = belief.means
    w = belief.weights
    N = len(graph.nodes)
    diag = float(np.hypot(world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]))
    out = [[] for _ in range(M)]
    if M < 2:
        return out
    pending = list(range(M))
    R = radius
    while pending:
        hoods = [graph.neighbourhood(mu[l], R) for l in range(M)]
        rows = np.concatenate([np.full(len(h), l) for l, h in enumerate(hoods)])
        cols = np.concatenate(hoods)
        C = sp.csr_matrix((np.ones(len(cols)), (rows, cols)), shape=(M, N))
        still = []
        for i in pending:
            cand = hoods[i]
            if len(cand) == 0:
                still.append(i)
                continue
            WC = np.asarray((graph.W[cand] @ C.T).todense())  # (n_i, M)
            alg2 = WC.sum(axis=1) - WC[:, i]
            # shortlist by Alg. 2 weight (then distance), then look at what is expected there
            dist = np.hypot(graph.nodes[cand, 0] - mu[i, 0], graph.nodes[cand, 1] - mu[i, 1])
            # a node that sees nothing has Alg. 2 weight 0 by vacuity, not by uniqueness: ranked
            # with the others, such nodes filled the shortlist and the telling ones were never
            # looked at (office, seed 3); the nearest blind nodes stay (seeing nothing where the
            # other hypothesis would see a landmark is telling too), the rest are seeing nodes
            blind = graph.n_seen[cand] == 0
            seeing = np.flatnonzero(~blind)[np.lexsort((dist[~blind], alg2[~blind]))][:shortlist]
            near_blind = np.flatnonzero(blind)[np.argsort(dist[blind], kind="stable")][:shortlist // 3]
            order = np.concatenate([seeing, near_blind])
            cand, alg2, dist = cand[order], alg2[order], dist[order]
            conf = expected_confusion(belief, i, graph.nodes[cand], graph.id_values, world, sensor)
            total = float(w.sum() - w[i])
            told_none = conf >= total - 1e-12
            if told_none.all() and R < diag:
                still.append(i)
                continue
            rank = np.lexsort((dist, conf, alg2, told_none))
            for k in rank[:per_mode]:
                out[i].append(Target(mode=i, node=int(cand[k]), pose=graph.nodes[cand[k]].copy(),
                                     alg2_weight=float(alg2[k]), confusion=float(conf[k]), radius=R))
        pending = still
        if R >= diag:
            break
        R = min(2 * R, diag)
    return out


# what counts as surely seen and as possibly seen when two hypotheses' views are compared:
# mirror-image modes a few millimetres and a milliradian off each other must not be told apart
# by a landmark on the edge of the range, the field of view or a wall's end
EDGE_RANGE = 0.1  # m
EDGE_BEARING = np.radians(3.0)
EDGE_SHIFT = 0.03  # m, sideways test points for occlusion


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


def expected_confusion(belief, i, poses, id_values, world, sensor):
    """For candidate target poses of mode i (n, 3): the total weight of the other modes j that,
    after the same relative motion, would stand at v_j = mu_j (+) (mu_i (-) v) and not surely
    see something different: j is told apart only where one of the two views surely sees an id
    the other cannot possibly see. A v_j in collision cannot be reached by hypothesis j: it
    tells j apart."""
    M = len(belief)
    others = np.array([j for j in range(M) if j != i])
    rel = se2_between(belief.means[i], poses)  # (n, 3) motion in mode i's frame
    vj = se2_compose(belief.means[others][:, None, :], rel[None, :, :])  # (M-1, n, 3)
    flat = vj.reshape(-1, 3)
    reps, n, I = len(others), len(poses), len(id_values)
    sure_i, may_i = _views(sensor, poses, id_values)  # sorted keys pose * I + id column
    sure_j, may_j = _views(sensor, flat, id_values)  # over flat = rep * n + pose
    apart = np.zeros(len(flat), dtype=bool)
    q = sure_j // I  # an id j surely sees that i cannot possibly see from the same pose
    apart[q[~_holds(may_i, (q % n) * I + sure_j % I)]] = True
    q = (np.arange(reps)[:, None] * n + sure_i[None, :] // I).ravel()  # and the other way round
    apart[q[~_holds(may_j, q * I + np.tile(sure_i % I, reps))]] = True
    same = ~apart & ~world.in_collision(flat)
    same = same.reshape(reps, len(poses))
    return belief.weights[others] @ same
