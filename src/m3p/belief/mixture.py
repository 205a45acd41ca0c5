"""The Gaussian mixture belief b_k = sum_i w_i N(mu_i, Sigma_i), held as arrays."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import logsumexp

from ..geometry import wrap_angle, wrap_scalar
from ..jit import njit
from .close_pairs import close_pairs
from .misses import MissLedger


@dataclass
class GaussianMixtureBelief:
    """means (M, 3), covs (M, 3, 3), log_weights (M,) normalised in log space, beta (M,) the
    per-mode divergence time of Alg. 3 (s), ids (M,) stable integer labels for plots and logs."""

    means: np.ndarray
    covs: np.ndarray
    log_weights: np.ndarray
    beta: np.ndarray
    ids: np.ndarray = field(default=None)
    misses: MissLedger | None = None  # negative information charged so far, keyed by mode id

    def __post_init__(self):
        self.means = np.asarray(self.means, dtype=float).reshape(-1, 3).copy()
        self.means[:, 2] = wrap_angle(self.means[:, 2])
        M = len(self.means)
        self.covs = np.asarray(self.covs, dtype=float).reshape(M, 3, 3).copy()
        self.log_weights = np.asarray(self.log_weights, dtype=float).reshape(M).copy()
        self.beta = np.asarray(self.beta, dtype=float).reshape(M).copy()
        self.ids = np.arange(M) if self.ids is None else np.asarray(self.ids, dtype=np.int64).reshape(M).copy()
        if M:
            self.log_weights -= logsumexp(self.log_weights)

    @staticmethod
    def uniform(means, cov):
        means = np.asarray(means, dtype=float).reshape(-1, 3)
        M = len(means)
        return GaussianMixtureBelief(means, np.broadcast_to(cov, (M, 3, 3)), np.full(M, -np.log(max(M, 1))), np.zeros(M))

    @staticmethod
    def empty():
        return GaussianMixtureBelief(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0))

    def __len__(self):
        return len(self.means)

    @property
    def weights(self):
        """(M,) the mode weights, linear."""
        return np.exp(self.log_weights)

    def best(self) -> int:
        """The index of the heaviest mode."""
        return int(np.argmax(self.log_weights))

    def is_localized(self, threshold: float) -> bool:
        """Whether one mode holds at least ``threshold`` of the weight."""
        return len(self) >= 1 and float(np.exp(self.log_weights.max())) >= threshold

    def subset(self, keep):
        """The modes ``keep`` (a boolean mask or indices), weights renormalised, their accounts kept."""
        keep = np.asarray(keep)
        return GaussianMixtureBelief(self.means[keep], self.covs[keep], self.log_weights[keep], self.beta[keep],
                                     self.ids[keep], self.misses)

    def copy(self):
        """An independent copy."""
        return self.subset(np.arange(len(self)))

    def check_invariants(self, tol: float = 1e-6):
        """Raise AssertionError unless weights are finite and normalised and every covariance is
        symmetric positive definite (the belief checks itself; tests call this)."""
        assert np.all(np.isfinite(self.means)), "non-finite mean"
        assert np.all(np.isfinite(self.log_weights)), "non-finite weight"
        assert abs(np.exp(self.log_weights).sum() - 1.0) < 1e-6, "weights not normalised"
        assert np.allclose(self.covs, np.swapaxes(self.covs, 1, 2), atol=tol), "covariance not symmetric"
        assert np.all(np.linalg.eigvalsh(self.covs) > 0), "covariance not positive definite"


def merge_modes(means, covs, log_weights, beta, threshold: float, ids=None):
    """Merge modes whose squared Mahalanobis distance d^2 = r^T (P_i + P_j)^-1 r < threshold
    (r the pose residual, heading wrapped) by moment matching. Greedy: the heaviest mode absorbs
    its unmerged neighbours. Returns (means, covs, log_weights, beta, ids, n_merged)."""
    M = len(means)
    ids = np.arange(M) if ids is None else ids
    if M < 2 or threshold <= 0:
        return means, covs, log_weights, beta, ids, 0
    i, j = close_pairs(means, covs, threshold)
    if len(i) == 0:
        return means, covs, log_weights, beta, ids, 0
    order = np.argsort(-log_weights, kind="stable")
    rank = np.empty(M, dtype=np.int64)
    rank[order] = np.arange(M)
    # each pair points from the heavier mode to the lighter one
    first = rank[i] < rank[j]
    heavy, light = np.where(first, i, j), np.where(first, j, i)
    del i, j, first  # (a dense prior's pairs: tens of MB each)
    # greedy by weight: the heaviest mode absorbs its unabsorbed lighter neighbours, in weight
    # order; an absorbed mode goes to its heaviest leader neighbour
    owner = _greedy_owner(M, heavy, light, order, rank)
    groups = np.unique(owner)
    inv = np.searchsorted(groups, owner)
    lw_group = np.full(len(groups), -np.inf)
    np.logaddexp.at(lw_group, inv, log_weights)
    wn = np.exp(log_weights - lw_group[inv])  # weight within its group
    out_mu, out_P, out_beta = _group_moments(means, covs, beta, groups, inv, wn)
    return out_mu, out_P, lw_group, out_beta, ids[groups], int(M - len(groups))


@njit
def _greedy_owner(M, heavy, light, order, rank):
    """The sequential greedy: modes in weight order (``order``, heaviest first); one still
    undecided leads and absorbs its undecided lighter neighbours. O(modes + pairs), where the
    rounds take one pass over the pairs per round (hundreds of rounds on a dense prior)."""
    start = np.zeros(M + 1, dtype=np.int64)
    for e in range(heavy.shape[0]):
        start[heavy[e] + 1] += 1
    for m in range(M):
        start[m + 1] += start[m]
    fill = start[:-1].copy()
    nbr = np.empty(heavy.shape[0], dtype=np.int64)
    for e in range(heavy.shape[0]):
        nbr[fill[heavy[e]]] = light[e]
        fill[heavy[e]] += 1
    absorbed = np.zeros(M, dtype=np.bool_)
    owner = np.arange(M)
    for m in order:
        if absorbed[m]:
            continue
        for k in range(start[m], start[m + 1]):
            l = nbr[k]
            if not absorbed[l]:
                absorbed[l] = True
                owner[l] = m
    return owner


@njit
def _group_moments(means, covs, beta, groups, inv, wn):
    """:func:`_group_moments_numpy` as two loops over the modes in order (np.add.at's order, so
    the same sums), without its (M, 3, 3) temporaries (a dense prior has millions of modes)."""
    G = groups.shape[0]
    mean_d = np.zeros((G, 3))
    for m in range(means.shape[0]):
        g, r = inv[m], groups[inv[m]]
        mean_d[g, 0] += wn[m] * (means[m, 0] - means[r, 0])
        mean_d[g, 1] += wn[m] * (means[m, 1] - means[r, 1])
        mean_d[g, 2] += wn[m] * wrap_scalar(means[m, 2] - means[r, 2])
    out_mu = np.empty((G, 3))
    for g in range(G):
        for c in range(3):
            out_mu[g, c] = means[groups[g], c] + mean_d[g, c]
        out_mu[g, 2] = wrap_scalar(out_mu[g, 2])
    out_P = np.zeros((G, 3, 3))
    out_beta = np.zeros(G)
    dd = np.empty(3)
    for m in range(means.shape[0]):
        g = inv[m]
        dd[0] = means[m, 0] - out_mu[g, 0]
        dd[1] = means[m, 1] - out_mu[g, 1]
        dd[2] = wrap_scalar(means[m, 2] - out_mu[g, 2])
        for a in range(3):
            for b in range(3):
                out_P[g, a, b] += wn[m] * (covs[m, a, b] + dd[a] * dd[b])
        out_beta[g] += wn[m] * beta[m]
    for g in range(G):  # symmetrised as 0.5 (P + P^T); the diagonal is unchanged by it
        for a in range(3):
            for b in range(a + 1, 3):
                v = 0.5 * (out_P[g, a, b] + out_P[g, b, a])
                out_P[g, a, b] = v
                out_P[g, b, a] = v
    return out_mu, out_P, out_beta
