"""Offline phase: the uniqueness graph U_g (paper IV-A).

Nodes are poses sampled in free space; each node's simulated observation is the set of ids it
sees; the edge weight between two nodes is the number of ids they share (the paper's example:
{s1, s2, s3} and {s1, s2, s4} share 2). With A the sparse node-by-id incidence matrix, all the
weights at once are W = A A^T (diagonal removed): one sparse product, no double loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..cache import cache_key, load_or_build
from ..config import GraphConfig


@dataclass
class UniquenessGraph:
    nodes: np.ndarray  # (N, 3) poses
    id_values: np.ndarray  # (I,) the distinct landmark ids, column order of A
    A: sp.csr_matrix  # (N, I) 1 where node n sees id i
    W: sp.csr_matrix  # (N, N) shared-id counts, zero diagonal

    def __post_init__(self):
        self.tree = cKDTree(self.nodes[:, :2])
        self.n_seen = np.asarray(self.A.sum(axis=1)).ravel()

    def neighbourhood(self, xy, radius: float) -> np.ndarray:
        return np.asarray(self.tree.query_ball_point(np.asarray(xy)[:2], radius), dtype=np.int64)


def id_incidence(sensor, poses, id_values) -> sp.csr_matrix:
    """Binary (N, I) matrix: pose n sees some landmark with id id_values[i]."""
    n, l = sensor.visible_pairs(poses)
    return incidence_matrix(n, sensor.lm_ids[l], len(poses), id_values)


def incidence_matrix(pose_idx, ids, n_poses, id_values) -> sp.csr_matrix:
    """Binary (n_poses, I) matrix from (pose, id) pairs; an id seen twice from a pose (two
    landmarks of one id) counts once: set semantics."""
    col = np.searchsorted(id_values, ids)
    A = sp.csr_matrix((np.ones(len(pose_idx)), (pose_idx, col)), shape=(n_poses, len(id_values)))
    A.sum_duplicates()
    A.data[:] = 1.0
    return A


def build_graph(world, sensor, cfg: GraphConfig, margin: float = 0.0, use_cache: bool = True) -> UniquenessGraph:
    """Sample cfg.n_nodes free poses (from cfg.seed), simulate their observations, W = A A^T.
    Cached on disk as .npz keyed by the world hash and the parameters."""
    id_values = np.unique(sensor.lm_ids)

    def build():
        rng = np.random.default_rng(cfg.seed)
        nodes = world.sample_free(cfg.n_nodes, rng=rng, margin=margin)
        A = id_incidence(sensor, nodes, id_values)
        W = (A @ A.T).tocsr()
        W.setdiag(0)
        W.eliminate_zeros()
        return {"nodes": nodes, "A_data": A.data, "A_indices": A.indices, "A_indptr": A.indptr,
                "W_data": W.data.astype(np.float32), "W_indices": W.indices, "W_indptr": W.indptr}

    key = cache_key("graph-v1", world.content_hash(), cfg.n_nodes, cfg.seed, margin)
    d = load_or_build("graph", key, build, enabled=use_cache)
    N, I = len(d["nodes"]), len(id_values)
    A = sp.csr_matrix((d["A_data"], d["A_indices"], d["A_indptr"]), shape=(N, I))
    W = sp.csr_matrix((d["W_data"], d["W_indices"], d["W_indptr"]), shape=(N, N))
    return UniquenessGraph(nodes=d["nodes"], id_values=id_values, A=A, W=W)
