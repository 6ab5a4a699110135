"""Flat-foot compensation (PAPER.md 3.3 and its note): the sole is flat whenever the foot is on the ground.

With theta_Delta the sole's angle to the ground (from the forward kinematics), the hip, knee and ankle
pitch corrections must satisfy the flat-sole constraint. In this project's convention every pitch axis is
+y and the foot orientation is ``Rz(hip_yaw) Rx(hip_roll) Ry(hip_pitch + knee + ankle_pitch) Rx(ankle_roll)``
(docs/contracts.md), so the sole pitch is the sum of the three pitch angles and the constraint reads

    s_3 dtheta_3 + s_4 dtheta_4 + s_5 dtheta_5 = -theta_Delta,    s_i = d(sole pitch) / d(theta_i) = +1

(the signs are derived from the forward kinematics by :func:`constraint_signs`, not assumed). The same
holds for roll with hip roll and ankle roll (at zero pitch sum the foot is ``Rz Rx(hip_roll + ankle_roll)``).

Shares: ``rule="margin"`` (default, the note's reading of the text): each joint takes a share proportional
to its margin to the limit it moves towards, so no joint leaves its range unless the total margin is
smaller than theta_Delta. ``rule="printed"``: the printed w_i = theta_Delta / min(|theta - min|, |theta -
max|) (the joint nearest its limit moves most), kept as an option; it can push a joint out of range.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

RULES = ("margin", "printed")


def shares(q: np.ndarray, delta: np.ndarray, lower: np.ndarray, upper: np.ndarray, /, *,
           signs: np.ndarray | None = None, rule: str = "margin") -> np.ndarray:
    """Corrections (N, K) [rad] of K joints with sum_i s_i dq_i = -delta for every sample.

    Args:
        q: (N, K) joint angles [rad]; delta: (N,) the tilt to remove [rad]; lower, upper: (K,) [rad];
        signs: (K,) the constraint coefficients s_i (default all +1).
        rule: "margin" or "printed" (see the module docstring).
    """
    q = np.asarray(q, dtype=float)
    delta = np.asarray(delta, dtype=float)
    k = q.shape[1]
    s = np.ones(k) if signs is None else np.asarray(signs, dtype=float)
    need = -delta  # what sum_i s_i dq_i must be
    direction = np.sign(need)[:, None] * s[None, :]  # which way each joint moves
    if rule == "margin":
        margin = np.where(direction >= 0, upper - q, q - lower)
        w = np.clip(margin, 0.0, None)
    elif rule == "printed":
        margin = np.minimum(np.abs(q - lower), np.abs(q - upper))
        w = np.abs(delta)[:, None] / np.maximum(margin, 1e-9)
    else:
        raise ValueError(f"unknown flat-foot rule {rule!r}; expected one of {', '.join(RULES)}")
    total = w.sum(axis=1, keepdims=True)
    frac = np.where(total > 0, w / np.where(total > 0, total, 1.0), 1.0 / k)
    # s_i dq_i = frac_i * need  ->  dq_i = frac_i * need / s_i
    return frac * need[:, None] / s[None, :]


def constraint_signs(sole_angle: Callable[[np.ndarray], np.ndarray], q0: np.ndarray, joints: list[int], *,
                     h: float = 1e-6) -> np.ndarray:
    """s_i = d(sole angle)/d(q_i) at the pose ``q0`` by central differences (+1 / -1, rounded).

    ``sole_angle(q (M, J)) -> (M,)`` is the sole pitch (or roll) from the forward kinematics.
    """
    q0 = np.asarray(q0, dtype=float)
    rows = []
    for j in joints:
        for sgn in (1.0, -1.0):
            r = q0.copy()
            r[j] += sgn * h
            rows.append(r)
    vals = np.asarray(sole_angle(np.stack(rows)))
    d = (vals[0::2] - vals[1::2]) / (2 * h)
    return np.sign(np.round(d, 3))


def compensate(q: np.ndarray, tilt: np.ndarray, contact: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               /, *, columns: list[int], signs: np.ndarray | None = None, rule: str = "margin",
               min_tilt_rad: float = 0.0) -> tuple[np.ndarray, int]:
    """Remove the sole ``tilt`` (N,) [rad] while ``contact`` (N,) is true by correcting ``columns`` of q.

    Args:
        q: (N, J) joint angles [rad]; lower, upper: (J,) limits [rad]; columns: the K joints that share
        the correction (e.g. hip pitch, knee, ankle pitch of one leg); min_tilt_rad: tilts smaller than
        this are left alone.
    The correction is exact on the contact samples and linearly interpolated across the swings between
    them (so the trajectory stays continuous).
    Returns: (corrected q (N, J), number of samples corrected).
    """
    q = np.asarray(q, dtype=float).copy()
    sel = np.asarray(contact, dtype=bool) & (np.abs(tilt) > min_tilt_rad)
    if not sel.any():
        return q, 0
    cols = np.asarray(columns)
    dq = shares(q[sel][:, cols], np.asarray(tilt)[sel], lower[cols], upper[cols], signs=signs, rule=rule)
    # continuous corrections: exact where the foot is down, interpolated across the swings between
    idx = np.flatnonzero(sel)
    every = np.arange(q.shape[0])
    for k, c in enumerate(cols):
        q[:, c] += np.interp(every, idx, dq[:, k])
    return q, int(sel.sum())
