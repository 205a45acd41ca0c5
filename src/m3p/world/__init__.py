"""Worlds: walls, obstacles, landmarks, bounds; the one loader of world files."""

from .world import World
from .loader import load_world, builtin_worlds, world_from_dict

__all__ = ["World", "load_world", "builtin_worlds", "world_from_dict"]
