"""What has been charged for each (mode, landmark): the accounts of a detection's visibility.

One latent pose error decides whether a landmark is in view at every scan, so a landmark
detected at every scan since its account opened is charged its visibility factor (pd /
p_detect) only where that falls below the smallest already charged (m3p.belief.step_kernel's
charges; docs/design.md, *Evidence*). An account closes when the landmark leaves the mode's
predicted view.

:class:`MissLedger` holds the accounts sparsely, as sorted keys ``mode * L + landmark`` (L the
number of landmarks) and the factor charged, so a prior of a million modes costs only the
pairs it predicts. ``mode`` is a flat mode index inside a batch step, or a mode id in a
belief; :meth:`remap` moves the accounts between the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MissLedger:
    keys: np.ndarray  # (K,) int64, sorted: mode * L + landmark
    pd: np.ndarray  # (K,) the smallest visibility factor already charged
    z: np.ndarray  # (K, 0): no observation is kept (kept as a column block for the ledger's operations)

    @staticmethod
    def empty() -> "MissLedger":
        return MissLedger(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 2)))

    def __len__(self):
        return len(self.keys)

    def lookup(self, keys):
        """(open (K,) bool, pd charged (K,), z charged (K, 2)) for each key; pd 0 where no
        account is open."""
        keys = np.asarray(keys, dtype=np.int64)
        if len(self.keys) == 0:
            return np.zeros(len(keys), dtype=bool), np.zeros(len(keys)), np.zeros((len(keys), 2))
        i = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        found = self.keys[i] == keys
        return found, np.where(found, self.pd[i], 0.0), np.where(found[:, None], self.z[i], 0.0)

    def remap(self, new_mode, n_landmarks: int) -> "MissLedger":
        """Accounts under new mode numbers: ``new_mode`` (array indexed by the old mode
        number) gives the new number, or -1 to close the mode's accounts."""
        if len(self.keys) == 0:
            return self
        L = int(n_landmarks)
        old = self.keys // L
        new_mode = np.asarray(new_mode, dtype=np.int64)
        inside = old < len(new_mode)
        m = np.where(inside, new_mode[np.minimum(old, len(new_mode) - 1)], -1)
        keep = m >= 0
        keys = m[keep] * L + self.keys[keep] % L
        order = np.argsort(keys, kind="stable")
        return MissLedger(keys[order], self.pd[keep][order], self.z[keep][order])

    def slice_modes(self, start: int, stop: int, n_landmarks: int) -> "MissLedger":
        """The accounts of modes start..stop-1, renumbered from 0 (a chunk of a large batch)."""
        L = int(n_landmarks)
        a, b = np.searchsorted(self.keys, [start * L, stop * L])
        return MissLedger(self.keys[a:b] - start * L, self.pd[a:b], self.z[a:b])

    def shift_modes(self, start: int, n_landmarks: int) -> "MissLedger":
        """The accounts with every mode number moved up by ``start`` (back from a chunk)."""
        return MissLedger(self.keys + int(start) * int(n_landmarks), self.pd, self.z)

    @staticmethod
    def concatenate(parts) -> "MissLedger":
        """Accounts of consecutive chunks (each sorted, the chunks in mode order) as one."""
        if not parts:
            return MissLedger.empty()
        return MissLedger(np.concatenate([p.keys for p in parts]), np.concatenate([p.pd for p in parts]),
                          np.concatenate([p.z for p in parts]))

    @staticmethod
    def of_pairs(keys, pd, z) -> "MissLedger":
        keys = np.asarray(keys, dtype=np.int64)
        order = np.argsort(keys, kind="stable")
        return MissLedger(keys[order], np.asarray(pd, dtype=float)[order], np.asarray(z, dtype=float)[order])

    def tile(self, copies: int, modes_per_copy: int, n_landmarks: int) -> "MissLedger":
        """The same accounts for each of ``copies`` mixtures of ``modes_per_copy`` modes
        (flat mode b * modes_per_copy + m), as the planner's rollouts start from one belief."""
        if len(self.keys) == 0 or copies == 0:
            return MissLedger.empty()
        L = int(n_landmarks)
        m, lm = self.keys // L, self.keys % L
        b = np.repeat(np.arange(copies), len(self.keys))
        keys = (b * modes_per_copy + np.tile(m, copies)) * L + np.tile(lm, copies)
        return MissLedger.of_pairs(keys, np.tile(self.pd, copies), np.tile(self.z, (copies, 1)))

    def take(self, idx, modes_per_mixture: int, n_landmarks: int) -> "MissLedger":
        """The accounts of mixtures ``idx`` (flat mode b * modes_per_mixture + m), renumbered
        as mixtures 0..len(idx)-1 in that order; a mixture taken twice is copied."""
        idx = np.asarray(idx, dtype=np.int64)
        if len(self.keys) == 0 or len(idx) == 0:
            return MissLedger.empty()
        span = int(modes_per_mixture) * int(n_landmarks)
        lo, hi = np.searchsorted(self.keys, idx * span), np.searchsorted(self.keys, (idx + 1) * span)
        cnt = hi - lo
        sel = np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))
        shift = np.repeat((np.arange(len(idx)) - idx) * span, cnt)
        return MissLedger(self.keys[sel] + shift, self.pd[sel], self.z[sel])


def id_to_position_map(ids) -> np.ndarray:
    """An array indexed by mode id giving the mode's position (-1 for ids not present)."""
    ids = np.asarray(ids, dtype=np.int64)
    out = np.full(int(ids.max()) + 1 if len(ids) else 0, -1, dtype=np.int64)
    out[ids] = np.arange(len(ids))
    return out
