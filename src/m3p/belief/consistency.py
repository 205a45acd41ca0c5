"""Does the belief still explain what the robot sees? The kidnap detector (issue 4).

A robot that was well localized and is then carried elsewhere keeps a confident belief that
misleads it; so does a tracker that lost the true hypothesis. Both show the same symptom: no
mode explains the scans any more. :class:`KidnapDetector` runs a CUSUM (Page's test) over the
per-scan consistency counts of :meth:`MultiHypothesisTracker.step` (see
:class:`m3p.config.DetectorConfig`) and says when to re-initialize global localization.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import DetectorConfig


class KidnapDetector:
    def __init__(self, cfg: DetectorConfig):
        self.cfg = cfg
        # log-likelihood ratio (lost vs tracking) of one unexplained and one explained item
        self.w_unexplained = math.log(cfg.p_lost / cfg.p_nominal)
        self.w_explained = math.log((1.0 - cfg.p_nominal) / (1.0 - cfg.p_lost))
        self.statistic = 0.0

    def scan_score(self, n_matched, unexplained) -> float:
        """The scan's log-likelihood ratio for the mode that explains it best (arrays (M,))."""
        n_matched = np.asarray(n_matched, dtype=float)
        if n_matched.size == 0:
            return 0.0
        llr = self.w_unexplained * np.asarray(unexplained, dtype=float) - self.w_explained * n_matched
        return float(llr.min())

    def update(self, info) -> bool:
        """Feed one tracker StepInfo; True when the test fires (the statistic then restarts)."""
        if not self.cfg.enabled or info.n_matched is None:
            return False
        self.statistic = max(0.0, self.statistic + self.scan_score(info.n_matched, info.unexplained))
        if self.statistic > self.cfg.threshold:
            self.statistic = 0.0
            return True
        return False
