"""The IK guide term Δq of the dynamic action selection (paper §4.3, SPEC §4).

Written in plain Python on the 3 x 6 Jacobian PyBullet returns: for matrices this small,
numpy's per-call overhead costs more than the arithmetic (this runs every env step).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def dls_step(
    jacobian: Sequence[Sequence[float]], error: Sequence[float], damping: float
) -> list[float]:
    """Damped least squares for a 3 x 6 Jacobian: Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e.

    Args:
        jacobian: positional Jacobian, 3 rows of 6 (m/rad).
        error: p_target − p_ee (m).
        damping: λ (m); keeps Δq bounded near singularities.
    """
    # Unrolled on purpose: this runs every env step and loops cost more than the maths.
    (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5), (c0, c1, c2, c3, c4, c5) = jacobian
    lam2 = damping * damping
    # M = J Jᵀ + λ² I (symmetric); solve M x = e by cofactors.
    m00 = a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3 + a4 * a4 + a5 * a5 + lam2
    m01 = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3 + a4 * b4 + a5 * b5
    m02 = a0 * c0 + a1 * c1 + a2 * c2 + a3 * c3 + a4 * c4 + a5 * c5
    m11 = b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3 + b4 * b4 + b5 * b5 + lam2
    m12 = b0 * c0 + b1 * c1 + b2 * c2 + b3 * c3 + b4 * c4 + b5 * c5
    m22 = c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4 + c5 * c5 + lam2
    k00, k01, k02 = m11 * m22 - m12 * m12, m02 * m12 - m01 * m22, m01 * m12 - m02 * m11
    k11, k12, k22 = m00 * m22 - m02 * m02, m01 * m02 - m00 * m12, m00 * m11 - m01 * m01
    det = m00 * k00 + m01 * k01 + m02 * k02
    if det <= 1e-18:  # only possible with damping 0 at a singularity
        return [0.0] * 6
    e0, e1, e2 = error
    x0 = (k00 * e0 + k01 * e1 + k02 * e2) / det
    x1 = (k01 * e0 + k11 * e1 + k12 * e2) / det
    x2 = (k02 * e0 + k12 * e1 + k22 * e2) / det
    return [
        a0 * x0 + b0 * x1 + c0 * x2,
        a1 * x0 + b1 * x1 + c1 * x2,
        a2 * x0 + b2 * x1 + c2 * x2,
        a3 * x0 + b3 * x1 + c3 * x2,
        a4 * x0 + b4 * x1 + c4 * x2,
        a5 * x0 + b5 * x1 + c5 * x2,
    ]


def guide_action(
    jacobian: Sequence[Sequence[float]],
    p_ee: Sequence[float],
    p_target: Sequence[float],
    dt: float,
    velocity_limits: Sequence[float],
    gain: float,
    damping: float,
) -> np.ndarray:
    """Δq as a normalised action for one env step: gain · Δq / (dt · v_max), in [-1, 1].

    An over-long action is scaled down as a whole (by its largest component), not clipped
    per joint: that stays in [-1, 1]^6 and keeps the Jacobian's direction, so the
    end-effector still heads straight at the target while the joints are speed-limited.
    Returns float32 (6,).
    """
    err = (p_target[0] - p_ee[0], p_target[1] - p_ee[1], p_target[2] - p_ee[2])
    dq = dls_step(jacobian, err, damping)
    k = gain / dt
    a = [k * x / v for x, v in zip(dq, velocity_limits)]  # noqa: B905  (both length 6)
    peak = max(max(a), -min(a))
    if peak > 1.0:
        a = [x / peak for x in a]
    return np.array(a, dtype=np.float32)
