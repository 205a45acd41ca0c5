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
while no node of N_i tells any mode apart. The confusion is computed for every pending mode's
shortlist at once, and only where it can decide the ranking (:mod:`m3p.planning.confusion`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .confusion import ranked_confusion


@dataclass
class Target:
    mode: int  # index of the mode in the belief
    node: int  # index of the graph node
    pose: np.ndarray  # (3,)
    alg2_weight: float
    confusion: float  # weight of other modes expected to see the same ids there
    radius: float  # R used


def select_targets(belief, graph, world, sensor, radius: float, per_mode: int = 1, shortlist: int = 300,
                   regions=None, lidar=None):
    """Targets for every mode of the belief: a list (per mode) of up to ``per_mode`` Targets.
    ``regions``: (graph nodes' (N,), modes' (M,)) connected free regions, where a mode's targets
    must lie in its own (:meth:`m3p.planning.paths.FreeGrid.components`). ``lidar``: the
    robot's LidarSensor, whose expected scans tell modes apart too."""
    M = len(belief)
    w = belief.weights
    diag = float(np.hypot(world.bounds[2] - world.bounds[0], world.bounds[3] - world.bounds[1]))
    out = [[] for _ in range(M)]
    if M < 2:
        return out
    pending = list(range(M))
    R = radius
    while pending:
        hoods = [graph.neighbourhood(belief.means[l], R) for l in range(M)]
        if regions is not None:
            hoods = [h[regions[0][h] == regions[1][l]] for l, h in enumerate(hoods)]
        rows = np.concatenate([np.full(len(h), l) for l, h in enumerate(hoods)])
        C = sp.csr_matrix((np.ones(len(rows)), (rows, np.concatenate(hoods))), shape=(M, len(graph.nodes)))
        still = [i for i in pending if len(hoods[i]) == 0]
        nodes = np.unique(np.concatenate([hoods[i] for i in pending] + [np.zeros(0, dtype=np.int64)]))
        WC = np.asarray((graph.W[nodes] @ C.T).todense())  # (nodes, M): one sparse product for every mode
        short = [(i,) + _shortlist(graph, hoods[i], WC[np.searchsorted(nodes, hoods[i])], i, belief.means[i],
                                   shortlist, spread=lidar is not None) for i in pending if len(hoods[i])]
        confs = ranked_confusion(belief, [s[0] for s in short], [graph.nodes[s[1]] for s in short], graph.id_values,
                                 world, sensor, [s[2] for s in short], [s[3] for s in short], per_mode, lidar)
        for (i, cand, alg2, dist), conf in zip(short, confs):
            told_none = conf >= float(w.sum() - w[i]) - 1e-12
            if told_none.all() and R < diag:
                still.append(i)
                continue
            rank = np.lexsort((dist, conf, alg2, told_none))
            for k in rank[:per_mode]:
                out[i].append(Target(mode=i, node=int(cand[k]), pose=graph.nodes[cand[k]].copy(),
                                     alg2_weight=float(alg2[k]), confusion=float(conf[k]), radius=R))
        pending = sorted(still)
        if R >= diag:
            break
        R = min(2 * R, diag)
    return out


def _shortlist(graph, cand, WC, i, mu, shortlist, spread: bool = False):
    """Mode i's candidates in N_i (``cand``) with their edge weights into each mode's
    neighbourhood ``WC`` (n_i, M): their Alg. 2 weights and distances from ``mu``,
    shortlisted by Alg. 2 weight, then distance. ``spread`` (a lidar, whose every node sees the
    walls): the shortlist spans N_i, near to far, so that a doubled R reaches nodes farther off."""
    alg2 = WC.sum(axis=1) - WC[:, i]
    dist = np.hypot(graph.nodes[cand, 0] - mu[0], graph.nodes[cand, 1] - mu[1])
    if spread:
        by_dist = np.argsort(dist, kind="stable")
        order = by_dist[np.unique(np.linspace(0, len(by_dist) - 1, min(len(by_dist), shortlist)).round().astype(int))]
        return cand[order], alg2[order], dist[order]
    # a node that sees nothing has Alg. 2 weight 0 by vacuity, not by uniqueness, and would fill
    # the shortlist: only the nearest blind nodes stay (seeing nothing where another hypothesis
    # would see a landmark is telling too), the rest are seeing nodes
    blind = graph.n_seen[cand] == 0
    seeing = np.flatnonzero(~blind)[np.lexsort((dist[~blind], alg2[~blind]))][:shortlist]
    near_blind = np.flatnonzero(blind)[np.argsort(dist[blind], kind="stable")][:shortlist // 3]
    order = np.concatenate([seeing, near_blind])
    return cand[order], alg2[order], dist[order]


def views_tell_apart(belief, graph, world, sensor, radius: float, grid, lidar=None) -> bool:
    """Whether some node of the uniqueness graph that a mode of ``belief`` can reach (on the free
    ``grid``) is expected to tell it apart from another mode (the target's confusion below the
    other modes' weight): False where the map offers no view that could (two identical closed
    rooms, a floor's symmetry)."""
    if len(belief) < 2:
        return False
    w = belief.weights
    regions = (grid.components(graph.nodes), grid.components(belief.means))
    targets = select_targets(belief, graph, world, sensor, radius, per_mode=1, regions=regions, lidar=lidar)
    return any(t.confusion < float(w.sum() - w[i]) - 1e-12 for i, tl in enumerate(targets) for t in tl)
