"""A bumper contact as a measurement of where the robot is.

The bumper fired: the commanded step would have brought the robot's disc into a wall. A mode
that foresaw the contact (its moved mean within a margin of a wall) but put the wall a little
farther than the robot's radius is a little off: the truth is nearer that wall than its mean.
Each such mode is conditioned on the contact: with n the unit normal of the nearest wall at its
moved mean and c that pose's clearance, the truth's position satisfies
n . (x - mu) <= radius - c (the constraint linearised at the mean), and the Gaussian is
truncated to that half-plane (its moments matched). Without it, a path planned from the
uncorrected mean grazes the same wall at the same place after every back-off: a bump loop that
the kidnap detector cannot see, because a mode foresaw every bump (docs/design.md, *A bumper
contact*).
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr

CONTACT_STD = 0.005  # m: the contact's own uncertainty (the map's walls, the bumper's travel)
_H = 0.002  # m, the finite-difference step of the clearance's gradient
_LOG_SQRT_2PI = 0.5 * np.log(2 * np.pi)


def condition_on_contact(means, covs, moved, world):
    """(means, covs) of modes conditioned on a contact at their moved poses ``moved`` (M, 3);
    modes whose moved pose touches nothing nearby keep theirs (see the module docstring)."""
    c = world.clearance(moved)
    gx = world.clearance(moved + [_H, 0.0, 0.0]) - world.clearance(moved - [_H, 0.0, 0.0])
    gy = world.clearance(moved + [0.0, _H, 0.0]) - world.clearance(moved - [0.0, _H, 0.0])
    norm = np.hypot(gx, gy)
    ok = np.isfinite(c) & (norm > 1e-9)
    if not ok.any():
        return means, covs
    k = np.flatnonzero(ok)
    J = np.zeros((len(k), 3))  # toward the wall: the truth is at least (c - radius) nearer
    J[:, 0], J[:, 1] = -gx[k] / norm[k], -gy[k] / norm[k]
    P = covs[k]
    PJ = np.einsum("nab,nb->na", P, J)
    s = np.sqrt(np.einsum("na,na->n", J, PJ) + CONTACT_STD ** 2)
    alpha = (c[k] - world.robot_radius) / s  # J.x >= J.mu + (c - radius)
    lam = np.exp(-0.5 * alpha * alpha - _LOG_SQRT_2PI - log_ndtr(-alpha))  # phi(alpha) / (1 - Phi(alpha))
    out_m, out_P = means.copy(), covs.copy()
    out_m[k] = means[k] + PJ * (lam / s)[:, None]
    shrink = (lam * (lam - alpha) / (s * s))[:, None, None]
    P_new = P - shrink * PJ[:, :, None] * PJ[:, None, :]
    out_P[k] = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
    return out_m, out_P
