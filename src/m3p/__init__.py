"""m3p: the Multi-Modal Motion Planner (M3P) for global localization of a lost robot.

Layers, each importing only those before it: geometry, errors, cache -> config, rng -> world,
models, planning -> belief -> agent -> sim -> bench, report, perf, viz -> cli.

On a robot: :class:`LocalizationAgent` (``step(detections, odometry, bumped) -> Command``).
In simulation: :func:`m3p.sim.run_episode`, or :class:`m3p.sim.SimEnv` with an agent.
"""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())  # the application configures logging

_EXPORTS = {"LocalizationAgent": "agent", "Detection": "agent", "Command": "agent", "Estimate": "agent",
            "load_world": "world", "LaserScan": "models.lidar"}
__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name):  # imported on first use: `m3p --help` need not load numpy and scipy
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'm3p' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
