"""The path controller (:class:`m3p.planning.policy.Controller`) as one compiled loop over rows.

Row by row: projection on the path's segments in a window around the progress, the look-ahead
points at one and three look-aheads, pure pursuit with turning in place (no faster than the
turn-rate limit allows on the arc to either point, so corners are slowed for before they are
reached), the final turn to the target's heading. ``rows`` maps each estimate to its path row,
so the rollouts need not gather the paths. Its independent check is the numpy controller of
``tests/reference.py``.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_scalar
from ..jit import njit


@njit(inline="always")
def _clip(x, lo, hi):
    """np.clip's operations: max with lo, then min with hi (a tie keeps the bound)."""
    x = x if x > lo else lo
    return x if x < hi else hi


@njit(inline="always")
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit
def _aim(ex, ey, eth, pts, s, total, r, progress, ahead):
    """Controller._aim for one row: heading error to the path point ``ahead`` past
    ``progress``, and its distance."""
    P = pts.shape[1]
    s_la = min(progress + ahead, total)
    n = 0
    for i in range(P):
        if s[r, i] <= s_la:
            n += 1
    j = min(max(n - 1, 0), P - 2)
    seg = max(s[r, j + 1] - s[r, j], 1e-12)
    f = _clip((s_la - s[r, j]) / seg, 0.0, 1.0)
    lax = pts[r, j, 0] + f * (pts[r, j + 1, 0] - pts[r, j, 0])
    lay = pts[r, j, 1] + f * (pts[r, j + 1, 1] - pts[r, j, 1])
    tx, ty = lax - ex, lay - ey
    d = math.hypot(tx, ty)
    e = wrap_scalar(math.atan2(ty, tx) - eth)
    if d < 1e-6:
        e = 0.0
    return e, max(d, 1e-6)


@njit
def _progress(ex, ey, pts, s, r, progress):
    """The arc length of the nearest point of the path's segments within the window
    [progress - 0.2, progress + 0.5], or progress where none is in it; never less."""
    best, s_best = np.inf, progress
    for j in range(pts.shape[1] - 1):
        ax, ay = pts[r, j, 0], pts[r, j, 1]
        dx, dy = pts[r, j + 1, 0] - ax, pts[r, j + 1, 1] - ay
        dd = max(dx * dx + dy * dy, 1e-12)
        t = _clip(((ex - ax) * dx + (ey - ay) * dy) / dd, 0.0, 1.0)
        dist = math.hypot(ex - (ax + t * dx), ey - (ay + t * dy))
        s_proj = s[r, j] + t * math.sqrt(dd)
        if not (s_proj >= progress - 0.2 and s[r, j] <= progress + 0.5):
            dist = np.inf
        if dist < best:
            best, s_best = dist, s_proj
    return max(progress, s_best)


@njit(nogil=True)
def control_rows(est, rows, pts, s, total, final_heading, progress, vmax, wmax, lookahead, k_head,
                 goal_tol, heading_tol, turn_in_place):
    """Controller.control for estimates est (B, 3) on path rows ``rows`` (B,) of the padded
    paths (pts (C, P, 2), s (C, P), total (C,), final_heading (C,)). Returns (u (B, 2),
    progress (B,), done (B,))."""
    B = est.shape[0]
    u = np.empty((B, 2))
    prog = np.empty(B)
    done = np.zeros(B, dtype=np.bool_)
    far = 3.0 * lookahead
    last = pts.shape[1] - 1
    for b in range(B):
        r = rows[b]
        ex, ey, eth = est[b, 0], est[b, 1], est[b, 2]
        p = _progress(ex, ey, pts, s, r, progress[b])
        e, d_la = _aim(ex, ey, eth, pts, s, total[r], r, p, lookahead)
        to_end = math.hypot(pts[r, last, 0] - ex, pts[r, last, 1] - ey)
        arrived = p >= total[r] - 0.05 and to_end < goal_tol
        remaining = max(total[r] - p, to_end)
        v = vmax * _clip(math.cos(e), 0.0, 1.0) * _clip(remaining / 0.25 + 0.2, 0.0, 1.0)
        kappa = 2.0 * math.sin(e) / d_la
        e_far, d_far = _aim(ex, ey, eth, pts, s, total[r], r, p, far)
        kappa_far = 2.0 * math.sin(e_far) / d_far
        v = min(v, wmax / max(max(abs(kappa), abs(kappa_far)), 1e-9))
        if abs(e) > turn_in_place:
            v = 0.0
        w = _clip(_sign(e) * max(abs(v * kappa), k_head * abs(e)), -wmax, wmax)
        eh = wrap_scalar(final_heading[r] - eth)
        if arrived:
            v = 0.0
            w = _clip(k_head * eh, -wmax, wmax)
            if abs(eh) < heading_tol:
                done[b] = True
                w = 0.0
        u[b, 0], u[b, 1] = v, w
        prog[b] = p
    return u, prog, done
