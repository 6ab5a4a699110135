"""Gait events, contact, walking parameters per step and per trial (PAPER.md 5.1, docs/contracts.md).

Events (heel strike = landing, toe off = lift-off) by two methods:

- ``foot_height``: the paper's rule (6), ``|z_f - z0_f| <= delta1`` = foot on the ground, with the
  absolute value the printed text drops. It is applied to both shoe markers: the foot is on the ground
  while the heel *or* the toe marker is within delta1 of its own ground height ``z0_f`` (the standing
  height, or the trial's low percentile when the trial does not start standing), so the landing is the
  heel's arrival and the lift-off the toe's departure. Two successive ground contacts are separate steps
  only when the foot moved more than delta2 forward between them (the text's rule; the printed
  ``x(ti) - x(ti-1) <= delta2`` contradicts it). Crossing times are interpolated between frames.
- ``zeni``: Zeni et al. 2008: heel strike at each maximum of the heel's forward distance from the pelvis,
  toe off at each minimum of the toe's; forward = the pelvis's heading on the floor.

Parameters (contracts): per swing of a foot, its ``step_length_m`` (forward travel between the stances
before and after), ``step_height_m`` (the sole's highest clearance above its stance height),
``stride_time_s`` (lift-off to the same foot's next lift-off), ``speed_mps = step_length / stride_time``,
single and double support over that gait cycle and the duty ratio tS/tD.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from pipeline.config import param
from pipeline.human.body import Array, nan_median

EVENT_METHODS = ("foot_height", "zeni", "hybrid")
KINDS = ("heel_strike", "toe_off")


@dataclass(frozen=True)
class GaitConfig:
    """Gait-event detection and walking parameters (``[kinematics.gait]``)."""

    event_method: str = param("hybrid", choices=EVENT_METHODS,
                              doc="foot_height (the paper's eq. 6), zeni (Zeni et al. 2008), or hybrid (landing "
                                  "by the heel's arrival at its stance height, lift-off by Zeni)")
    delta1_m: float = param(0.02, unit="m", min=0.001, max=0.2,
                            doc="eq. (6): a shoe marker within this height of its ground height is on the ground")
    delta2_m: float = param(0.05, unit="m", min=0.0, max=2.0,
                            doc="two ground contacts are separate steps when the foot moved more than this forward")
    landing_delta_m: float = param(0.003, unit="m", min=0.0, max=0.05,
                                   doc="hybrid: landing when the heel is within this of its stance height")
    landing_window_s: float = param(0.1, unit="s", min=0.0, max=1.0,
                                    doc="hybrid: > 0 = landing at the heel's lowest point this long after the band crossing")
    liftoff_delta_m: float = param(0.01, unit="m", min=0.001, max=0.05,
                                   doc="hybrid, no Zeni extremum (standing start): lift-off when the toe rises this "
                                       "far above its lowest height of the stance")
    match_window_s: float = param(0.3, unit="s", min=0.0, max=2.0,
                                  doc="hybrid: a Zeni lift-off replaces the paper's rule's within this time "
                                      "(or within half the swing that rule sees, if longer)")
    ground_percentile: float = param(5.0, min=0.0, max=50.0,
                                     doc="ground height of a shoe marker when the trial has no standing start [%]")
    min_contact_s: float = param(0.08, unit="s", min=0.0, max=2.0, doc="shorter ground contacts are ignored")
    min_swing_s: float = param(0.1, unit="s", min=0.0, max=5.0, doc="shorter swings are ignored (zeni)")
    zeni_prominence_m: float = param(0.05, unit="m", min=0.0, max=1.0,
                                     doc="zeni: an extremum must stand out this much from its neighbours")
    standing_speed_mps: float = param(0.03, unit="m/s", min=0.0, max=0.5,
                                      doc="the pelvis and both feet slower than this = standing")
    min_standing_s: float = param(0.3, unit="s", min=0.0, max=10.0, doc="shortest standing calibration")
    steady_tolerance: float = param(0.1, min=0.0, max=1.0,
                                    doc="steady steps: length and stride time within this fraction of the medians")
    min_steps: int = param(2, min=1, max=100,
                           doc="fewer complete steps (swings with a stride time), both feet together -> not trusted")


@dataclass(frozen=True)
class Event:
    """A gait event: side ``l``/``r``, kind ``heel_strike``/``toe_off``, time [s]."""

    side: str
    kind: str
    time_s: float

    def as_dict(self) -> dict[str, object]:
        return {"side": self.side, "kind": self.kind, "time_s": self.time_s}


def smooth_speed(pos: Array, rate_hz: float, window_s: float = 0.1) -> Array:
    """Speed ``(N,)`` [m/s] of a trajectory ``(N, 3)``, central differences over ``window_s``."""
    k = max(1, int(round(window_s * rate_hz / 2)))
    v = np.full(len(pos), np.nan)
    if len(pos) > 2 * k:
        v[k:-k] = np.linalg.norm(pos[2 * k:] - pos[:-2 * k], axis=1) * rate_hz / (2 * k)
        v[:k], v[-k:] = v[k], v[-k - 1]
    return v


def standing_start(points: Sequence[Array], rate_hz: float, cfg: GaitConfig) -> Array:
    """``(N,)`` bool: the frames of the standing start (all points slower than the limit), or all False."""
    n = len(points[0])
    still = np.ones(n, bool)
    for p in points:
        sp = smooth_speed(p, rate_hz)
        still &= np.nan_to_num(sp, nan=np.inf) < cfg.standing_speed_mps
    out = np.zeros(n, bool)
    end = int(np.argmin(still)) if not still.all() else n
    if end / rate_hz >= cfg.min_standing_s:
        # keep clear of the first motion: the last 0.1 s before it may already lean into the step
        out[: max(1, end - int(0.1 * rate_hz))] = True
    return out


def _runs(mask: Array) -> list[tuple[int, int]]:
    """Runs of True as ``(start, stop)`` frame indices (stop exclusive)."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _crossing(t: Array, f: Array, i0: int, i1: int) -> float:
    """Time where ``f`` (band-excess: <= 0 inside) crosses 0 between frames ``i0`` and ``i1``."""
    if i0 < 0 or i1 >= len(f) or not (np.isfinite(f[i0]) and np.isfinite(f[i1])) or f[i0] == f[i1]:
        return float(t[max(0, min(i1, len(t) - 1))])
    a = f[i0] / (f[i0] - f[i1])
    return float(t[i0] + np.clip(a, 0.0, 1.0) * (t[i1] - t[i0]))


def ground_height(z: Array, standing: Array | None, percentile: float) -> float:
    """A shoe marker's height when on the ground [m]: standing median, else a low percentile."""
    if standing is not None and np.any(standing) and np.isfinite(z[standing]).any():
        return float(np.nanmedian(z[standing]))
    return float(np.nanpercentile(z, percentile))


def bridge_gaps(p: Array) -> Array:
    """``(N, 3)`` with NaN runs linearly bridged (ends held); all-NaN columns stay NaN."""
    out = np.array(p, float, copy=True)
    idx = np.arange(len(out))
    for k in range(out.shape[1]):
        ok = np.isfinite(out[:, k])
        if ok.any() and not ok.all():
            out[:, k] = np.interp(idx, idx[ok], out[ok, k])
    return out


def events_foot_height(
    t: Array,
    heel: Array | None,
    toe: Array | None,
    side: str,
    cfg: GaitConfig,
    *,
    standing: Array | None = None,
) -> tuple[list[Event], Array]:
    """Heel strikes and toe offs of one foot by the paper's rule (6); also the contact mask ``(N,)``.

    Args:
        t: ``(N,)`` times [s]; heel, toe: ``(N, 3)`` shoe marker trajectories [m] (either may be None).
    """
    if heel is None and toe is None:
        raise ValueError("needs a heel or a toe marker")
    # frames where a shoe marker was not seen (left NaN by clean): bridged for the contact rule, and no
    # event is placed in them (an unseen foot neither lands nor lifts as far as we know)
    unseen = np.zeros(len(t), bool)
    for m in (heel, toe):
        if m is not None:
            unseen |= ~np.isfinite(m).all(axis=1)
    heel, toe = (bridge_gaps(m) if m is not None else None for m in (heel, toe))
    markers = [m for m in (heel, toe) if m is not None]
    excess = []
    for m in markers:
        z0 = ground_height(m[:, 2], standing, cfg.ground_percentile)
        excess.append(np.abs(m[:, 2] - z0) - cfg.delta1_m)
    heel_ex = excess[0] if heel is not None else None
    toe_ex = excess[-1] if toe is not None else None
    ex_all = np.fmin.reduce(excess) if len(excess) > 1 else excess[0]
    contact = np.nan_to_num(ex_all, nan=np.inf) <= 0
    rate = 1.0 / float(np.median(np.diff(t)))
    fx = markers[0][:, 0]
    runs = [r for r in _runs(contact) if (r[1] - r[0]) / rate >= cfg.min_contact_s or r[0] == 0 or r[1] == len(t)]
    # merge contacts the foot did not travel between (a dip of the marker, not a step): delta2; and
    # contacts separated by less than a swing can last
    merged: list[list[int]] = []
    for r in runs:
        if merged:
            before = nan_median(fx[merged[-1][0]:merged[-1][1]])
            after = nan_median(fx[r[0]:r[1]])
            if not abs(after - before) > cfg.delta2_m or (r[0] - merged[-1][1]) / rate < cfg.min_swing_s:
                merged[-1][1] = r[1]
                continue
        merged.append([r[0], r[1]])
    contact = np.zeros(len(t), bool)
    events: list[Event] = []
    for a, b in merged:
        contact[a:b] = True
        if a > 0 and not unseen[max(0, a - 2):a + 2].any():
            f = heel_ex if heel_ex is not None else ex_all
            events.append(Event(side, "heel_strike", _crossing(t, f if f[a] <= 0 else ex_all, a - 1, a)))
        if b < len(t) and not unseen[max(0, b - 2):b + 2].any():
            f = toe_ex if toe_ex is not None else ex_all
            events.append(Event(side, "toe_off", _crossing(t, f if f[b - 1] <= 0 else ex_all, b - 1, b)))
    return events, contact


def _refine_peak(t: Array, f: Array, i: int) -> float:
    """Sub-frame time of a discrete extremum by a parabola through its neighbours."""
    if 0 < i < len(f) - 1 and np.isfinite(f[i - 1:i + 2]).all():
        den = f[i - 1] - 2 * f[i] + f[i + 1]
        if den != 0:
            d = 0.5 * (f[i - 1] - f[i + 1]) / den
            return float(t[i] + np.clip(d, -1, 1) * (t[1] - t[0]))
    return float(t[i])


def events_zeni(
    t: Array,
    heel: Array,
    toe: Array,
    pelvis_origin: Array,
    heading: Array,
    side: str,
    cfg: GaitConfig,
) -> list[Event]:
    """Heel strikes and toe offs of one foot by Zeni et al. 2008 (coordinate-based).

    Args:
        heel, toe, pelvis_origin: ``(N, 3)`` [m]; heading: ``(N, 2)`` the pelvis's forward direction on
            the floor (unit).
    """
    rate = 1.0 / float(np.median(np.diff(t)))
    dist = max(1, int(round(2 * cfg.min_swing_s * rate)))
    out: list[Event] = []
    for kind, m, sign in (("heel_strike", heel, 1.0), ("toe_off", toe, -1.0)):
        rel = np.einsum("ni,ni->n", (m - pelvis_origin)[:, :2], heading)
        f = np.where(np.isfinite(rel), rel, np.nan)
        fi = np.interp(np.arange(len(f)), np.flatnonzero(np.isfinite(f)), f[np.isfinite(f)]) \
            if np.isfinite(f).sum() > 2 else np.zeros_like(f)
        peaks, _ = find_peaks(sign * fi, distance=dist, prominence=cfg.zeni_prominence_m)
        seen = np.isfinite(f)
        out += [Event(side, kind, _refine_peak(t, sign * fi, int(i))) for i in peaks
                if seen[max(0, i - 2):i + 3].all()]
    return sorted(out, key=lambda e: e.time_s)


def refine_landings(t: Array, heel_z: Array, contact: Array, delta_m: float, *, window_s: float = 0.0,
                    search_s: float = 0.4) -> list[float]:
    """Landing times [s] from the heel's height, relative to *this stance's* lowest heel height.

    ``contact`` (the paper's rule) gives the stances; the heel's own minimum over each stance (and
    ``search_s`` before it) is its ground height there. The landing is where the heel comes within
    ``delta_m`` of it; with ``window_s`` > 0, the lowest heel point within ``window_s`` after that
    crossing (the heel stops descending when it strikes; a filtered track reaches the band early).
    """
    rate = 1.0 / float(np.median(np.diff(t)))
    out = []
    for a, b in _runs(contact):
        if a == 0:
            continue
        a0 = max(0, a - int(search_s * rate))
        seg = heel_z[a0:b]
        if not np.isfinite(seg).any():
            out.append(float(t[a]))
            continue
        i = a0 + int(np.nanargmin(seg))
        f = heel_z - heel_z[i] - delta_m
        j = i
        while j > a0 and not f[j] > 0:
            j -= 1
        tc = _crossing(t, -f, j, j + 1) if f[j] > 0 else float(t[a])
        if window_s > 0:
            k0 = j + 1
            k1 = min(b, k0 + max(2, int(round(window_s * rate))))
            w = heel_z[k0:k1]
            if np.isfinite(w).any():
                k = k0 + int(np.nanargmin(w))
                tc = max(tc, _refine_peak(t, -np.nan_to_num(heel_z, nan=np.inf), k))
        out.append(tc)
    return out


def _toe_rise(t: Array, toe_z: Array, t0: float, t1: float, delta_m: float) -> float:
    """Lift-off [s] where the toe first rises ``delta_m`` above its lowest height of the stance
    ``[t0, t1]`` (``t1`` = the paper's rule's lift-off, which is late: the band is 20 mm). Used where
    Zeni's criterion has no extremum: from a standing start the pelvis has not moved yet, so the toe is
    not behind it. The toe marker sits above and behind the toe tip, so it rises a few mm while the foot
    pivots about the tip before the tip leaves the floor (synth: 8 mm at 35 deg of pitch)."""
    idx = np.flatnonzero((t >= t0) & (t <= t1))
    if idx.size < 2 or not np.isfinite(toe_z[idx]).any():
        return t1
    i = int(idx[np.nanargmin(toe_z[idx])])
    f = toe_z - toe_z[i] - delta_m
    j = i
    while j < idx[-1] and not f[j + 1] > 0:
        j += 1
    return _crossing(t, f, j, j + 1) if j < idx[-1] else t1


def events_hybrid(
    t: Array,
    heel: Array,
    toe: Array,
    pelvis_origin: Array,
    heading: Array,
    side: str,
    cfg: GaitConfig,
    *,
    standing: Array | None = None,
) -> list[Event]:
    """Landings by the heel's arrival at its stance height (:func:`refine_landings`), lift-offs by Zeni's
    toe rule; the paper's rule (6) finds the stances both are matched to. A lift-off without a Zeni
    extremum near it (the first ones from a standing start) is where the toe rises
    ``cfg.liftoff_delta_m`` above its stance low (:func:`_toe_rise`), not the paper's rule's (late)."""
    coarse, contact = events_foot_height(t, heel, toe, side, cfg, standing=standing)
    zeni = events_zeni(t, heel, toe, pelvis_origin, heading, side, cfg)
    if not coarse:
        # the height rule saw no swing (a shoe marker that never leaves its band): Zeni alone
        return zeni
    landings = refine_landings(t, bridge_gaps(heel)[:, 2], contact, cfg.landing_delta_m,
                               window_s=cfg.landing_window_s)
    zeni_offs = [e.time_s for e in zeni if e.kind == "toe_off"]
    toe_z = bridge_gaps(toe)[:, 2]
    out = [Event(side, "heel_strike", x) for x in landings]
    strikes = [e.time_s for e in coarse if e.kind == "heel_strike"]
    for e in coarse:
        if e.kind != "toe_off":
            continue
        # Zeni's lift-off of this stance: between the stance's landing and the next one, and within
        # match_window_s of the paper's rule or in the first half of the swing that rule sees (in very
        # slow walking the toe leaves its height band long after it has left the floor)
        before = max((x for x in strikes if x < e.time_s), default=float(t[0]))
        after = min((x for x in strikes if x > e.time_s), default=float(t[-1]))
        reach = max(cfg.match_window_s, 0.5 * (after - e.time_s))
        near = [z for z in zeni_offs if before < z < after and abs(z - e.time_s) < reach]
        if near:
            out.append(Event(side, "toe_off", min(near, key=lambda z: abs(z - e.time_s))))
        else:
            out.append(Event(side, "toe_off", _toe_rise(t, toe_z, before, e.time_s, cfg.liftoff_delta_m)))
    return sorted(out, key=lambda e: e.time_s)


def contact_from_events(t: Array, events: Sequence[Event], side: str) -> Array:
    """``(N,)`` bool: on the ground from each heel strike to the next toe off (and before the first
    toe off when the trial starts in stance)."""
    ev = sorted((e for e in events if e.side == side), key=lambda e: e.time_s)
    contact = np.zeros(len(t), bool)
    for a, b in contact_intervals(ev, float(t[0]), float(t[-1])):
        contact |= (t >= a) & (t < b)
    return contact


def contact_intervals(events: Sequence[Event], t0: float, t1: float) -> list[tuple[float, float]]:
    """Ground-contact intervals [s] of one foot from its sorted events within ``[t0, t1]``."""
    out: list[tuple[float, float]] = []
    start: float | None = None
    first = True
    for e in events:
        if e.kind == "heel_strike":
            start = e.time_s
        elif e.kind == "toe_off":
            if start is not None:
                out.append((start, e.time_s))
            elif first:
                out.append((t0, e.time_s))
            start = None
        first = False
    if start is not None:
        out.append((start, t1))
    if not events:
        out.append((t0, t1))
    return out


def _measure(intervals: Sequence[tuple[float, float]], a: float, b: float) -> float:
    return float(sum(max(0.0, min(y, b) - max(x, a)) for x, y in intervals))


def _intersect(i1: Sequence[tuple[float, float]], i2: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    out = []
    for a, b in i1:
        for c, d in i2:
            lo, hi = max(a, c), min(b, d)
            if hi > lo:
                out.append((lo, hi))
    return out


@dataclass(frozen=True)
class Step:
    """One swing of one foot and its gait cycle's parameters (lengths [m], times [s])."""

    side: str
    start_s: float
    end_s: float
    step_length_m: float
    step_height_m: float
    stride_time_s: float
    speed_mps: float
    single_support_s: float
    double_support_s: float
    duty_ratio: float
    steady: bool = True
    heading_deg: float = float("nan")  # direction of the foot's own travel, stance to stance (world, 0 = +X)
    travel_m: float = float("nan")  # horizontal distance the foot travelled, stance to stance [m]

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def walking_steps(
    t: Array,
    events: Sequence[Event],
    sole: Mapping[str, Array],
    heading: Array | None = None,
) -> list[Step]:
    """Per-swing parameters of both feet.

    Args:
        t: ``(N,)`` [s]; events: both feet's events; sole: ``l``/``r`` -> ``(N, 3)`` sole centre [m];
        heading: ``(2,)`` walking direction on the floor (default +X).
    """
    head = np.array([1.0, 0.0]) if heading is None else np.asarray(heading, float)
    t0, t1 = float(t[0]), float(t[-1])
    by_side = {s: sorted((e for e in events if e.side == s), key=lambda e: e.time_s) for s in "lr"}
    contacts = {s: contact_intervals(by_side[s], t0, t1) for s in "lr"}
    both = _intersect(contacts["l"], contacts["r"])
    steps: list[Step] = []
    for s in "lr":
        ev = by_side[s]
        offs = [e.time_s for e in ev if e.kind == "toe_off"]
        ivs = contacts[s]
        for k, (x, _) in enumerate(ivs[:-1]):
            lift = ivs[k][1]
            land = ivs[k + 1][0]
            if lift not in offs:
                continue
            before = (t >= ivs[k][0]) & (t <= lift)
            after = (t >= land) & (t <= ivs[k + 1][1])
            swing = (t > lift) & (t < land)
            p0 = nan_median(sole[s][before], axis=0)
            p1 = nan_median(sole[s][after], axis=0)
            travel = (np.asarray(p1) - np.asarray(p0))[:2]
            length = float(np.dot(travel, head))
            zs = sole[s][swing, 2]
            height = float(np.max(zs[np.isfinite(zs)]) - p0[2]) if np.isfinite(zs).any() else float("nan")
            nxt = [o for o in offs if o > lift]
            stride = (nxt[0] - lift) if nxt else float("nan")
            if np.isfinite(stride):
                a, b = lift, lift + stride
                dbl = _measure(both, a, b)
                anyc = _measure(contacts["l"], a, b) + _measure(contacts["r"], a, b) - dbl
                single = anyc - dbl
            else:
                dbl = single = float("nan")
            steps.append(Step(
                side=s, start_s=lift, end_s=land, step_length_m=length, step_height_m=height,
                stride_time_s=stride, speed_mps=length / stride if np.isfinite(stride) else float("nan"),
                single_support_s=single, double_support_s=dbl,
                duty_ratio=single / dbl if np.isfinite(dbl) and dbl > 0 else float("nan"),
                heading_deg=float(np.degrees(np.arctan2(travel[1], travel[0]))),
                travel_m=float(np.hypot(travel[0], travel[1])),
            ))
    return sorted(steps, key=lambda st: st.start_s)


SUMMARY_KEYS = ("step_length_m", "step_height_m", "stride_time_s", "single_support_s", "double_support_s",
                "duty_ratio")


def mark_steady(steps: Sequence[Step], tolerance: float) -> list[Step]:
    """Flag the steps of steady walking: step length and stride time within ``tolerance`` (relative) of
    the trial's medians (the steps that start from and end in standing are not)."""
    full = [s for s in steps if np.isfinite(s.stride_time_s)]
    if not full:
        return list(steps)
    ml = float(np.median([s.step_length_m for s in full]))
    mt = float(np.median([s.stride_time_s for s in full]))
    out = []
    for s in steps:
        ok = (np.isfinite(s.stride_time_s) and abs(s.step_length_m - ml) <= tolerance * abs(ml)
              and abs(s.stride_time_s - mt) <= tolerance * mt)
        out.append(dataclasses.replace(s, steady=bool(ok)))
    return out


def summarise(steps: Sequence[Step]) -> tuple[dict[str, float], dict[str, float]]:
    """Trial summary (median over the steady steps, all steps if none is) and spread (IQR) of each parameter.

    ``speed_mps`` = median step length / median stride time (so speed = step length x step frequency
    holds exactly for the summary); ``cadence_steps_per_min`` = 120 / stride time.
    """
    summary: dict[str, float] = {}
    spread: dict[str, float] = {}
    steady = [s for s in steps if s.steady and np.isfinite(s.stride_time_s)]
    steps = steady or list(steps)
    for key in (*SUMMARY_KEYS, "speed_mps"):
        vals = np.array([getattr(s, key) for s in steps], float)
        vals = vals[np.isfinite(vals)]
        summary[key] = float(np.median(vals)) if vals.size else float("nan")
        spread[key] = float(np.subtract(*np.percentile(vals, [75, 25]))) if vals.size > 1 else float("nan")
    med_speed = summary["speed_mps"]
    summary["speed_mps"] = summary["step_length_m"] / summary["stride_time_s"] \
        if summary["stride_time_s"] > 0 else float("nan")
    summary["median_step_speed_mps"] = med_speed
    summary["cadence_steps_per_min"] = 120.0 / summary["stride_time_s"] if summary["stride_time_s"] > 0 else float("nan")
    spread["cadence_steps_per_min"] = float("nan")
    return summary, spread
