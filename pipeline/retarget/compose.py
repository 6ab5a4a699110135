"""Composing a robot walking sample: the footstep plan, foot trajectories, ZMP reference and phases.

Like the paper's example (PAPER.md 6): stand, squat to the walking height, accelerating steps, the
person's steady cycles (scaled), decelerating steps and a closing step, stand up. The CoM is planned
later from the ZMP reference built here (preview control over the whole footstep plan gives the
accelerating and decelerating CoM by itself).

Everything here is geometry on a time grid; no robot model. Sole positions are the centre of the sole
(the point under the foot) in the world frame [m], z = 0 on the floor; soles are flat (zero roll, pitch,
yaw) whenever the foot is on the ground.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.retarget.fit import smootherstep

PHASES = ("squat", "accelerate", "steady", "decelerate", "stand")
SIDES = ("l", "r")


def other(side: str) -> str:
    return "r" if side == "l" else "l"


# --------------------------------------------------------------------------------------------------------
# The person's swings


@dataclass(frozen=True)
class HumanSwing:
    """One swing of one foot of the person, from lift-off to landing.

    start/end: (3,) sole centre at lift-off / landing [m]; other_end: (3,) the stance foot's sole centre
    at landing; height_m: peak clearance above the straight line between lift-off and landing heights;
    progress/lift: forward progress (0 -> 1) and clearance (0 -> 1 -> 0, peak 1) on a uniform grid of
    the normalised swing time u in [0, 1]; ds_before_s: double support before the lift-off [s].
    """

    side: str
    lift_s: float
    land_s: float
    start: np.ndarray
    end: np.ndarray
    other_end: np.ndarray
    height_m: float
    progress: np.ndarray
    lift: np.ndarray
    ds_before_s: float


def _edges(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of lift-offs (contact True -> False: first False sample) and landings (first True)."""
    c = np.asarray(contact, dtype=bool)
    d = np.diff(c.astype(int))
    return np.flatnonzero(d == -1) + 1, np.flatnonzero(d == 1) + 1


def human_swings(
    t: np.ndarray,
    soles: dict[str, np.ndarray],
    contacts: dict[str, np.ndarray],
    /,
    *,
    n_shape: int = 101,
) -> list[HumanSwing]:
    """Every complete swing (lift-off and landing inside the record) of both feet, in time order.

    Args:
        t: (N,) times [s]; soles: side -> (N, 3) sole centres [m]; contacts: side -> (N,) bool.
        n_shape: samples of the normalised swing shapes.
    """
    t = np.asarray(t, dtype=float)
    swings: list[HumanSwing] = []
    lands_all: dict[str, np.ndarray] = {}
    for side in SIDES:
        lands_all[side] = _edges(contacts[side])[1]
    for side in SIDES:
        lifts, lands = _edges(contacts[side])
        sole = np.asarray(soles[side], dtype=float)
        osole = np.asarray(soles[other(side)], dtype=float)
        for i0 in lifts:
            later = lands[lands > i0]
            if later.size == 0:
                continue
            i1 = int(later[0])
            a, b = int(i0) - 1, i1  # last contact sample before, first contact sample after
            if a < 0 or b >= t.size:
                continue
            seg = sole[a:b + 1]
            # a swing is usable only where its own sole and the other (stance) sole were both seen
            if not (np.all(np.isfinite(seg)) and np.all(np.isfinite(osole[b]))):
                continue
            u_raw = (t[a:b + 1] - t[a]) / (t[b] - t[a])
            u = np.linspace(0.0, 1.0, n_shape)
            dx = seg[-1, 0] - seg[0, 0]
            prog = np.interp(u, u_raw, (seg[:, 0] - seg[0, 0]) / dx) if abs(dx) > 1e-6 else u.copy()
            base = seg[0, 2] + (seg[-1, 2] - seg[0, 2]) * u_raw
            clear = seg[:, 2] - base
            height = float(clear.max())
            lift = np.interp(u, u_raw, clear / height) if height > 1e-6 else np.sin(np.pi * u) ** 2
            # double support before this lift-off: since the other foot's last landing
            olands = lands_all[other(side)]
            prev = olands[olands <= i0]
            ds = float(t[i0] - t[prev[-1]]) if prev.size else float("nan")
            swings.append(HumanSwing(side, float(t[a]), float(t[b]), seg[0].copy(), seg[-1].copy(),
                                     osole[b].copy(), height, prog, lift, ds))
    swings.sort(key=lambda s: s.lift_s)
    return swings


def steady_swings(swings: Sequence[HumanSwing], /, *, trim: int = 1, n_cycles: int = 0) -> list[HumanSwing]:
    """The steady part: drop ``trim`` swings at each end (the person's own start and stop; fewer when that
    would leave less than one cycle), keep the
    longest run of alternating sides, then at most ``n_cycles`` gait cycles (2 swings each; 0 = all)."""
    # short lab captures (a person crossing the volume) have one cycle or two: trim only what they can spare
    trim = min(trim, max(0, (len(swings) - 2) // 2))
    s = list(swings)[trim:len(swings) - trim if trim else None]
    best: list[HumanSwing] = []
    run: list[HumanSwing] = []
    for sw in s:
        if run and (sw.side == run[-1].side or sw.lift_s < run[-1].land_s - 1e-9
                    or not np.isfinite(sw.ds_before_s)):
            if len(run) > len(best):
                best = run
            run = []
        run.append(sw)
    if len(run) > len(best):
        best = run
    if n_cycles > 0:
        best = best[: 2 * n_cycles]
    # an even number of swings: whole gait cycles
    return best[: len(best) - len(best) % 2]


# --------------------------------------------------------------------------------------------------------
# The robot's footstep plan


@dataclass(frozen=True)
class RobotStep:
    """One robot swing: ``side`` moves from ``start`` to ``end`` (sole centres (2,) [m]) during
    [lift_s, land_s] with peak clearance ``height_m``; ``progress``/``lift`` are the normalised swing
    shapes (None: minimum jerk forward, sin^2 up)."""

    side: str
    lift_s: float
    land_s: float
    start: tuple[float, float]
    end: tuple[float, float]
    height_m: float
    phase: str
    progress: np.ndarray | None = None
    lift: np.ndarray | None = None

    @property
    def length_m(self) -> float:
        return float(self.end[0] - self.start[0])


@dataclass(frozen=True)
class SteadyStep:
    """A scaled steady step before placement: clinical step (landing ahead of the stance foot) [m],
    landing lateral position [m], swing and preceding double-support durations [s], height [m]."""

    side: str
    advance_m: float
    y_m: float
    swing_s: float
    ds_s: float
    height_m: float
    progress: np.ndarray | None = None
    lift: np.ndarray | None = None


@dataclass
class Plan:
    """The composed footstep plan: steps plus the timeline of phases and the standing feet."""

    steps: list[RobotStep]
    phase_spans: dict[str, tuple[float, float]]
    duration_s: float
    feet0: dict[str, tuple[float, float]]
    walk_start_s: float
    walk_end_s: float
    squat_span: tuple[float, float]
    stand_span: tuple[float, float]
    extra: dict[str, float] = field(default_factory=dict)


def compose_plan(
    steady: Sequence[SteadyStep],
    /,
    *,
    half_width_m: float,
    hold_s: float,
    squat_s: float,
    shift_s: float,
    n_accel: int,
    n_decel: int,
    transition_height_m: float,
    min_half_width_m: float,
) -> Plan:
    """Place the steps: stand, squat, ``n_accel`` ramping steps, the steady steps, ``n_decel`` ramping
    steps and a closing step that brings the feet side by side, stand up.

    Args:
        steady: the person's scaled steady steps, alternating sides.
        half_width_m: lateral sole-centre position of each foot standing [m] (half the ankle spacing).
        hold_s: standing still at each end [s]; squat_s: squatting down (and standing up) [s].
        shift_s: the first and last double support (the CoM moves onto / off the first stance foot) [s].
        transition_height_m: step height of the accelerating and decelerating steps [m].
        min_half_width_m: smallest |y| of a sole centre (the feet must not touch) [m].
    """
    if len(steady) < 2:
        raise ValueError("need at least one steady gait cycle (2 steps)")
    mean_adv = float(np.mean([s.advance_m for s in steady]))
    mean_swing = float(np.mean([s.swing_s for s in steady]))
    mean_ds = float(np.mean([s.ds_s for s in steady]))
    feet = {"l": (0.0, half_width_m), "r": (0.0, -half_width_m)}
    feet0 = dict(feet)
    steps: list[RobotStep] = []
    t = hold_s + squat_s
    squat_span = (hold_s, hold_s + squat_s)
    walk_start = t
    t += shift_s  # first weight shift onto the first stance foot
    first = steady[0].side
    accel_sides = [first if (n_accel - i) % 2 == 0 else other(first) for i in range(n_accel)]

    def place(side: str, advance: float, y: float, swing: float, ds: float, height: float, phase: str,
              progress: np.ndarray | None = None, lift: np.ndarray | None = None, first_step: bool = False) -> None:
        nonlocal t
        if not first_step:
            t += ds
        x = feet[other(side)][0] + advance
        # the foot's side, not the sign of the measured y, says which side of the midline it lands on: a
        # person's foot landing across the midline (OpenCap walkingTS1's right foot, 2 mm left of it) would
        # cross the robot's feet; at least min_half_width_m out on its own side
        y = max(float(y), min_half_width_m) if side == "l" else min(float(y), -min_half_width_m)
        steps.append(RobotStep(side, t, t + swing, feet[side], (x, y), height, phase, progress, lift))
        feet[side] = (x, y)
        t += swing

    k = 0
    for i, side in enumerate(accel_sides):
        frac = (i + 1) / (n_accel + 1)
        place(side, frac * mean_adv, feet0[side][1], mean_swing, mean_ds, transition_height_m, "accelerate",
              first_step=(k == 0))
        k += 1
    n_before = len(steps)
    for s in steady:
        place(s.side, s.advance_m, s.y_m, s.swing_s, s.ds_s if k else 0.0, s.height_m, "steady",
              s.progress, s.lift, first_step=(k == 0))
        k += 1
    steady_start = steps[n_before].lift_s
    steady_end = t
    side = other(steady[-1].side)
    for i in range(n_decel):
        frac = (n_decel - i) / (n_decel + 1)
        place(side, frac * mean_adv, feet0[side][1], mean_swing, mean_ds, transition_height_m, "decelerate")
        side = other(side)
    # closing step: the trailing foot comes beside the leading one
    place(side, 0.0, feet0[side][1], mean_swing, mean_ds, transition_height_m, "decelerate")
    walk_end = t + shift_s
    stand_span = (walk_end, walk_end + squat_s)
    duration = stand_span[1] + hold_s
    spans = {
        "squat": (0.0, walk_start),
        "accelerate": (walk_start, steady_start),
        "steady": (steady_start, steady_end),
        "decelerate": (steady_end, walk_end),
        "stand": (walk_end, duration),
    }
    return Plan(steps, spans, duration, feet0, walk_start, walk_end, squat_span, stand_span)


# --------------------------------------------------------------------------------------------------------
# Trajectories on the control grid


def minimum_jerk(u: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero velocity and acceleration at both ends (same polynomial as smootherstep)."""
    return smootherstep(u)


def _sine_series(u_grid: np.ndarray, values: np.ndarray, n_terms: int) -> np.ndarray:
    """Coefficients b_k of sum_k b_k sin(k pi u), k = 1..n, fitted to ``values`` on ``u_grid``."""
    k = np.arange(1, n_terms + 1)
    basis = np.sin(np.pi * np.outer(u_grid, k))
    coef, *_ = np.linalg.lstsq(basis, values, rcond=None)
    return coef


def _eval_series(coef: np.ndarray, u: np.ndarray) -> np.ndarray:
    k = np.arange(1, coef.size + 1)
    return np.sin(np.pi * np.outer(u, k)) @ coef


VERTICAL_FRACTION = 0.15  # share of the swing at each end where the foot moves only vertically
SHAPE_TERMS = 6  # sine-series terms of the person's swing shapes: smooth, and enough for a swing's shape


def swing_profile(step: RobotStep, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(forward progress 0 -> 1, clearance 0 -> 1 -> 0) at normalised swing times ``u``.

    The person's shapes enter as a short sine series in u (infinitely smooth: a piecewise-linear
    shape would put acceleration spikes, and so ZMP spikes, into the swing leg), blended in with a
    sin^2(pi u) window, so that velocity and acceleration are zero at lift-off and landing whatever the
    person's shape: the robot's sole leaves and meets the floor flat and at rest. The horizontal motion
    happens in the middle (1 - 2 x VERTICAL_FRACTION) of the swing: the foot lifts and sets down
    vertically (a foot that touches down a little early while still moving forward drags the CoP to its
    edge in simulation).
    """
    u = np.clip(u, 0.0, 1.0)
    window = np.sin(np.pi * u) ** 2
    fine = np.linspace(0.0, 1.0, 1001)
    # the foot moves horizontally only while it is clear of the floor: straight up first, straight down last
    a = VERTICAL_FRACTION
    uh = np.clip((u - a) / (1 - 2 * a), 0.0, 1.0)
    mj = minimum_jerk(uh)
    if step.progress is not None:
        grid = np.linspace(0.0, 1.0, step.progress.size)
        coef = _sine_series(grid, step.progress - minimum_jerk(grid), SHAPE_TERMS)
        prog = mj + _eval_series(coef, uh) * np.sin(np.pi * uh) ** 2
    else:
        prog = mj
    if step.lift is not None:
        grid = np.linspace(0.0, 1.0, step.lift.size)
        coef = _sine_series(grid, np.clip(step.lift, 0.0, None), SHAPE_TERMS)
        shape_fine = np.clip(_eval_series(coef, fine), 0.0, None) * np.sin(np.pi * fine) ** 2
        fpeak = float(shape_fine.max())
        raw = _eval_series(coef, u) * window
        # a shape that dips below zero (the foot scraping the floor) falls back to sin^2
        if fpeak > 1e-6 and float((_eval_series(coef, fine) * np.sin(np.pi * fine) ** 2).min()) > -1e-9:
            lift = raw / fpeak
        else:
            lift = window
    else:
        lift = window
    return prog, lift


@dataclass
class Timeline:
    """Plan sampled on the control grid: soles (N, 3), contacts (N,), support and phase labels (N,)."""

    t: np.ndarray
    soles: dict[str, np.ndarray]
    contact: dict[str, np.ndarray]
    support: np.ndarray
    phase: np.ndarray


def sample_plan(plan: Plan, rate_hz: float) -> Timeline:
    """Sole trajectories, contacts, support and phase labels of ``plan`` at ``rate_hz``."""
    n = int(round(plan.duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    soles = {s: np.zeros((n, 3)) for s in SIDES}
    contact = {s: np.ones(n, dtype=bool) for s in SIDES}
    for s in SIDES:
        soles[s][:, 0], soles[s][:, 1] = plan.feet0[s]
    for side in SIDES:
        for st in (x for x in plan.steps if x.side == side):
            after = t >= st.land_s
            soles[side][after, 0], soles[side][after, 1] = st.end
            soles[side][after, 2] = 0.0
            sel = (t > st.lift_s) & (t < st.land_s)
            u = (t[sel] - st.lift_s) / (st.land_s - st.lift_s)
            prog, lift = swing_profile(st, u)
            lat = minimum_jerk(np.clip((u - VERTICAL_FRACTION) / (1 - 2 * VERTICAL_FRACTION), 0.0, 1.0))
            soles[side][sel, 0] = st.start[0] + (st.end[0] - st.start[0]) * prog
            soles[side][sel, 1] = st.start[1] + (st.end[1] - st.start[1]) * lat
            soles[side][sel, 2] = st.height_m * lift
            contact[side][sel] = False
    support = np.where(contact["l"] & contact["r"], "double", np.where(contact["l"], "left", "right"))
    phase = np.empty(n, dtype=object)
    for name in PHASES:
        a, b = plan.phase_spans[name]
        phase[(t >= a - 1e-12) & (t <= b + 1e-12)] = name
    phase[phase == None] = "stand"  # noqa: E711 - numpy elementwise comparison
    return Timeline(t, soles, contact, support.astype(object), phase.astype(str).astype(object))


def zmp_reference(plan: Plan, t: np.ndarray, /, *, forward_offset_m: float = 0.0) -> np.ndarray:
    """The ZMP reference (N, 2) [m]: between the feet while standing, on the stance sole centre (plus
    ``forward_offset_m``) in single support, moving smoothly (C2) between them in double support."""
    t = np.asarray(t, dtype=float)
    centre0 = np.mean([plan.feet0["l"], plan.feet0["r"]], axis=0)
    keys: list[tuple[float, float, np.ndarray]] = []  # (start of move, end of move, target)
    feet = {s: np.array(plan.feet0[s]) for s in SIDES}
    prev_end = plan.walk_start_s
    for st in plan.steps:
        stance = feet[other(st.side)] + np.array([forward_offset_m, 0.0])
        keys.append((prev_end, st.lift_s, stance))
        feet[st.side] = np.array(st.end)
        prev_end = st.land_s
    final = np.mean([feet["l"], feet["r"]], axis=0)
    keys.append((prev_end, plan.walk_end_s, final))
    zmp = np.tile(centre0, (t.size, 1))
    cur = centre0.copy()
    for a, b, target in keys:
        w = smootherstep((t - a) / max(b - a, 1e-9))[:, None]
        sel = t >= a
        zmp[sel] = cur + (target - cur) * w[sel]
        cur = target
    return zmp


def pelvis_height_profile(plan: Plan, t: np.ndarray, /, *, stand_m: float, walk_m: np.ndarray | float) -> np.ndarray:
    """Pelvis height (N,) [m]: ``stand_m`` while standing, C2 transitions over the squat and stand-up
    spans, ``walk_m`` (scalar or (N,) array) in between."""
    t = np.asarray(t, dtype=float)
    walk = np.broadcast_to(np.asarray(walk_m, dtype=float), t.shape)
    a0, a1 = plan.squat_span
    b0, b1 = plan.stand_span
    down = smootherstep((t - a0) / max(a1 - a0, 1e-9))
    up = smootherstep((t - b0) / max(b1 - b0, 1e-9))
    w = down * (1.0 - up)
    return stand_m + (walk - stand_m) * w
