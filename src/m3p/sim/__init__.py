"""Simulation: the true robot and sensor, the episode runner, the episode log and its metrics."""

from .runner import run_episode, Episode, EpisodeOptions

__all__ = ["run_episode", "Episode", "EpisodeOptions"]
