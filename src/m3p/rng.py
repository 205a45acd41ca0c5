"""One seed in, independent numpy Generator streams out.

Every stochastic piece of m3p takes a required keyword ``rng``; the streams are spawned
from one :class:`numpy.random.SeedSequence` so that e.g. adding sensor draws does not change
the motion noise, and the same seed gives the same episode in any process.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

STREAM_NAMES = ("start", "motion", "sensor", "planner", "faults")


@dataclass(frozen=True)
class Streams:
    """Named generators of one episode."""

    start: np.random.Generator
    motion: np.random.Generator
    sensor: np.random.Generator
    planner: np.random.Generator
    faults: np.random.Generator
    planner_seed: int  # an integer for OMPL's own RNG (seeded once per process)
    patrol: np.random.Generator  # the localized robot's errands (spawned after the others: they are unchanged)
    laser: np.random.Generator  # the lidar's noise (spawned after the errands)
    amcl: np.random.Generator  # the AMCL baseline's particles (spawned after the laser)


def make_streams(seed: int) -> Streams:
    """Spawn the episode's independent streams from ``seed`` (an int >= 0)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    ss = np.random.SeedSequence(int(seed))
    children = ss.spawn(len(STREAM_NAMES) + 1)
    gens = {name: np.random.Generator(np.random.PCG64(c)) for name, c in zip(STREAM_NAMES, children)}
    planner_seed = int(children[-1].generate_state(1, dtype=np.uint32)[0]) or 1
    patrol = np.random.Generator(np.random.PCG64(ss.spawn(1)[0]))
    laser = np.random.Generator(np.random.PCG64(ss.spawn(1)[0]))
    amcl = np.random.Generator(np.random.PCG64(ss.spawn(1)[0]))
    return Streams(planner_seed=planner_seed, patrol=patrol, laser=laser, amcl=amcl, **gens)
