"""Parameters from a file: ``m3p run/bench --config FILE`` (YAML or JSON, safely loaded).

The file is a mapping of sections (``tracker``, ``init``, ``graph``, ``planner``, ``scan``,
``detector``) to mappings of parameters, each a field of that section's dataclass in
:mod:`m3p.config`, e.g.::

    tracker: {likelihood_temper: 1.0}
    planner: {objective: entropy_rate, local_motions: true}

What it does not name keeps its default. Each value must have its default's type (an integer
where a float is expected is taken) and is validated as the dataclass validates it. The
sensor and the motion model are the world's own (its file's ``sensor`` and ``motion``), the
weight model and the time limit have their options (``--weight-model``, ``--max-time``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from .config import Config
from .errors import ConfigError

SECTIONS = ("tracker", "init", "graph", "planner", "detector", "scan", "amcl")
_KIND = {bool: "true or false", float: "a number", int: "an integer", str: "a string"}
BY_OPTION = {("tracker", "weight_model"): "--weight-model"}


def read_overrides(path) -> dict:
    """The overrides a file holds, checked against the dataclasses (ConfigError naming the
    file, the field and the problem)."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not YAML or JSON: {str(e).splitlines()[0]}") from None
    data = {} if data is None else data
    with_overrides(Config(), data, str(path))
    return data


def with_overrides(cfg: Config, overrides: dict, source: str = "config") -> Config:
    """``cfg`` with ``overrides`` ({section: {parameter: value}}) applied and validated."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"{source}: must be a mapping of sections ({', '.join(SECTIONS)})")
    for section, values in overrides.items():
        if section not in SECTIONS:
            why = ("the world's own: set it in the world file" if section in ("sensor", "motion")
                   else f"choose from {', '.join(SECTIONS)}")
            raise ConfigError(f"{source}: {section}: not a section here ({why})")
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: {section}: must be a mapping of parameters")
        cfg = dataclasses.replace(cfg, **{section: _section(getattr(cfg, section), section, values, source)})
    return cfg


def _section(obj, section: str, values: dict, source: str):
    known = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"{source}: {section}.{key}: unknown parameter")
        if (section, key) in BY_OPTION:
            raise ConfigError(f"{source}: {section}.{key}: set by the option {BY_OPTION[section, key]}")
        default = known[key]
        if not _fits(value, default):
            kind = _KIND.get(type(default), "a " + type(default).__name__)
            raise ConfigError(f"{source}: {section}.{key}: must be {kind}, got {value!r}")
    try:
        return dataclasses.replace(obj, **values)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def _fits(value, default) -> bool:
    """Whether ``value`` has the type of ``default`` (an integer passes for a float; a bool
    only for a bool)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(default, bool) and isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    return isinstance(value, type(default))


def canonical(overrides: dict | None) -> str | None:
    """One text per set of overrides (sorted, numbers as floats where the default is): what
    identifies it among a benchmark's episodes. None for no overrides."""
    if not overrides:
        return None
    cfg = Config()
    out = {}
    for section in sorted(overrides):
        obj = getattr(cfg, section)
        if overrides[section]:
            out[section] = {k: (float(v) if isinstance(getattr(obj, k), float) else v)
                            for k, v in sorted(overrides[section].items())}
    return json.dumps(out, sort_keys=True) if out else None
