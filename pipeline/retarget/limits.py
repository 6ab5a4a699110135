"""Joint angle and joint velocity limits (PAPER.md 3.2).

Angle limits, the paper's remedy (1): shift the centre of mass horizontally, which changes hip, knee
and ankle pitch together while the CoM velocity stays horizontal. For each interval [t1, t3] where a joint
leaves its range (extreme at t2) the pelvis is shifted by the smallest horizontal offset that brings
every joint inside its range at t2 (with a margin); the shift is held over [t1, t3] and ramps in and out
over ``ts`` on each side with a quintic (C2) profile, so angles and velocities from the IK stay
continuous over [t1 - ts, t3 + ts]. Forward/backward shifts fix pitch joints, sideways shifts roll joints.

:func:`replan_quintic` is the paper's joint-space re-planning of one joint (bring the extreme inside the
limit, re-plan [t1 - ts, t3 + ts] with quintic pieces keeping angle, velocity and acceleration
continuous), used where no CoM shift helps (and tested on its own).

Velocity limits: where |qdot| exceeds its limit the time between samples is increased until the velocity
equals the limit (times a safety factor), then every trajectory is re-interpolated on the uniform grid.
Positions are functions of the sample index, so the CoM height profile is kept; only time stretches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from pipeline.retarget.fit import smootherstep


@dataclass(frozen=True)
class Violation:
    """A sample interval [start, end] (inclusive) where one joint leaves its range; ``peak`` is the
    extreme sample, ``excess`` how far out it goes there [rad], ``side`` "upper" or "lower"."""

    joint: int
    start: int
    peak: int
    end: int
    side: str
    excess: float


def violations(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, /, *, tol: float = 0.0) -> list[Violation]:
    """Every interval where a column of ``q`` (N, J) leaves [lower - tol, upper + tol] (J,) [rad]."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if q.shape[0] == 1 and q.shape[1] != np.size(lower):
        q = q.T
    out: list[Violation] = []
    for j in range(q.shape[1]):
        for side, excess in (("upper", q[:, j] - upper[j]), ("lower", lower[j] - q[:, j])):
            bad = excess > tol
            if not bad.any():
                continue
            d = np.diff(np.concatenate([[0], bad.astype(int), [0]]))
            starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
            for a, b in zip(starts, ends, strict=True):
                pk = a + int(np.argmax(excess[a:b + 1]))
                out.append(Violation(j, int(a), int(pk), int(b), side, float(excess[pk])))
    return out


def quintic_coefficients(t0: float, t1: float, start: tuple[float, float, float],
                         end: tuple[float, float, float]) -> np.ndarray:
    """Quintic p(t) = sum c_k (t - t0)^k matching (position, velocity, acceleration) at t0 and t1."""
    h = t1 - t0
    m = np.array([
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 2, 0, 0, 0],
        [1, h, h**2, h**3, h**4, h**5],
        [0, 1, 2 * h, 3 * h**2, 4 * h**3, 5 * h**4],
        [0, 0, 2, 6 * h, 12 * h**2, 20 * h**3],
    ], dtype=float)
    return np.linalg.solve(m, np.array([*start, *end], dtype=float))


def _poly(c: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.polynomial.polynomial.polyval(x, c)


def replan_quintic(t: np.ndarray, q: np.ndarray, lower: float, upper: float, /, *, ts_s: float,
                   margin: float = 0.0) -> np.ndarray:
    """The paper's joint-space re-planning of one joint trajectory ``q`` (N,) [rad].

    For each violating interval [t1, t3] with extreme at t2: the value at t2 becomes the limit minus
    ``margin`` (velocity 0, acceleration 0: it is the extreme), and [t1 - ts, t2] and [t2, t3 + ts] are
    re-planned by quintics that match angle, velocity and acceleration of the original at the outer ends.
    Repeats (widening ts) while a re-planned piece still overshoots.
    """
    t = np.asarray(t, dtype=float)
    out = np.asarray(q, dtype=float).copy()
    dt = float(np.median(np.diff(t)))
    lo, hi = np.array([lower]), np.array([upper])
    for attempt in range(6):
        vs = violations(out[:, None], lo, hi)
        if not vs:
            break
        vel = np.gradient(out, dt)
        acc = np.gradient(vel, dt)
        ts = ts_s * (1.5 ** attempt)
        for v in vs:
            ia = max(0, int(np.searchsorted(t, t[v.start] - ts)))
            ib = min(t.size - 1, int(np.searchsorted(t, t[v.end] + ts)))
            ip = v.peak
            target = (upper - margin) if v.side == "upper" else (lower + margin)
            if ip <= ia or ip >= ib:
                out[max(ia, 0):ib + 1] = np.clip(out[max(ia, 0):ib + 1], lower + margin, upper - margin)
                continue
            c1 = quintic_coefficients(t[ia], t[ip], (out[ia], vel[ia], acc[ia]), (target, 0.0, 0.0))
            c2 = quintic_coefficients(t[ip], t[ib], (target, 0.0, 0.0), (out[ib], vel[ib], acc[ib]))
            out[ia:ip + 1] = _poly(c1, t[ia:ip + 1] - t[ia])
            out[ip:ib + 1] = _poly(c2, t[ip:ib + 1] - t[ip])
    return out


def shift_profile(t: np.ndarray, t1: float, t3: float, ts_s: float) -> np.ndarray:
    """0 -> 1 over [t1 - ts, t1], 1 on [t1, t3], 1 -> 0 over [t3, t3 + ts] (C2, quintic ramps)."""
    up = smootherstep((t - (t1 - ts_s)) / ts_s)
    down = 1.0 - smootherstep((t - t3) / ts_s)
    return np.minimum(up, down)


@dataclass
class LimitReport:
    """What the angle-limit step did: each interval fixed, by which shift [m]; what it could not fix."""

    shifts: list[dict[str, float | int | str]]
    unresolved: list[Violation]
    replanned: list[int]


def enforce_angle_limits(
    t: np.ndarray,
    pelvis: np.ndarray,
    ik: Callable[[np.ndarray, np.ndarray | None], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    /,
    *,
    pitch_joints: np.ndarray,
    ts_s: float,
    margin_rad: float,
    max_shift_m: float,
    n_candidates: int = 81,
    max_rounds: int = 4,
) -> tuple[np.ndarray, np.ndarray, LimitReport]:
    """The CoM-shift remedy for joint angle limits.

    Args:
        t: (N,) times [s]; pelvis: (N, 3) pelvis positions [m] (world).
        ik: ik(pelvis (M, 3), index (M,) or None) -> (M, J) joint angles [rad]; ``index`` selects the
            samples the pelvis rows belong to (None: all N).
        lower, upper: (J,) limits [rad]; pitch_joints: (J,) bool, True for pitch joints (fixed by a
            forward shift; the others by a sideways shift).
        ts_s: ramp time ts of the shift [s]; margin_rad: how far inside the limit the extreme is brought;
        max_shift_m: the largest shift tried.
    Returns: (pelvis (N, 3), q (N, J), report).
    """
    t = np.asarray(t, dtype=float)
    pelvis = np.asarray(pelvis, dtype=float).copy()
    q = ik(pelvis, None)
    shifts: list[dict[str, float | int | str]] = []
    lo_in, hi_in = lower + margin_rad, upper - margin_rad
    for _ in range(max_rounds):
        vs = violations(q, lower, upper)
        if not vs:
            break
        changed = False
        for v in sorted(vs, key=lambda v: -v.excess):
            if not (q[v.peak, v.joint] > upper[v.joint] or q[v.peak, v.joint] < lower[v.joint]):
                continue  # fixed by an earlier shift this round
            axis = 0 if pitch_joints[v.joint] else 1
            cand = np.linspace(-max_shift_m, max_shift_m, n_candidates)
            cand = cand[np.argsort(np.abs(cand))]
            trial = np.repeat(pelvis[v.peak][None, :], cand.size, axis=0)
            trial[:, axis] += cand
            try:
                qs = ik(trial, np.full(cand.size, v.peak))
            except Exception:  # noqa: BLE001 - unreachable candidates are just not usable
                qs = np.stack([_safe_ik(ik, row, v.peak, lower.size) for row in trial])
            ok = np.all((qs >= lo_in) & (qs <= hi_in), axis=1) & np.all(np.isfinite(qs), axis=1)
            if not ok.any():
                continue
            d = float(cand[int(np.argmax(ok))])
            prof = shift_profile(t, t[v.start], t[v.end], ts_s)
            new = pelvis.copy()
            new[:, axis] += d * prof
            try:
                q_new = ik(new, None)
            except Exception:  # noqa: BLE001 - a shift that makes another sample unreachable is refused
                continue
            pelvis, q = new, q_new
            changed = True
            shifts.append({"joint": v.joint, "t1_s": float(t[v.start]), "t2_s": float(t[v.peak]),
                           "t3_s": float(t[v.end]), "axis": "x" if axis == 0 else "y", "shift_m": d,
                           "excess_rad": v.excess})
        if not changed:
            break
    return pelvis, q, LimitReport(shifts, violations(q, lower, upper), [])


def _safe_ik(ik: Callable[[np.ndarray, np.ndarray | None], np.ndarray], row: np.ndarray, index: int,
             n_joints: int) -> np.ndarray:
    try:
        return ik(row[None, :], np.array([index]))[0]
    except Exception:  # noqa: BLE001
        return np.full(n_joints, np.nan)


# --------------------------------------------------------------------------------------------------------
# velocity limits


def time_stretch(t: np.ndarray, q: np.ndarray, vmax: np.ndarray, /, *, safety: float = 0.95,
                 smooth_s: float = 0.05) -> tuple[np.ndarray, float]:
    """New (non-uniform) sample times where every |qdot| <= safety * vmax (the paper's time stretching).

    Args:
        t: (N,) uniform times [s]; q: (N, J) [rad]; vmax: (J,) [rad/s].
        smooth_s: the stretch factor is widened (max filter) and smoothed over this window [s], so the
            time warp is smooth and the re-interpolated trajectories keep continuous velocities.
    Returns: (new times (N,) [s], largest stretch factor).
    """
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t)))
    vel = np.gradient(np.asarray(q, dtype=float), dt, axis=0)
    ratio = np.max(np.abs(vel) / (safety * np.asarray(vmax, dtype=float)), axis=1)
    r = np.maximum(ratio, 1.0)
    if r.max() <= 1.0:
        return t.copy(), 1.0
    w = max(1, int(round(smooth_s / dt)))
    r = maximum_filter1d(r, size=2 * w + 1, mode="nearest")
    r = uniform_filter1d(r, size=2 * w + 1, mode="nearest")
    r = np.maximum(r, 1.0)
    new = np.concatenate([[t[0]], t[0] + np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))])
    return new, float(r.max())


def resample_uniform(tau: np.ndarray, values: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Re-interpolate samples at times ``tau`` (N,) onto a uniform grid at ``rate_hz`` (cubic, C2)."""
    from scipy.interpolate import CubicSpline

    n = int(np.floor((tau[-1] - tau[0]) * rate_hz + 1e-9)) + 1
    grid = tau[0] + np.arange(n) / rate_hz
    spline = CubicSpline(tau, np.asarray(values, dtype=float), axis=0)
    return grid, spline(grid)
