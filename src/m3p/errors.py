"""Exception hierarchy. Anything a user can cause derives from M3PError."""


class M3PError(Exception):
    """Base class of every error m3p raises on purpose."""


class WorldError(M3PError):
    """A world file or world description is malformed.

    The message names the file, the field and what was wrong, e.g.
    ``worlds/x.yaml: sensor.max_range must be > 0, got -1.0``.
    """


class ConfigError(M3PError):
    """A parameter or command-line option is out of its legal range."""


class PlanningError(M3PError):
    """A planning call could not produce a result (the M3P loop falls back, never exits)."""


class ScanError(M3PError):
    """A laser scan handed to m3p is malformed (the message names the field), e.g.
    ``LaserScan.angle_increment must be finite, got nan``."""
