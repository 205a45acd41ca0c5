"""On-disk cache of static precomputations (numpy .npz, never pickle), keyed by a hash of the
world and the parameters. Location: $M3P_CACHE_DIR, else ~/.cache/m3p. A file that cannot be
read, or whose stored key differs, is rebuilt, not trusted."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np


def cache_dir() -> Path:
    d = os.environ.get("M3P_CACHE_DIR")
    return Path(d) if d else Path.home() / ".cache" / "m3p"


def cache_key(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(repr(p).encode())
        h.update(b"\0")
    return h.hexdigest()[:24]


def load_or_build(kind: str, key: str, build, enabled: bool = True) -> dict:
    """Return the arrays cached under (kind, key), building and storing them if absent or bad."""
    path = cache_dir() / f"{kind}-{key}.npz"
    if enabled and path.exists():
        try:
            # our own handle: np.load leaves its file open when the archive is corrupt
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
            if str(data.pop("__key__", "")) == key:
                return data
        except Exception:  # corrupt or truncated: rebuild below
            pass
    data = build()
    if enabled:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, __key__=np.array(key), **data)
            os.replace(tmp, path)  # atomic: a crash never leaves a half-written cache
        except OSError:
            pass  # a read-only home is not an error: the cache is an optimisation
    return data
