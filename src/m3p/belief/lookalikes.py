"""The map's look-alikes of a localization, and the certificate of an answer against them.

A belief that has pruned down to one mode may have pruned the truth on evidence that says
nothing about which room the robot is in: how well two look-alike places explain the same
detections differs by a few nats of approximation error (a pose a few centimetres or degrees
off), scan after scan. So the modes of the initialization's first belief small enough to track
(``MAX_PLACES``; the agent takes them before its turn in place), the places of the map that
the first scans could not tell apart, are kept apart from the belief: each is tracked on its own
with the same scans and odometry (the tracker's step, a mixture of one mode each, never pruned
or merged; from a small cloud of poses about it, since the initialization's mode may be off by
more than its covariance says), and for the last ``WINDOW`` scans each keeps the evidence it
cannot explain: predicted landmarks it was sure to see and did not, and detections of map ids it
cannot match (the kidnap detector's counts). Those tell places apart; the residuals of
detections that both explain do not. The certificate of the belief's heaviest mode: its margin
is, against every place elsewhere, the log-odds of the items that place could not explain and
the winner's place could, over the recent scans; it is certified when the smallest reaches
``CERTIFIED_NATS``. An item is worth log((1 - p) / p) nats, p the share of items a hypothesis
holding the truth still fails to explain (DetectorConfig.p_nominal, set to cover misses,
clutter and excess noise: 0.25, 1.1 nats an item), so that a robot whose detector misses and
invents more than the model says is not certified on a few chance items.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..geometry import pose_residual
from .misses import MissLedger

WINDOW = 100  # scans (10 s at the models' 10 Hz): the evidence the certificate weighs
CERTIFIED_NATS = math.log(100.0)  # the winner 100 times likelier than each look-alike
SAME_PLACE_D2 = 16.0  # squared Mahalanobis distance (3 dof, 99.9%) within which two poses are one place
# each place is tracked from a cloud of poses about the initialization's mode, as its mode may be
# off by more than its covariance says (the prior's grid); the place's evidence is its best member's
CLOUD_SHIFT = 0.05  # m: members this far off in +-x and +-y
CLOUD_TURN = 0.05  # rad: members at -5 ... +5 times this in heading
MAX_PLACES = 64  # the heaviest of the initialization's modes kept as places (a floor's cost bound)
# the places see with soft edges at least the cloud's offsets wide: a landmark within that of an
# edge of a place's view (range, field of view, a wall's shadow) neither counts as surely missed
# nor leaves its detection unexplained, as a place's pose may be that far off (maze seed 19 with
# 1.5x noise: the true place 2 cm off saw a corner occlude a detected marker, 10 scans running)


class LookAlikes:
    """The look-alike places of ``belief``'s modes (the initialization's: its 64 heaviest at
    most), tracked from now on."""

    def __init__(self, belief, p_nominal: float = 0.25):
        keep = np.argsort(-belief.log_weights, kind="stable")[:MAX_PLACES]
        belief = belief.subset(np.sort(keep))
        turns = np.column_stack([np.zeros((11, 2)), np.arange(-5, 6) * CLOUD_TURN])
        shifts = CLOUD_SHIFT * np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
        offsets = np.concatenate([turns, shifts])
        M, K = len(belief), len(offsets)
        self.n_places = M
        self.place = np.repeat(np.arange(M), K)  # each member's place
        self.means = (belief.means[:, None, :] + offsets[None]).reshape(-1, 3)
        self.covs = np.repeat(belief.covs, K, axis=0)
        self.beta = np.zeros(M * K)
        self.misses: MissLedger | None = None
        self._tracker = None  # the places' tracker: the agent's, with the soft edges above
        self.unexplained = np.zeros((WINDOW, M * K))  # (scan slot, member) items it could not explain
        self.scans = 0
        self.item_nats = math.log((1.0 - p_nominal) / p_nominal)
        # a place's mode id, where it joins a belief: above every id of the initialization's belief
        self.id_base = int(belief.ids.max()) + 1 if len(belief) else 0

    def __len__(self):
        return self.n_places

    def step(self, tracker, u, dt: float, substeps: int, det, scan=None):
        """Move every look-alike by control u for ``substeps`` sub-steps of ``dt`` s and update it
        with the scan ``det`` (and the laser's ``scan``, (ranges, angles), where there is one), as
        the agent's belief is; keep what each could not explain of it."""
        M = len(self.means)
        if M == 0:
            return
        u = np.asarray(u, dtype=float)
        means, covs = self.means, self.covs
        tracker = self._tolerant(tracker)
        for _ in range(substeps - 1):
            means, covs = tracker.predict(means, covs, u, dt=dt)
        accounts = self.misses if tracker.keeps_accounts else None
        m, P, lw, bt, _, aux = tracker.step_batch(
            means[:, None], covs[:, None], np.zeros((M, 1)), self.beta[:, None], np.ones((M, 1), dtype=bool),
            np.broadcast_to(u, (M, 2)), np.broadcast_to(det.ids, (M, len(det.ids))),
            np.broadcast_to(det.z, (M, len(det.ids), 2)), temper=1.0, dt=dt, misses=accounts, finish=False,
            scans=None if scan is None else (np.broadcast_to(scan[0], (M, len(scan[0]))), scan[1]))
        self.means, self.covs, self.beta = m[:, 0], P[:, 0], bt[:, 0]
        self.misses = aux["misses"] if tracker.keeps_accounts else None
        un = aux["unexplained"][:, 0]
        if "scan_items" in aux:  # a laser's items, as the scans that tell the places apart
            li = aux["scan_items"][:, 0]
            un = un - li + tracker.scan_model.telling(li, len(scan[0]))
        self.unexplained[self.scans % WINDOW] = un
        self.scans += 1

    def _tolerant(self, tracker):
        """``tracker`` with its view's soft edges at least the places' cloud wide (made once)."""
        if self._tracker is None or self._tracker.sensor is not tracker.sensor:
            c = tracker.cfg
            cfg = replace(c, edge_range=max(c.edge_range, CLOUD_SHIFT), edge_bearing=max(c.edge_bearing, CLOUD_TURN),
                          edge_occlusion=max(c.edge_occlusion, CLOUD_SHIFT))
            self._tracker = type(tracker)(tracker.motion, tracker.sensor, cfg, tracker.scan_model)
        return self._tracker

    def margin(self, mean, cov) -> float:
        """The smallest log-odds (nats) of the place at the pose ``mean`` (covariance ``cov``)
        against each place elsewhere, from what each could not explain of the recent scans:
        +inf where there is no other place, -inf where none is at that pose."""
        if len(self.means) == 0:
            return -math.inf
        here = self._here(mean, cov)
        if not here.any():
            return -math.inf
        if here.all():
            return math.inf
        _, items = self._best_members()
        return float(self.item_nats * (items[~here].min() - items[here].min()))

    def open_places(self, belief):
        """The places that no mode of ``belief`` stands at and that the recent scans have not told
        from its heaviest mode's place (log-odds below ``CERTIFIED_NATS``), as modes of a belief:
        (K, 3) poses, (K, 3, 3) covariances, (K,) log-odds against the heaviest mode (nats) and
        (K,) their ids (``id_base`` + place)."""
        none = (np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros(0, dtype=np.int64))
        if len(self.means) == 0 or len(belief) == 0:
            return none
        first, items = self._best_members()
        k = belief.best()
        here = self._here(belief.means[k], belief.covs[k])
        ref = items[here].min() if here.any() else items.min()
        odds = self.item_nats * (items - ref)
        cand = np.flatnonzero(~here & (odds < CERTIFIED_NATS) & ~np.isin(self.id_base + np.arange(self.n_places),
                                                                         belief.ids))
        keep = cand[~self._near_any(cand, belief.means, belief.covs)]
        keep = keep[self._distinct(first[keep], odds[keep])]
        m = first[keep]
        return self.means[m], self.covs[m], odds[keep], self.id_base + keep

    def _distinct(self, members, odds) -> np.ndarray:
        """(K,) indices of ``members`` at distinct poses: of two at one place the likelier
        (fewer items; the lower index on a tie) stays."""
        return distinct_places(self.means[members], self.covs[members], odds)

    def _near_any(self, places, means, covs) -> np.ndarray:
        """(len(places),) whether a member of each of ``places`` is at one of the poses ``means`` (M, 3)."""
        members = np.flatnonzero(np.isin(self.place, places))
        d = pose_residual(self.means[members, None, :], means[None, :, :])  # (members, M, 3)
        d2 = np.einsum("nma,nmab,nmb->nm", d, np.linalg.inv(self.covs[members, None] + covs[None]), d)
        return np.isin(places, self.place[members[(d2 < SAME_PLACE_D2).any(axis=1)]])

    def _best_members(self):
        """(places,) each place's member with the fewest unexplained items over the recent scans,
        and (places,) those items."""
        total = self.unexplained[:min(self.scans, WINDOW)].sum(axis=0)
        order = np.lexsort((total, self.place))  # by place, fewest items first
        first = order[np.searchsorted(self.place[order], np.arange(self.n_places))]
        return first, total[first]

    def _here(self, mean, cov) -> np.ndarray:
        """(places,) whether a member of each place is at the pose ``mean``."""
        d = pose_residual(self.means, mean)
        d2 = np.einsum("na,nab,nb->n", d, np.linalg.inv(self.covs + cov), d)
        here = np.zeros(self.n_places, dtype=bool)
        here[self.place[d2 < SAME_PLACE_D2]] = True
        return here

    def place_keys(self, means, covs, ids) -> np.ndarray:
        """(M,) the labels of hypotheses (poses ``means`` (M, 3), ``ids``) that stay while two
        places at one pose trade which stands for it: a place's (``id_base`` + place) is
        ``id_base`` + the lowest place at its pose; every other id is its own."""
        keys = np.asarray(ids).copy()
        at = np.flatnonzero((keys >= self.id_base) & (keys < self.id_base + self.n_places))
        if len(at) == 0:
            return keys
        P = covs[at]
        d = pose_residual(self.means[None, :, :], means[at, None, :])  # (places asked, members, 3)
        # a squared Mahalanobis distance is at least |d|^2 over the covariance's trace: only the
        # pairs within that bound are tested exactly
        bound = SAME_PLACE_D2 * (np.trace(P, axis1=1, axis2=2)[:, None] + np.trace(self.covs, axis1=1, axis2=2))
        m, n = np.nonzero(np.einsum("mna,mna->mn", d, d) < bound)
        dd = d[m, n]
        near = np.einsum("ka,kab,kb->k", dd, np.linalg.inv(self.covs[n] + P[m]), dd) < SAME_PLACE_D2
        lowest = keys[at] - self.id_base  # its own place, where the test finds none
        np.minimum.at(lowest, m[near], self.place[n[near]])
        keys[at] = self.id_base + lowest
        return keys

    def elsewhere(self, mean, cov) -> np.ndarray:
        """(K, 3) the places that are not at the pose ``mean`` (each its best member's pose): the
        places the certificate tests."""
        if len(self.means) == 0:
            return np.zeros((0, 3))
        first, _ = self._best_members()
        return self.means[first[~self._here(mean, cov)]]


def distinct_places(means, covs, cost) -> np.ndarray:
    """(K,) sorted indices of the poses ``means`` (N, 3) (covariances ``covs``) at distinct places:
    of two within ``SAME_PLACE_D2`` the one of lower ``cost`` (the lower index on a tie) stays."""
    order = np.argsort(cost, kind="stable")
    mu, P = means[order], covs[order]
    d = pose_residual(mu[:, None], mu[None])
    d2 = np.einsum("ija,ijab,ijb->ij", d, np.linalg.inv(P[:, None] + P[None]), d)
    kept = []
    for a in range(len(order)):  # (a handful of places)
        if not any(d2[a, b] < SAME_PLACE_D2 for b in kept):
            kept.append(a)
    return np.sort(order[kept])
