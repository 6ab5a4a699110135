"""Similarity measures of PAPER.md sections 4 and 5 (pure functions, vectorised over library rows).

Section 4 (robot vs human motion): the Cartesian similarities S1 (step length), S2 (step height), S3
(period), S4 (duty ratio tS/tD), their weighted sum S_C, the joint similarity S_J and the total S.
Section 5.2: the retrieval similarity ``S_ret`` and the body-feature distance of its tie-break.
Section 5.3: the joint angle distance ``Q_c`` that picks the splice point.

All similarities are in [0, 1], 1 = identical. Where the paper's printed form is ill-defined (PAPER.md
notes), the documented variant is the default and the printed form stays reachable:

- S1, S2 sum ``|x_Ri - x_Hi| / x_Ri`` over the steps i, so they fall as a trial gets longer: the default
  reduction is the *mean* over the steps (``reduction="sum"`` is the printed form).
- S_J is printed for one instant: the sum over the joints j of the range-normalised differences. Over a
  trajectory the default takes the *mean over time* of that per-instant sum (``reduction="sum"`` sums over
  time as well, the analogue of the printed S1).
- Q_c divides by theta_i, which explodes near 0 rad: the default normalises by the joint's range
  ``theta_max - theta_min`` (``normalise="printed"`` divides by theta_i; 0/0 counts as 0, x/0 as inf).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.config import param

# body features in the library index (the person's, from kinematics), used by the tie-break
BODY_FEATURES: tuple[str, ...] = (
    "height_m",
    "leg_length_m",
    "thigh_length_m",
    "shank_length_m",
    "ankle_height_m",
    "hip_spacing_m",
    "ankle_spacing_m",
)


def check_retrieval_weights(weights: Sequence[float], *, tol: float = 1e-9) -> tuple[float, float, float]:
    """Validate the S_ret weights (a1, a2, a3): each in [0, 1], sum 1, a3 > a1 and a3 > a2.

    Raises:
        ValueError: naming the rule that is broken and the values found.
    """
    if len(weights) != 3:
        raise ValueError(f"expected three weights (a1, a2, a3), found {len(weights)}")
    a1, a2, a3 = (float(w) for w in weights)
    if min(a1, a2, a3) < 0.0 or max(a1, a2, a3) > 1.0:
        raise ValueError(f"weights must each lie in [0, 1], found {a1}, {a2}, {a3}")
    if abs(a1 + a2 + a3 - 1.0) > tol:
        raise ValueError(f"weights must sum to 1, found {a1} + {a2} + {a3} = {a1 + a2 + a3}")
    if not (a3 > a1 and a3 > a2):
        raise ValueError(f"speed weight a3 must exceed a1 and a2 (PAPER.md 5.2), found {a1}, {a2}, {a3}")
    return a1, a2, a3


def _term(stored: NDArray[np.float64], target: float) -> NDArray[np.float64]:
    """1 / (1 + |stored - target| / stored): the paper's relative-closeness term."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 1.0 / (1.0 + np.abs(stored - target) / stored)
    # a non-positive or missing stored value cannot be compared: it scores 0, never ranks first
    return np.where(np.isfinite(out) & (stored > 0), out, 0.0)


def s_ret(
    step_length_m: ArrayLike,
    period_s: ArrayLike,
    speed_mps: ArrayLike,
    /,
    *,
    target_step_length_m: float,
    target_period_s: float,
    target_speed_mps: float,
    weights: Sequence[float],
) -> NDArray[np.float64]:
    """Retrieval similarity S_ret of library samples to a target walk (PAPER.md 5.2).

    ``S_ret = a1 / (1 + |l_j - l'| / l_j) + a2 / (1 + |T_j - T'| / T_j) + a3 / (1 + |V_j - V'| / V_j)``;
    the differences are relative to the *stored* sample's value, as printed.

    Args:
        step_length_m: (N,) stored step lengths l_j [m].
        period_s: (N,) stored walking periods T_j [s].
        speed_mps: (N,) stored speeds V_j [m/s].
        target_step_length_m: target step length l'_H [m].
        target_period_s: target period T'_H [s].
        target_speed_mps: target speed V'_H [m/s].
        weights: (a1, a2, a3), validated by :func:`check_retrieval_weights`.

    Returns:
        (N,) S_ret in [0, 1]; 1 = identical parameters. A stored value <= 0 or NaN contributes 0.
    """
    a1, a2, a3 = check_retrieval_weights(weights)
    lj = np.asarray(step_length_m, dtype=np.float64)
    tj = np.asarray(period_s, dtype=np.float64)
    vj = np.asarray(speed_mps, dtype=np.float64)
    return (
        a1 * _term(lj, float(target_step_length_m))
        + a2 * _term(tj, float(target_period_s))
        + a3 * _term(vj, float(target_speed_mps))
    )


def body_distance(
    features: Mapping[str, ArrayLike],
    target: Mapping[str, float],
) -> NDArray[np.float64]:
    """Distance of stored body features to a person's: RMS of relative differences over the given features.

    ``d = sqrt(mean_k ((f_jk - f_k) / f_k)^2)`` over the features ``k`` present in ``target`` (a
    person's height alone, or all seven): dimensionless, so metres of height and of hip spacing weigh
    alike. Used to break S_ret ties (PAPER.md 5.2: "the sample whose body features are closest").

    Args:
        features: feature name -> (N,) stored values [m].
        target: feature name -> the person's value [m] (> 0); features absent here are ignored.

    Returns:
        (N,) distances >= 0; all zeros when ``target`` is empty; NaN stored values count as +inf.
    """
    keys = [k for k in target if target[k] is not None]
    n = len(np.asarray(next(iter(features.values())))) if features else 0
    if not keys:
        return np.zeros(n)
    rel = []
    for k in keys:
        t = float(target[k])  # type: ignore[arg-type]
        if not t > 0:
            raise ValueError(f"body feature {k} must be > 0, found {t}")
        if k not in features:
            raise ValueError(f"body feature {k} is not in the library index")
        rel.append((np.asarray(features[k], dtype=np.float64) - t) / t)
    d = np.sqrt(np.mean(np.square(np.vstack(rel)), axis=0))
    return np.where(np.isfinite(d), d, np.inf)


def rank_with_ties(
    score: ArrayLike,
    tie_key: ArrayLike,
    *,
    tie_tolerance: float,
    top_k: int | None = None,
) -> NDArray[np.int64]:
    """Order rows by ``score`` (descending); rows within ``tie_tolerance`` of a group's best are tied and
    ordered by ``tie_key`` (ascending), then by row position (stable).

    Groups are formed greedily from the top: the best remaining score anchors a group holding every
    remaining row whose score is >= anchor - tie_tolerance.

    Args:
        score: (N,) similarity, larger is better.
        tie_key: (N,) tie-break, smaller is better (body distance).
        tie_tolerance: scores closer than this count as equal (>= 0).
        top_k: only the first ``top_k`` positions are needed (None = all).

    Returns:
        (min(N, top_k),) row positions, best first.
    """
    s = np.asarray(score, dtype=np.float64)
    key = np.asarray(tie_key, dtype=np.float64)
    n = s.size
    k = n if top_k is None else min(int(top_k), n)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    if k < n // 4:
        # only rows scoring within the tolerance of the k-th best can reach the first k positions
        kth = -np.partition(-s, k - 1)[k - 1]
        cand = np.flatnonzero(s >= kth - tie_tolerance)
        order = cand[np.argsort(-s[cand], kind="stable")]
    else:
        order = np.argsort(-s, kind="stable")
    n = order.size
    s_sorted = s[order]
    out: list[NDArray[np.int64]] = []
    start, got = 0, 0
    while got < k and start < n:
        # the group: sorted positions start..end-1 whose score is within tolerance of the anchor
        end = int(np.searchsorted(-s_sorted, -(s_sorted[start] - tie_tolerance), side="right"))
        end = max(end, start + 1)
        grp = order[start:end]
        grp = grp[np.lexsort((grp, key[grp]))]
        out.append(grp)
        got += grp.size
        start = end
    if not out:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate(out)[:k].astype(np.int64)


# ------------------------------------------------------------------------------------ section 4
REDUCTIONS = ("mean", "sum")


def _reduce(values: NDArray[np.float64], reduction: str, axis: int | None = None) -> NDArray[np.float64] | float:
    if reduction == "mean":
        return np.mean(values, axis=axis)
    if reduction == "sum":
        return np.sum(values, axis=axis)
    raise ValueError(f"reduction must be one of {', '.join(REDUCTIONS)}, found {reduction!r}")


def _step_similarity(robot: ArrayLike, human: ArrayLike, reduction: str, what: str) -> float:
    r = np.atleast_1d(np.asarray(robot, dtype=np.float64))
    h = np.atleast_1d(np.asarray(human, dtype=np.float64))
    if r.shape != h.shape or r.ndim != 1 or r.size == 0:
        raise ValueError(f"{what}: robot and human need the same number (>= 1) of steps, found {r.shape} and {h.shape}")
    if not np.all(r > 0):
        raise ValueError(f"{what}: robot values must be > 0 (they divide), found {r.tolist()}")
    return float(1.0 / (1.0 + _reduce(np.abs(r - h) / r, reduction)))


def s1_step_length(robot_m: ArrayLike, human_m: ArrayLike, /, *, reduction: str = "mean") -> float:
    """S1 = 1 / (1 + R_i |l_Ri - l_Hi| / l_Ri): step-length similarity over steps i (PAPER.md 4).

    Args:
        robot_m: (n,) robot step lengths l_Ri [m] (> 0).
        human_m: (n,) the person's matching step lengths l_Hi [m].
        reduction: R over the steps: "mean" (default, independent of the trial's length) or "sum" (printed).
    """
    return _step_similarity(robot_m, human_m, reduction, "S1")


def s2_step_height(robot_m: ArrayLike, human_m: ArrayLike, /, *, reduction: str = "mean") -> float:
    """S2 = 1 / (1 + R_i |h_Ri - h_Hi| / h_Ri): step-height similarity (PAPER.md 4); as :func:`s1_step_length`."""
    return _step_similarity(robot_m, human_m, reduction, "S2")


def s3_period(robot_s: float, human_s: float, /) -> float:
    """S3 = (1 + |T_R - T_H| / T_R)^-1: walking-period similarity (PAPER.md 4). T_R > 0 [s]."""
    return _step_similarity([robot_s], [human_s], "sum", "S3")


def s4_duty_ratio(robot: float, human: float, /) -> float:
    """S4 = (1 + |D_R - D_H| / D_R)^-1 with D = tS / tD, the duty ratio (PAPER.md 4). D_R > 0."""
    return _step_similarity([robot], [human], "sum", "S4")


def check_unit_weights(weights: Sequence[float], *, n: int, what: str, tol: float = 1e-9) -> tuple[float, ...]:
    """Validate weights: ``n`` of them, each in [0, 1], summing to 1. Raises ValueError naming ``what``."""
    if len(weights) != n:
        raise ValueError(f"{what}: expected {n} weights, found {len(weights)}")
    w = tuple(float(x) for x in weights)
    if min(w) < 0.0 or max(w) > 1.0:
        raise ValueError(f"{what}: weights must each lie in [0, 1], found {list(w)}")
    if abs(sum(w) - 1.0) > tol:
        raise ValueError(f"{what}: weights must sum to 1, found {' + '.join(map(str, w))} = {sum(w)}")
    return w


def s_c(s: Sequence[float], beta: Sequence[float], /) -> float:
    """S_C = sum_i beta_i S_i over S1..S4 (PAPER.md 4); beta_i in [0, 1], sum 1."""
    b = check_unit_weights(beta, n=4, what="S_C beta")
    if len(s) != 4:
        raise ValueError(f"S_C needs the four similarities S1..S4, found {len(s)}")
    return float(np.dot(b, np.asarray(s, dtype=np.float64)))


def _check_fraction(x: float, name: str) -> float:
    x = float(x)
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], found {x}")
    return x


def s_j(
    theta_robot: ArrayLike,
    theta_human: ArrayLike,
    thetadot_robot: ArrayLike,
    thetadot_human: ArrayLike,
    /,
    *,
    angle_range: ArrayLike,
    velocity_range: ArrayLike,
    lam: float,
    reduction: str = "mean",
) -> float:
    """Joint similarity S_J (PAPER.md 4).

    ``S_J = lam / (1 + R_t sum_j |theta_Rj - theta_Hj| / range_j)
          + (1 - lam) / (1 + R_t sum_j |thetadot_Rj - thetadot_Hj| / vrange_j)``

    Args:
        theta_robot, theta_human: (N, m) or (m,) joint angles [rad] of the m robot joints at N instants.
        thetadot_robot, thetadot_human: the same shapes, joint velocities [rad/s].
        angle_range: (m,) theta_max - theta_min of each robot joint [rad] (> 0).
        velocity_range: (m,) thetadot_max - thetadot_min [rad/s] (> 0; twice a symmetric limit).
        lam: lambda in [0, 1], the share of the angle term.
        reduction: R_t over the instants: "mean" (default) or "sum".
    """
    lam = _check_fraction(lam, "lambda")
    tr, th = np.atleast_2d(np.asarray(theta_robot, float)), np.atleast_2d(np.asarray(theta_human, float))
    vr, vh = np.atleast_2d(np.asarray(thetadot_robot, float)), np.atleast_2d(np.asarray(thetadot_human, float))
    ar, vrange = np.asarray(angle_range, float), np.asarray(velocity_range, float)
    if not (tr.shape == th.shape == vr.shape == vh.shape) or tr.shape[-1] != ar.size or ar.size != vrange.size:
        raise ValueError(f"S_J: shapes differ: {tr.shape}, {th.shape}, {vr.shape}, {vh.shape}, ranges {ar.shape}")
    if not (np.all(ar > 0) and np.all(vrange > 0)):
        raise ValueError("S_J: joint ranges must be > 0")
    da = _reduce(np.sum(np.abs(tr - th) / ar, axis=1), reduction)
    dv = _reduce(np.sum(np.abs(vr - vh) / vrange, axis=1), reduction)
    return float(lam / (1.0 + da) + (1.0 - lam) / (1.0 + dv))


def s_total(s_cartesian: float, s_joint: float, /, *, alpha: float) -> float:
    """S = alpha S_C + (1 - alpha) S_J (PAPER.md 4); alpha in [0, 1]."""
    a = _check_fraction(alpha, "alpha")
    return float(a * s_cartesian + (1.0 - a) * s_joint)


# ------------------------------------------------------------------------------------ section 5.3
QC_NORMALISATIONS = ("range", "printed")


def q_c(
    theta: ArrayLike,
    theta_ref: ArrayLike,
    /,
    *,
    weights: ArrayLike,
    joint_range: ArrayLike | None = None,
    normalise: str = "range",
) -> NDArray[np.float64]:
    """Joint angle distance Q_c of candidate postures to a reference posture (PAPER.md 5.3); 0 = identical.

    ``Q_c = sum_i w_ci ((theta_i - theta'_i) / d_i)^2`` with ``d_i = theta_max,i - theta_min,i`` (default,
    "range") or ``d_i = theta_i`` (the printed form, "printed": 0/0 counts as 0, x/0 as +inf).

    Args:
        theta: (N, m) or (m,) candidate postures theta [rad].
        theta_ref: (m,) or (N, m) the posture to match theta' [rad].
        weights: (m,) w_ci in [0, 1].
        joint_range: (m,) theta_max - theta_min [rad] (> 0); needed for "range".
        normalise: "range" or "printed".

    Returns:
        (N,) Q_c (a (1,) array for a single posture).
    """
    th = np.atleast_2d(np.asarray(theta, dtype=np.float64))
    ref = np.asarray(theta_ref, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if w.size != th.shape[1] or np.broadcast_shapes(th.shape, np.atleast_2d(ref).shape) != th.shape:
        raise ValueError(f"Q_c: {th.shape[1]} joints but {w.size} weights / reference {ref.shape}")
    if np.any(w < 0) or np.any(w > 1):
        raise ValueError(f"Q_c: weights must lie in [0, 1], found {w.tolist()}")
    diff = th - ref
    if normalise == "range":
        if joint_range is None:
            raise ValueError("Q_c: normalise='range' needs joint_range")
        d = np.asarray(joint_range, dtype=np.float64)
        if d.size != w.size or not np.all(d > 0):
            raise ValueError("Q_c: joint_range must hold one value > 0 per joint")
        rel = diff / d
    elif normalise == "printed":
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(diff == 0.0, 0.0, diff / th)
        rel = np.where(np.isfinite(rel), rel, np.inf)
    else:
        raise ValueError(f"Q_c: normalise must be one of {', '.join(QC_NORMALISATIONS)}, found {normalise!r}")
    with np.errstate(invalid="ignore"):
        return np.sum(np.where(w > 0, w * rel**2, 0.0), axis=1)


def s_ret_pair(
    current: Mapping[str, float],
    new: Mapping[str, float],
    /,
    *,
    weights: Sequence[float],
) -> float:
    """S_(f-1): the S_ret form between two samples (the current one as the stored side, PAPER.md 5.2).

    Both mappings hold ``step_length_m``, ``period_s``, ``speed_mps``. Identical samples give 1.
    """
    return float(s_ret([current["step_length_m"]], [current["period_s"]], [current["speed_mps"]],
                       target_step_length_m=new["step_length_m"], target_period_s=new["period_s"],
                       target_speed_mps=new["speed_mps"], weights=weights)[0])


# ------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class SimilarityConfig:
    """``[similarity]`` of configs/pipeline.toml: the weights and variants of PAPER.md sections 4 and 5.3."""

    beta1_step_length: float = param(0.25, min=0.0, max=1.0, doc="S_C weight of S1 (step length)")
    beta2_step_height: float = param(0.25, min=0.0, max=1.0, doc="S_C weight of S2 (step height)")
    beta3_period: float = param(0.25, min=0.0, max=1.0, doc="S_C weight of S3 (period)")
    beta4_duty_ratio: float = param(0.25, min=0.0, max=1.0, doc="S_C weight of S4 (tS/tD)")
    lambda_angle: float = param(0.5, min=0.0, max=1.0, doc="S_J share of the angle term (1 - lambda: velocity)")
    alpha_cartesian: float = param(0.5, min=0.0, max=1.0, doc="S share of S_C (1 - alpha: S_J)")
    step_reduction: str = param("mean", choices=REDUCTIONS, doc="S1, S2 over the steps: mean | sum (printed)")
    time_reduction: str = param("mean", choices=REDUCTIONS, doc="S_J over time: mean | sum")
    qc_normalise: str = param("range", choices=QC_NORMALISATIONS,
                              doc="Q_c: divide by the joint range | by theta_i (printed)")
    qc_weights: tuple[float, ...] = param((1.0, 1.0, 1.0, 1.0, 1.0, 1.0), min=0.0, max=1.0,
                                          doc="w_ci per joint type: hip yaw, roll, pitch, knee, ankle pitch, roll")

    @property
    def beta(self) -> tuple[float, float, float, float]:
        return (self.beta1_step_length, self.beta2_step_height, self.beta3_period, self.beta4_duty_ratio)

    def validate(self) -> None:
        check_unit_weights(self.beta, n=4, what="beta1..beta4")
        if len(self.qc_weights) != 6:
            raise ValueError(f"qc_weights needs 6 values (one per joint type), found {len(self.qc_weights)}")
