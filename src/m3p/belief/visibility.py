"""Whether a mode sees a landmark: edge margins in its pose, and conditioning on what it saw.

A landmark is in view when three margins are positive: ``rmax - r`` (range), ``half_fov -
|bearing|`` (field of view) and, near an occluding wall end, the sideways distance from the
edge of the wall's shadow. Visibility is decided by the true geometry, not by the noisy
measurement, so what is uncertain about a margin is the mode's pose: linearised about the
predicted mean, margin ``g ~ N(m, J P J^T)``, and each edge may be soft by its own ``e``
(in view with probability ``Phi(g / e)``). Then P(in view of that edge) = ``Phi(kappa)``,
``kappa = m / sqrt(J P J^T + e^2)``, and the detection probability is ``pd = p_detect x the
product over edges``. The occlusion edge is located by the sensor's sideways test (the pose
and two points ``shift`` to either side) and located between them by bisection.

**Negative information as a state update.**
A mode that predicts a landmark near an edge and does not see it has learnt something about
its pose: it is probably on the side of the edge from which the landmark is out of view.
Charging ``log(1 - pd)`` and leaving the mode where it was, the next scan from the same view
charges the same miss again, and a still robot's scans of an empty wall prune a mode
centimetres from the truth. A miss has likelihood ``1 - pd``, a mixture of "in view but not
detected" (weight ``1 - c``, the mode unchanged) and "out of view" (weight
``c Phi(-kappa)``: the mode's Gaussian times the probit ``Phi(-g / e)``, whose moments are
closed-form), ``c`` the product of every factor but the limiting edge's. The mode becomes
that mixture's moment-matched Gaussian and is charged its normaliser. So the first miss moves
the mode away from the edge and narrows it across the edge; a repeated miss from the same
view finds a smaller ``pd`` and costs almost nothing; a landmark the mode is sure to see
(``kappa`` large) cannot move it, and each miss of it is charged nearly in full: independent
evidence, scan after scan. A detection does not condition the mode (its own measurement
update moves the mode to the observation; conditioning it again on "in view" at every scan of
a static view double-counts the constraint and drifts the mode inwards, an inconsistent filter).

Of the edges the one that limits visibility most (the smallest ``kappa``) is conditioned on.
Several pairs of one mode in one scan are applied one after another, each linearised at the
mode's updated mean.
"""

from __future__ import annotations

# a miss less likely than this to have been a detection does not move the mode (it costs under
# 0.02 nats and would move it by a small part of its std)
MIN_PD = 0.02
NO_EDGE = 1e6  # the margin of an edge that cannot limit a pair (no linear occlusion edge)
