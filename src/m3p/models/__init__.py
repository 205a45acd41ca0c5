"""Motion and sensor models (paper V-A): objects handed to the tracker, planner and simulator."""

from .motion import UnicycleModel
from .sensor import LandmarkSensor, Detections

__all__ = ["UnicycleModel", "LandmarkSensor", "Detections"]
