"""A temper set from what the scans show (``TrackerConfig.temper_model = "calibrated"``).

The likelihood temper is a hedge against what the models do not hold: at full strength the
scans localize the maze 30% sooner, but a robot that misses a fifth of its landmarks and sees
a false one every second (none of it modelled) then loses the true mode in one episode in
seven. The calibration measures how often the scans surprise the model: over recent scans,
the share of the evidence that the best-explaining mode cannot explain (expected detections
it missed, weighted by their probability of detection, and unmatched detections of map ids:
the kidnap detector's counts), against the share the model expects, ``1 - p_detect``. The
temper is their ratio, between ``likelihood_temper`` (its floor) and 1: full strength while
the scans are as surprising as modelled, the floor when they are several times more.

The counts decay by ``calibration_decay`` a scan (0.97: the last 30 scans or so weigh) and
start from ``calibration_prior`` items at the floor's rate, so a belief starts at the floor
and rises as the scans bear the model out (about a second of ordinary scans in the maze).
"""

from __future__ import annotations

import numpy as np


class TemperCalibration:
    """The running counts of one agent; :meth:`update` with each scan's StepInfo returns the
    temper for the next scan (and the planner's rollouts)."""

    def __init__(self, cfg):
        self.floor = float(cfg.likelihood_temper)
        self.nominal = 1.0 - float(cfg.p_detect)
        self.decay = float(cfg.calibration_decay)
        self.items = float(cfg.calibration_prior)
        self.unexplained = self.items * min(1.0, self.nominal / self.floor)
        self.temper = self.floor

    def update(self, info) -> float:
        """Count the scan of the mode that explains it best (most matched less unexplained)."""
        if info.n_matched is not None and len(info.n_matched):
            matched = np.asarray(info.n_matched, dtype=float)
            un = np.asarray(info.unexplained, dtype=float)
            k = int(np.argmax(matched - un))
            self.unexplained = self.decay * self.unexplained + float(un[k])
            self.items = self.decay * self.items + float(matched[k] + un[k])
        rate = self.unexplained / max(self.items, 1e-12)
        self.temper = float(min(1.0, max(self.floor, self.nominal / max(rate, 1e-12))))
        return self.temper
