"""m3p: the Multi-Modal Motion Planner (M3P) for global localization of a lost robot.

Data flows one way: world -> models -> belief -> planning -> sim -> cli / viz.
The one-call facade is :func:`m3p.sim.runner.run_episode`.
"""

__version__ = "0.1.0"
