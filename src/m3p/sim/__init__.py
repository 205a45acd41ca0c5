"""Simulation: the true robot and its world (SimEnv), the episode runner, the log, the metrics."""

from .env import SimEnv
from .runner import Episode, EpisodeOptions, run_episode

__all__ = ["SimEnv", "run_episode", "Episode", "EpisodeOptions"]
