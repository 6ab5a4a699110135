"""Similarity measures of PAPER.md sections 4 and 5 (pure functions, vectorised over library rows).

For now only the retrieval similarity ``S_ret`` (PAPER.md 5.2) and the body-feature distance used for
its tie-break. S1..S4, S_C, S_J, S and Q_c join this module later; each is a pure function of arrays.

All similarities are in [0, 1], 1 = identical.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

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
