"""Belief: the Gaussian mixture and the EKF multi-hypothesis tracker (paper V-B.4, Alg. 3)."""

from .mixture import GaussianMixtureBelief, merge_modes
from .tracker import MultiHypothesisTracker, StepInfo

__all__ = ["GaussianMixtureBelief", "MultiHypothesisTracker", "StepInfo", "merge_modes"]
