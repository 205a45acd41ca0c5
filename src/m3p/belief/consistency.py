"""Does the belief still explain what the robot sees? The kidnap detector (issue 4).

A robot that was well localized and is then carried elsewhere keeps a confident belief that
misleads it; so does a tracker that lost the true hypothesis. Both show the same symptom: no
mode explains the scans any more. :class:`KidnapDetector` runs a CUSUM (Page's test) over the
per-scan consistency counts of :meth:`MultiHypothesisTracker.step` (see
:class:`m3p.config.DetectorConfig`) and says when to re-initialize global localization.
A second Page's test runs over bumper contacts that no mode predicted: scans that every wrong
mode explains (a room's look-alike) cannot outweigh it.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import DetectorConfig


class KidnapDetector:
    """Page's CUSUM tests over scans (and bumps) of the evidence no mode explains: fires when the
    belief has lost the truth (DetectorConfig)."""
    def __init__(self, cfg: DetectorConfig):
        self.cfg = cfg
        # log-likelihood ratio (lost vs tracking) of one unexplained and one explained item
        self.w_unexplained = math.log(cfg.p_lost / cfg.p_nominal)
        self.w_explained = math.log((1.0 - cfg.p_nominal) / (1.0 - cfg.p_lost))
        # of a bump that no mode predicted, and of one that some mode predicted
        self.w_surprise = math.log(cfg.p_lost / cfg.bump_surprise_nominal)
        self.w_foreseen = math.log((1.0 - cfg.p_lost) / (1.0 - cfg.bump_surprise_nominal))
        self.statistic = 0.0
        self.bump_statistic = 0.0
        self.cause = None  # what made the last alarm: "scans" or "bumps"

    def scan_score(self, n_matched, unexplained) -> float:
        """The scan's log-likelihood ratio for the mode that explains it best (arrays (M,))."""
        n_matched = np.asarray(n_matched, dtype=float)
        if n_matched.size == 0:
            return 0.0
        llr = self.w_unexplained * np.asarray(unexplained, dtype=float) - self.w_explained * n_matched
        return float(llr.min())

    def update(self, info, bump_foreseen: bool | None = None) -> bool:
        """Feed one tracker StepInfo and, where the bumper fired in that cycle, whether any mode
        predicted the contact; True when either test fires (both statistics then restart, and
        ``cause`` says which fired)."""
        if not self.cfg.enabled:
            return False
        if bump_foreseen is not None:
            w = self.w_foreseen if bump_foreseen else self.w_surprise
            self.bump_statistic = max(0.0, self.bump_statistic + w)
        if info.n_matched is not None:
            self.statistic = max(0.0, self.statistic + self.scan_score(info.n_matched, info.unexplained))
        fired = [c for c, s in (("scans", self.statistic), ("bumps", self.bump_statistic)) if s > self.cfg.threshold]
        if fired:
            self.statistic = self.bump_statistic = 0.0
            self.cause = fired[0]
            return True
        return False
