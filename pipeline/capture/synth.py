"""Synthetic PhaseSpace captures of a walking person, with their exact ground truth.

The model (pelvis, thighs, shanks, feet; lengths from body height, see
:mod:`pipeline.capture.anthropometry`) is driven by a *footstep plan* and solved by analytic inverse
kinematics, so that joint centres, joint angles, contacts and events are exact and physically consistent:

1. **Speed profile.** The target speed is piecewise constant (standing, ``speed_mps``, the changes of the
   speed profile, 0 at the stop). The pelvis speed follows it with minimum-jerk ramps lasting
   ``accel_strides`` stride periods; the pelvis forward position is its integral.
2. **Gait relations** (speed -> stride). Stride length grows with the square root of speed (Grieve 1968,
   "Gait patterns and the speed of walking", Biomed Eng 3:119-122; Grieve & Gear 1966, Ergonomics 9:379),
   written in Froude form ``S / L = stride_coef * (v / sqrt(g L)) ** stride_exponent`` with L the leg
   length. ``stride_coef = 2.25``, exponent 1/2 passes through both anchors we have: the paper's very slow
   walk (1.75 m, 200 mm in 7.20 s) and Perry & Burnfield (2010, *Gait Analysis*, 2nd ed., ch. 4) free
   walking of adults (1.37 m/s, stride 1.41 m, 113 steps/min). The period is ``T = S / v``. Swing time
   grows only slowly with the period (Grieve & Gear 1966; Murray et al. 1966): ``T_sw = a + b T``
   (0.255 s + 0.15 T gives 40 % swing at 1.03 s and 18.5 % at 7.2 s), so very slow walking is mostly
   double support. A person's own style scales the stride: ``step_length_m`` at ``speed_mps`` fixes a
   factor applied at every speed.
3. **Footsteps.** Lift-offs alternate at every half period of the gait phase ``phi = int dt / T(v_c(t))``,
   where the cadence speed ``v_c`` leads the pelvis speed when speeding up (``cadence_ramp_fraction``: the
   cadence is reached within the first step and the steps lengthen, as in gait initiation) and lags it when
   slowing down mid-walk (``cadence_brake_factor``: steps shorten first). Each foot lands where the pelvis
   will be at ``foothold_stance_fraction`` (40 %) of the stance that follows, so the pelvis passes over the
   stance foot; the first step is at least half a stride (within a quarter stride of the pelvis); the last
   two landings are at the stop position, side by side. The deceleration to the stop is stretched so that
   the last lift-off falls a quarter period before the stop.
4. **Feet.** Rigid shoes with heel-strike and toe-off pitch: heel rocker (rotation about the fixed heel
   edge) after heel strike, foot flat, toe rocker (about the fixed toe tip) before toe-off, and a swing
   between them (cubic Hermite in position and pitch, velocities matched to the rockers, plus a clearance
   bump). The contact point never slides; sole at the floor in stance; a small toe-out.
5. **Pelvis.** Forward from step 1; lateral shift towards the stance foot (most of half the step width in
   slow, quasi-static walking, less when fast); yaw towards the swing side, roll dropping the swing side,
   a little pitch (amplitudes from Perry & Burnfield, ch. 9, scaled with stride/leg). Its height is the
   highest the legs reach with ``knee_min_deg`` of knee flexion, eroded and smoothed with a compact kernel
   so it never exceeds that reach: the vertical oscillation of walking comes out of the geometry.
6. **Legs.** Analytic IK per leg (hip yaw-roll-pitch, knee pitch, ankle pitch-roll, contract chain)
   from the hip centre, the ankle centre and the foot orientation; forward kinematics of the angles
   reproduces the joint centres exactly.
7. **LEDs** rigidly attached at fixed offsets in their segment frames, Gaussian noise, occlusion gaps;
   written as the PhaseSpace wide CSV (mm, Y up: X forward, Y up, Z to the right, optionally turned by a
   heading about Y). Unseen LEDs are written ``0,0,0`` with ``cond = -1`` (``cond <= 0`` = not seen).

Frames: world X forward, Y left, Z up [m]; truth is in this frame (what ingest and kinematics recover).
Everything is a pure function of the inputs and the seed.
"""

from __future__ import annotations

import gzip
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
from scipy.interpolate import CubicHermiteSpline, PchipInterpolator
from scipy.ndimage import minimum_filter1d

from pipeline.capture.anthropometry import LEDS, Body, body_from_height, led_offsets
from pipeline.config import param

G = 9.81
Array = np.ndarray
SIDES = ("l", "r")
ANGLE_NAMES = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")
OCCLUSION_LEVELS = ("none", "low", "medium", "high")
# level -> (gaps per LED per minute, longest gap [s]); gap lengths are log-uniform from 2 frames up
OCCLUSION_TABLE = {"none": (0.0, 0.0), "low": (2.0, 0.15), "medium": (6.0, 0.4), "high": (15.0, 1.0)}


@dataclass(frozen=True)
class SynthConfig:
    """``[synth]`` of configs/pipeline.toml: the defaults of ``walklib synth`` and the gait model's constants."""

    height_m: float = param(1.75, unit="m", min=1.0, max=2.2, doc="body height")
    speed_mps: float = param(1.2, unit="m/s", min=0.01, max=2.0, doc="steady walking speed")
    step_length_m: float = param(0.0, unit="m", min=0.0, max=2.5,
                                 doc="stride at speed_mps (the paper's step length); 0 = from the gait relation")
    duration_s: float = param(0.0, unit="s", min=0.0, max=600.0,
                              doc="capture length; 0 = as short as steady_cycles allows")
    seed: int = param(0, min=0, doc="random seed (noise, occlusions)")
    rate_hz: float = param(480.0, unit="Hz", min=30.0, max=960.0, doc="capture rate")
    noise_mm: float = param(1.0, unit="mm", min=0.0, max=20.0, doc="Gaussian noise per LED coordinate (sd)")
    occlusion: str = param("low", choices=OCCLUSION_LEVELS, doc="occlusion level")
    heading_deg: float = param(0.0, unit="deg", min=-180.0, max=180.0,
                               doc="walking direction in the capture, about PhaseSpace's +Y (up)")
    start_x_m: float = param(0.2, unit="m", min=-20.0, max=20.0, doc="pelvis start, world X")
    start_y_m: float = param(0.0, unit="m", min=-20.0, max=20.0, doc="pelvis start, world Y")
    stand_s: float = param(1.0, unit="s", min=0.2, max=30.0, doc="standing still at the start and at the end")
    weight_shift_s: float = param(0.5, unit="s", min=0.1, max=5.0,
                                  doc="lateral weight shift before the first lift-off and after the last landing")
    steady_cycles: int = param(3, min=1, max=50, doc="steady gait cycles at each speed (automatic duration)")
    accel_strides: float = param(1.0, min=0.3, max=5.0, doc="speed ramps last this many stride periods")
    first_step_fraction: float = param(0.5, min=0.0, max=1.0, doc="the first step is at least this fraction of a stride")
    cadence_ramp_fraction: float = param(0.3, min=0.05, max=1.0,
                                         doc="when speeding up, the cadence ramp lasts this fraction of the speed ramp")
    cadence_brake_factor: float = param(1.5, min=1.0, max=5.0,
                                        doc="when slowing down mid-walk, the cadence ramp lasts this many speed ramps")
    first_swing: str = param("r", choices=("l", "r"), doc="the foot that lifts first")
    stride_coef: float = param(2.25, min=0.5, max=5.0, doc="S/L = stride_coef * Froude_speed**stride_exponent")
    stride_exponent: float = param(0.5, min=0.2, max=1.0, doc="Grieve's square-root relation")
    swing_time_intercept_s: float = param(0.255, unit="s", min=0.1, max=1.0, doc="T_sw = a + b T: a")
    swing_time_slope: float = param(0.15, min=0.0, max=0.5, doc="T_sw = a + b T: b")
    foothold_stance_fraction: float = param(0.4, min=0.2, max=0.8,
                                            doc="the pelvis is over the foothold at this fraction of the stance")
    max_swing_fraction: float = param(0.85, min=0.3, max=0.95,
                                      doc="a swing ends before this fraction of the time to the next lift-off")
    step_width_ratio: float = param(0.065, min=0.02, max=0.2, doc="ankle centre spacing / body height")
    toe_out_deg: float = param(5.0, unit="deg", min=0.0, max=20.0, doc="foot progression angle")
    clearance_base_ratio: float = param(0.04, min=0.0, max=0.2, doc="swing clearance / leg: constant part")
    clearance_per_stride: float = param(0.04, min=0.0, max=0.2, doc="swing clearance / leg per unit stride/leg")
    heel_strike_pitch_deg: float = param(13.0, unit="deg", min=0.0, max=30.0,
                                         doc="foot pitch at heel strike per unit stride/leg (toes up)")
    toe_off_pitch_deg: float = param(35.0, unit="deg", min=0.0, max=40.0,
                                     doc="foot pitch at toe-off per unit stride/leg (heel up)")
    max_foot_pitch_deg: float = param(50.0, unit="deg", min=0.0, max=60.0, doc="cap of both foot pitches")
    heel_rise_fraction: float = param(0.35, min=0.05, max=0.6, doc="toe rocker: fraction of the stance")
    loading_fraction: float = param(0.15, min=0.02, max=0.4, doc="heel rocker: fraction of the stance")
    lateral_shift_slow: float = param(0.9, min=0.0, max=1.0,
                                      doc="pelvis shift towards the stance foot / half step width, very slow")
    lateral_shift_fast: float = param(0.4, min=0.0, max=1.0, doc="the same at free walking speed")
    pelvis_yaw_deg: float = param(3.0, unit="deg", min=0.0, max=10.0, doc="pelvis yaw amplitude per unit stride/leg")
    pelvis_roll_deg: float = param(2.5, unit="deg", min=0.0, max=10.0, doc="pelvis roll amplitude per unit stride/leg")
    pelvis_pitch_deg: float = param(1.0, unit="deg", min=0.0, max=10.0, doc="pelvis pitch amplitude per unit stride/leg")
    knee_min_deg: float = param(3.0, unit="deg", min=0.5, max=20.0, doc="least knee flexion (sets the pelvis height)")
    knee_min_fast_deg: float = param(5.0, unit="deg", min=0.0, max=20.0, doc="added at free walking speed")
    pelvis_smooth_s: float = param(0.05, unit="s", min=0.005, max=1.0, doc="half-width of the pelvis-height smoothing")
    led_base_m: float = param(0.01, unit="m", min=0.0, max=0.05, doc="LED and mount: distance from the skin")
    plan_rate_hz: float = param(2000.0, unit="Hz", min=200.0, max=20000.0, doc="internal grid of the step planner")

    def validate(self) -> None:
        if self.lateral_shift_fast > self.lateral_shift_slow + 1e-9:
            raise ValueError("lateral_shift_fast must not exceed lateral_shift_slow")


def parse_speed_profile(text: str | None) -> list[tuple[float, float]]:
    """Parse ``"t1:v1,t2:v2,..."`` (times [s], speeds [m/s]) into sorted pairs; raise ValueError if bad.

    A speed of 0 stops the walk and may only be the last entry; times must increase.
    """
    if text is None or not text.strip():
        return []
    out: list[tuple[float, float]] = []
    for item in text.split(","):
        parts = item.strip().split(":")
        if len(parts) != 2:
            raise ValueError(f"speed profile entry {item.strip()!r} is not TIME:SPEED")
        try:
            t, v = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"speed profile entry {item.strip()!r} is not TIME:SPEED (numbers)") from None
        if not (math.isfinite(t) and math.isfinite(v)) or t < 0:
            raise ValueError(f"speed profile entry {item.strip()!r}: time must be >= 0 and finite")
        if v < 0 or v > 2.0:
            raise ValueError(f"speed profile entry {item.strip()!r}: speed must be within 0-2 m/s")
        if 0 < v < 0.01:
            raise ValueError(f"speed profile entry {item.strip()!r}: speed below 0.01 m/s (use 0 to stop)")
        if out and t <= out[-1][0]:
            raise ValueError("speed profile times must increase")
        if out and out[-1][1] == 0.0:
            raise ValueError("speed 0 (stop) must be the last speed profile entry")
        out.append((t, v))
    return out


# ---------------------------------------------------------------------------------------------------
# rotations


def rot_x(a: Array) -> Array:
    """Rotations about +X, ``(N, 3, 3)`` from angles ``(N,)`` [rad]."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: Array) -> Array:
    """Rotations about +Y, ``(N, 3, 3)`` [rad]."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: Array) -> Array:
    """Rotations about +Z, ``(N, 3, 3)`` [rad]."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def zxy_angles(m: Array) -> tuple[Array, Array, Array]:
    """(yaw, roll, pitch) [rad] with ``m = Rz(yaw) Rx(roll) Ry(pitch)``; ``m`` is ``(N, 3, 3)``."""
    roll = np.arcsin(np.clip(m[:, 2, 1], -1.0, 1.0))
    yaw = np.arctan2(-m[:, 0, 1], m[:, 1, 1])
    pitch = np.arctan2(-m[:, 2, 0], m[:, 2, 2])
    return yaw, roll, pitch


def mm(a: Array, b: Array) -> Array:
    return np.einsum("nij,njk->nik", a, b)


def mv(a: Array, v: Array) -> Array:
    """Rotate vectors: ``(N, 3, 3) x (N, 3)`` or ``(3,)``."""
    if v.ndim == 1:
        return np.einsum("nij,j->ni", a, v)
    return np.einsum("nij,nj->ni", a, v)


# ---------------------------------------------------------------------------------------------------
# kinematics of the contract chain


def leg_fk(r_pelvis: Array, hip: Array, angles: Array, body: Body) -> dict[str, Array]:
    """Forward kinematics of one leg from its hip centre.

    Args:
        r_pelvis: ``(N, 3, 3)`` pelvis orientation (world).
        hip: ``(N, 3)`` hip centre [m].
        angles: ``(N, 6)`` hip yaw, hip roll, hip pitch, knee pitch, ankle pitch, ankle roll [rad].
    Returns:
        ``knee``, ``ankle`` ``(N, 3)`` [m], ``sole`` (under the ankle) and the rotations ``r_thigh``,
        ``r_shank``, ``r_foot`` ``(N, 3, 3)``.
    """
    hy, hr, hp, kp, ap, ar = (angles[:, i] for i in range(6))
    r_thigh = mm(r_pelvis, mm(rot_z(hy), mm(rot_x(hr), rot_y(hp))))
    r_shank = mm(r_thigh, rot_y(kp))
    r_foot = mm(r_shank, mm(rot_y(ap), rot_x(ar)))
    knee = hip + mv(r_thigh, np.array([0.0, 0.0, -body.thigh_length_m]))
    ankle = knee + mv(r_shank, np.array([0.0, 0.0, -body.shank_length_m]))
    sole = ankle + mv(r_foot, np.array([0.0, 0.0, -body.ankle_height_m]))
    return {"knee": knee, "ankle": ankle, "sole": sole, "r_thigh": r_thigh, "r_shank": r_shank, "r_foot": r_foot}


def leg_ik(r_pelvis: Array, hip: Array, ankle: Array, r_foot: Array, body: Body) -> Array:
    """Analytic IK of one leg: the six angles ``(N, 6)`` [rad] placing the ankle and foot as given.

    The knee bends forward (flexion >= 0). Targets beyond reach are clipped to the straight leg.
    """
    l1, l2 = body.thigh_length_m, body.shank_length_m
    r = np.einsum("nji,nj->ni", r_foot, hip - ankle)  # ankle -> hip in the foot frame
    d2 = np.einsum("ni,ni->n", r, r)
    ck = np.clip((d2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2), -1.0, 1.0)
    kp = np.arccos(ck)
    ar = np.arctan2(r[:, 1], r[:, 2])
    uz = np.hypot(r[:, 1], r[:, 2])
    vx, vz = -l1 * np.sin(kp), l2 + l1 * np.cos(kp)
    ap = np.arctan2(vx, vz) - np.arctan2(r[:, 0], uz)
    r_thigh = mm(r_foot, mm(rot_x(-ar), mm(rot_y(-ap), rot_y(-kp))))
    hy, hr, hp = zxy_angles(mm(np.transpose(r_pelvis, (0, 2, 1)), r_thigh))
    return np.stack([hy, hr, hp, kp, ap, ar], axis=1)


# ---------------------------------------------------------------------------------------------------
# gait relations and the plan


@dataclass(frozen=True)
class Gait:
    """Speed -> stride relations of one person."""

    leg_m: float
    coef: float
    exponent: float
    swing_a_s: float
    swing_b: float
    style: float = 1.0  # the person's stride factor

    def stride_m(self, v: Array | float) -> Array:
        """Stride (one foot's travel per swing) [m] at speed ``v`` [m/s]."""
        vh = np.asarray(v, float) / math.sqrt(G * self.leg_m)
        return self.style * self.coef * self.leg_m * np.power(np.maximum(vh, 0.0), self.exponent)

    def period_s(self, v: Array | float) -> Array:
        """Stride period [s] at speed ``v`` > 0 [m/s]."""
        v = np.asarray(v, float)
        return self.stride_m(v) / v

    def phase_rate(self, v: Array) -> Array:
        """Gait cycles per second (0 when standing)."""
        v = np.asarray(v, float)
        out = np.zeros_like(v)
        ok = v > 1e-9
        out[ok] = v[ok] / self.stride_m(v[ok])
        return out

    def swing_s(self, period_s: float) -> float:
        return self.swing_a_s + self.swing_b * period_s


@dataclass
class Swing:
    """One swing of one foot (the paper's step): lift-off to landing."""

    side: str
    t_lo: float
    t_hs: float
    x_from: float
    x_to: float
    steady: bool = False
    pitch_to: float = 0.0  # foot pitch at toe-off [rad] (heel up, > 0)
    pitch_hs: float = 0.0  # foot pitch at heel strike [rad] (toes up, < 0)
    t_hr: float = 0.0  # heel rise (toe rocker starts)
    t_ff: float = 0.0  # foot flat after landing
    clearance_m: float = 0.0
    target_mps: float | None = None  # the steady target speed of this stride (steady strides only)

    @property
    def length_m(self) -> float:
        return self.x_to - self.x_from


@dataclass
class Plan:
    """The speed profile, pelvis progression and footsteps of a capture."""

    t: Array  # planner grid [s]
    v: Array  # pelvis forward speed [m/s]
    x: Array  # pelvis forward position (from its start) [m]
    v_target: Array
    swings: list[Swing]
    t_go: float
    t_stop: float
    duration_s: float
    levels: list[tuple[float, float]] = field(default_factory=list)  # (time, target speed)
    v_cadence: Array | None = None  # the speed whose stride period sets the cadence [m/s]


def _minjerk(tau: Array) -> Array:
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _speed_curve(t: Array, levels: list[tuple[float, float]], ramps: list[float]) -> tuple[Array, Array]:
    """Pelvis speed on grid ``t``: min-jerk ramps of ``ramps[i]`` s from each level to the next."""
    v = np.zeros_like(t)
    tgt = np.zeros_like(t)
    prev = 0.0
    for (tc, vc), d in zip(levels, ramps, strict=True):
        v = np.where(t >= tc, prev + (vc - prev) * _minjerk((t - tc) / d), v)
        tgt = np.where(t >= tc, vc, tgt)
        prev = vc
    return v, tgt


def _integrate(t: Array, y: Array) -> Array:
    out = np.zeros_like(t)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def plan_walk(cfg: SynthConfig, body: Body, profile: list[tuple[float, float]]) -> tuple[Plan, Gait]:
    """Speed profile -> pelvis progression and footsteps (pure; see the module docstring).

    Raises:
        ValueError: when the duration is too short for the requested walk.
    """
    leg = body.leg_length_m
    gait = Gait(leg, cfg.stride_coef, cfg.stride_exponent, cfg.swing_time_intercept_s, cfg.swing_time_slope)
    if cfg.step_length_m > 0:
        gait = replace(gait, style=cfg.step_length_m / float(gait.stride_m(cfg.speed_mps)))
    t_go = cfg.stand_s + cfg.weight_shift_s
    levels: list[tuple[float, float]] = [(t_go, cfg.speed_mps)]
    for tc, vc in profile:
        if tc <= t_go:
            levels[0] = (t_go, vc)
        else:
            levels.append((tc, vc))
    if levels[0][1] == 0.0:
        raise ValueError("the speed profile stops before the walk starts")
    explicit_stop = levels[-1][1] == 0.0

    def ramp(i: int, lv: list[tuple[float, float]]) -> float:
        va = lv[i - 1][1] if i > 0 else 0.0
        vb = lv[i][1]
        d = cfg.accel_strides * float(gait.period_s(max(va, vb)))
        if i + 1 < len(lv):
            d = min(d, 0.9 * (lv[i + 1][0] - lv[i][0]))
        return max(d, 0.05)

    dt = 1.0 / cfg.plan_rate_hz
    moving = [lv for lv in levels if lv[1] > 0]
    v_last = moving[-1][1]
    # worst case of the stretched deceleration below, plus the closing swing
    tail_est = 1.8 * cfg.accel_strides * float(gait.period_s(v_last)) + 1.5 * gait.swing_s(float(gait.period_s(v_last)))
    if explicit_stop:
        t_stop_begin = levels[-1][0]
    elif cfg.duration_s > 0:
        t_stop_begin = cfg.duration_s - cfg.stand_s - cfg.weight_shift_s - tail_est
    else:
        i_last = len(levels) - 1
        t_stop_begin = levels[-1][0] + ramp(i_last, levels) + cfg.steady_cycles * float(gait.period_s(v_last))
    if t_stop_begin <= levels[-1 if not explicit_stop else -2][0]:
        raise ValueError(f"duration {cfg.duration_s:g} s is too short for this walk "
                         f"(the stop would begin at {t_stop_begin:.2f} s)")
    base = [lv for lv in levels if lv[1] > 0]
    d0 = cfg.accel_strides * float(gait.period_s(v_last))

    def build(d_stop: float) -> tuple[Array, Array, Array, Array, list[tuple[float, float]]]:
        lv = base + [(t_stop_begin, 0.0)]
        ramps = [ramp(i, lv) for i in range(len(lv) - 1)] + [d_stop]
        t_end = t_stop_begin + d_stop
        t = np.arange(0.0, t_end + 10 * dt, dt)
        v, tgt = _speed_curve(t, lv, ramps)
        # cadence leads the speed when speeding up (people reach their cadence within the first step and
        # lengthen their steps as they go); it follows the speed down, so the walk can end on a short step
        # when slowing down mid-walk it lags (steps shorten first, as people brake), capped by the next change
        prev = [0.0] + [x[1] for x in lv[:-1]]
        nxt = [x[0] for x in lv[1:]] + [np.inf]
        cad_ramps = []
        for d, (tc, vc), vp, tn in zip(ramps, lv, prev, nxt, strict=True):
            if vc > vp:
                cad_ramps.append(d * cfg.cadence_ramp_fraction)
            elif vc > 0:
                cad_ramps.append(max(d, min(d * cfg.cadence_brake_factor, 0.95 * (tn - tc))))
            else:
                cad_ramps.append(d)
        v_cad, _ = _speed_curve(t, lv, cad_ramps)
        return t, v, v_cad, tgt, lv

    def total_phase(d_stop: float) -> float:
        t, _, v_cad, _, _ = build(d_stop)
        return float(_integrate(t, gait.phase_rate(v_cad))[-1])

    # stretch the deceleration so that the last lift-off comes a quarter cycle before the stop
    lo_d, hi_d = 0.6 * d0, 1.8 * d0
    p_lo, p_hi, p0 = total_phase(lo_d), total_phase(hi_d), total_phase(d0)
    candidates = [m / 2 + 0.25 for m in range(int(2 * p_lo) - 1, int(2 * p_hi) + 2) if p_lo <= m / 2 + 0.25 <= p_hi]
    d_stop = d0
    if candidates:
        target = min(candidates, key=lambda c: abs(c - p0))
        a, b = lo_d, hi_d
        for _ in range(50):
            mid = 0.5 * (a + b)
            if total_phase(mid) < target:
                a = mid
            else:
                b = mid
        d_stop = 0.5 * (a + b)
    t, v, v_cad, tgt, lv = build(d_stop)
    x = _integrate(t, v)
    phase = _integrate(t, gait.phase_rate(v_cad))
    t_stop = t_stop_begin + d_stop
    # lift-offs at every half cycle
    n_lo = int(math.floor(2.0 * phase[-1] + 1e-9)) + 1
    keep = np.concatenate([[True], np.diff(phase) > 0])
    t_lo = np.interp(np.arange(n_lo) / 2.0, phase[keep], t[keep])
    t_lo[0] = t_go
    sides = [cfg.first_swing if k % 2 == 0 else ("l" if cfg.first_swing == "r" else "r") for k in range(n_lo)]
    # swing durations
    # swing durations: from the local half period, never longer than the steady swing of the target speed
    # (a first step from standing is not slower than walking), never past the next lift-off
    t_hs = np.empty(n_lo)
    for k in range(n_lo):
        half = t_lo[k + 1] - t_lo[k] if k + 1 < n_lo else (t_lo[k] - t_lo[k - 1] if k > 0 else 1.0)
        v_tgt = float(np.interp(t_lo[k], t, tgt))
        cap_s = gait.swing_s(float(gait.period_s(v_tgt))) if v_tgt > 0 else np.inf
        t_hs[k] = t_lo[k] + min(gait.swing_s(2.0 * half), cap_s, cfg.max_swing_fraction * half)
    # footholds: where the pelvis is at mid-stance of the stance that follows each landing
    x_end = float(x[-1])
    x_to = np.empty(n_lo)
    for k in range(n_lo):
        if k + 2 < n_lo:
            t_mid = t_hs[k] + cfg.foothold_stance_fraction * (t_lo[k + 2] - t_hs[k])
            x_to[k] = float(np.interp(t_mid, t, x))
        else:
            x_to[k] = x_end
    # gait initiation: the first step is at least half a steady stride (the pelvis is still slow then), but
    # lands no further ahead of the pelvis than a steady step does (a quarter stride), or 12 % of the leg
    if n_lo > 2:
        s0 = float(gait.stride_m(levels[0][1]))
        reach = float(np.interp(t_hs[0], t, x)) + max(0.25 * s0, 0.12 * leg)
        x_to[0] = min(max(x_to[0], cfg.first_step_fraction * s0), reach, x_to[1])
    last_x = {"l": 0.0, "r": 0.0}
    swings: list[Swing] = []
    for k in range(n_lo):
        s = sides[k]
        swings.append(Swing(s, float(t_lo[k]), float(t_hs[k]), last_x[s], float(x_to[k])))
        last_x[s] = float(x_to[k])
    duration = cfg.duration_s
    t_done = max(max(sw.t_hs for sw in swings), t_stop) + cfg.weight_shift_s + cfg.stand_s
    if duration <= 0:
        duration = math.ceil(t_done * 10.0) / 10.0
    elif t_done > duration + 1e-9:
        raise ValueError(f"duration {cfg.duration_s:g} s is too short for this walk (needs {t_done:.1f} s)")
    # steady strides: the whole stride at a constant target speed after its ramp
    plan = Plan(t, v, x, tgt, swings, t_go, t_stop, float(duration), lv, v_cad)
    _foot_timing(plan, cfg, body, gait)
    return plan, gait


def _foot_timing(plan: Plan, cfg: SynthConfig, body: Body, gait: Gait) -> None:
    """Rocker timing, foot pitches and clearances of each swing; marks steady swings."""
    leg = body.leg_length_m
    cap = math.radians(cfg.max_foot_pitch_deg)
    by_side: dict[str, list[Swing]] = {"l": [], "r": []}
    for sw in plan.swings:
        by_side[sw.side].append(sw)
    for side, sws in by_side.items():
        prev_hs = 0.0  # standing from the start
        prev_ff = 0.0
        for i, sw in enumerate(sws):
            rel = abs(sw.length_m) / leg
            sw.pitch_to = min(math.radians(cfg.toe_off_pitch_deg) * rel, cap)
            sw.pitch_hs = -min(math.radians(cfg.heel_strike_pitch_deg) * rel, cap)
            stance = sw.t_lo - prev_hs
            sw.t_hr = max(sw.t_lo - cfg.heel_rise_fraction * stance, prev_ff + 0.25 * (sw.t_lo - prev_ff))
            nxt = sws[i + 1].t_lo if i + 1 < len(sws) else plan.duration_s
            sw.t_ff = sw.t_hs + min(cfg.loading_fraction * (nxt - sw.t_hs), 0.45 * (nxt - sw.t_hs))
            sw.clearance_m = leg * (cfg.clearance_base_ratio + cfg.clearance_per_stride * rel)
            prev_hs, prev_ff = sw.t_hs, sw.t_ff
    # steady: from the same foot's previous lift-off to its next one the target speed is constant and both
    # its speed and cadence ramps are done
    t, v, tgt = plan.t, plan.v, plan.v_target
    for side, sws in by_side.items():
        for i, sw in enumerate(sws):
            if i == 0 or i + 1 >= len(sws):
                continue
            # the stride length is the pelvis travel between the stance instants that placed both footholds,
            # and those depend on the swing timing since the previous lift-off of this foot
            sel = (t >= sws[i - 1].t_lo - 1e-9) & (t <= sws[i + 1].t_lo + 1e-9)
            vc = plan.v_cadence if plan.v_cadence is not None else v
            if sel.any() and tgt[sel].min() > 0 and np.ptp(tgt[sel]) == 0 \
                    and np.allclose(v[sel], tgt[sel], rtol=1e-6, atol=1e-9) \
                    and np.allclose(vc[sel], tgt[sel], rtol=1e-6, atol=1e-9):
                sw.steady = True
                sw.target_mps = float(tgt[sel][0])


# ---------------------------------------------------------------------------------------------------
# feet


def _hermite(t0: float, t1: float, y0: Array, y1: Array, v0: Array, v1: Array) -> CubicHermiteSpline:
    return CubicHermiteSpline([t0, t1], np.stack([y0, y1]), np.stack([v0, v1]), axis=0)


def foot_motion(
    t: Array, swings: list[Swing], side: str, y_line: float, yaw: float, body: Body
) -> tuple[Array, Array, Array]:
    """Sole centre ``(N, 3)`` [m], foot pitch ``(N,)`` [rad] and contact ``(N,)`` of one foot on grid ``t``.

    The foot starts flat at x = 0 on its lateral line ``y_line``; ``yaw`` is its toe-out (fixed).
    """
    dh, dt_ = body.heel_from_ankle_m, body.toe_from_ankle_m
    sole = np.zeros((len(t), 3))
    sole[:, 1] = y_line
    pitch = np.zeros(len(t))
    contact = np.ones(len(t), bool)
    cy, sy = math.cos(yaw), math.sin(yaw)

    def axis(theta: Array) -> Array:  # foot x axis for pitch theta
        theta = np.asarray(theta, float)
        return np.stack([cy * np.cos(theta), sy * np.cos(theta), -np.sin(theta)], -1)

    def daxis(theta: float) -> Array:  # d axis / d theta
        return np.array([-cy * math.sin(theta), -sy * math.sin(theta), -math.cos(theta)])

    x_flat = 0.0
    sws = [s for s in swings if s.side == side]
    for i, sw in enumerate(sws):
        flat = np.array([x_flat, y_line, 0.0])
        # toe rocker: pivot on the toe tip
        toe = flat + dt_ * axis(0.0)
        d_hr = sw.t_lo - sw.t_hr
        w_lo = 1.5 * sw.pitch_to / d_hr if d_hr > 0 else 0.0
        sel = (t >= sw.t_hr) & (t < sw.t_lo)
        th = CubicHermiteSpline([sw.t_hr, sw.t_lo], [0.0, sw.pitch_to], [0.0, w_lo])(t[sel])
        pitch[sel] = th
        sole[sel] = toe - dt_ * axis(th)
        # swing
        land = np.array([sw.x_to, y_line, 0.0])
        heel = land - dh * axis(0.0)
        d_ld = sw.t_ff - sw.t_hs
        w_hs = 0.5 * (-sw.pitch_hs) / d_ld if d_ld > 0 else 0.0
        p0 = toe - dt_ * axis(sw.pitch_to)
        v0 = -dt_ * daxis(sw.pitch_to) * w_lo
        p1 = heel + dh * axis(sw.pitch_hs)
        v1 = dh * daxis(sw.pitch_hs) * w_hs
        sel = (t >= sw.t_lo) & (t < sw.t_hs)
        ts = t[sel]
        base = _hermite(sw.t_lo, sw.t_hs, p0, p1, v0, v1)
        pos = base(ts)
        tau = (ts - sw.t_lo) / (sw.t_hs - sw.t_lo)
        mid_z = float(base(0.5 * (sw.t_lo + sw.t_hs))[2])
        bump = max(sw.clearance_m - mid_z, 0.0)
        pos[:, 2] += bump * 16.0 * tau * tau * (1.0 - tau) ** 2
        sole[sel] = pos
        pitch[sel] = _hermite(sw.t_lo, sw.t_hs, np.array([sw.pitch_to]), np.array([sw.pitch_hs]),
                              np.array([w_lo]), np.array([w_hs]))(ts)[:, 0]
        contact[sel] = False
        # heel rocker: pivot on the heel edge
        sel = (t >= sw.t_hs) & (t < sw.t_ff)
        th = CubicHermiteSpline([sw.t_hs, sw.t_ff], [sw.pitch_hs, 0.0], [w_hs, 0.0])(t[sel])
        pitch[sel] = th
        sole[sel] = heel + dh * axis(th)
        # flat until the next heel rise (or the end)
        nxt = sws[i + 1].t_hr if i + 1 < len(sws) else np.inf
        sel = (t >= sw.t_ff) & (t < nxt)
        sole[sel] = land
        pitch[sel] = 0.0
        x_flat = sw.x_to
    return sole, pitch, contact


# ---------------------------------------------------------------------------------------------------
# pelvis


def _support_signal(t: Array, swings: list[Swing], beta: Array, shift_s: float) -> Array:
    """+1 on the left foot, -1 on the right, smooth transitions around each double support; 0 standing.

    ``beta`` ``(N,)`` in [0, 1]: how far a transition reaches into the neighbouring single supports
    (0 = only inside double support, quasi-static; ~1 = continuous sway, dynamic walking).
    """
    # knots: (time centre, half-width, value after)
    c = np.zeros(len(t))
    stance_of = {"l": 1.0, "r": -1.0}
    events: list[tuple[float, float, float]] = []
    first = swings[0]
    # weight shift onto the stance foot before the first lift-off
    events.append((first.t_lo - shift_s / 2, shift_s / 2, -stance_of[first.side]))
    for k in range(len(swings) - 1):
        a, b = swings[k], swings[k + 1]
        ds0, ds1 = a.t_hs, b.t_lo  # double support between landing of a and lift-off of b
        sw_a = a.t_hs - a.t_lo
        sw_b = b.t_hs - b.t_lo
        cen = 0.5 * (ds0 + ds1)
        bi = float(np.interp(cen, t, beta))
        half = 0.5 * (ds1 - ds0) + bi * 0.5 * min(sw_a, sw_b)
        events.append((cen, max(half, 1e-3), -stance_of[b.side]))
    last = swings[-1]
    events.append((last.t_hs + shift_s / 2, shift_s / 2, 0.0))
    val = 0.0
    for cen, half, new in events:
        c = np.where(t >= cen - half, val + (new - val) * _minjerk((t - (cen - half)) / (2 * half)), c)
        val = new
    return c


def _bumps(t: Array, swings: list[Swing], amp: list[float]) -> Array:
    """Sum of sin^2 bumps over each swing, amplitude ``amp[k]`` (signed)."""
    out = np.zeros(len(t))
    for sw, a in zip(swings, amp, strict=True):
        sel = (t >= sw.t_lo) & (t < sw.t_hs)
        tau = (t[sel] - sw.t_lo) / (sw.t_hs - sw.t_lo)
        out[sel] += a * np.sin(np.pi * tau) ** 2
    return out


# ---------------------------------------------------------------------------------------------------
# the whole motion


@dataclass
class Motion:
    """The generated motion on the capture's frame grid (world frame, metres, radians)."""

    time_s: Array
    body: Body
    pelvis: Array  # (N, 3)
    r_pelvis: Array  # (N, 3, 3)
    pelvis_ypr: Array  # (N, 3) yaw roll pitch
    hip: dict[str, Array]
    knee: dict[str, Array]
    ankle: dict[str, Array]
    sole: dict[str, Array]
    contact: dict[str, Array]
    angles: dict[str, Array]  # side -> (N, 6)
    rotations: dict[str, Array]  # pelvis, thigh_l, shank_l, foot_l, ...
    plan: Plan
    gait: Gait
    foot_yaw: dict[str, float]


def simulate(cfg: SynthConfig, profile: list[tuple[float, float]] | None = None) -> Motion:
    """Plan and solve the whole walk on the frame grid ``n / rate_hz`` (noise-free).

    Raises:
        ValueError: impossible requests (duration too short, stop before the start).
    """
    body = body_from_height(cfg.height_m, step_width_ratio=cfg.step_width_ratio)
    plan, gait = plan_walk(cfg, body, profile or [])
    n = int(round(plan.duration_s * cfg.rate_hz)) + 1
    t = np.arange(n) / cfg.rate_hz
    leg = body.leg_length_m
    swings = plan.swings
    v = np.interp(t, plan.t, plan.v, right=0.0)
    xp = np.interp(t, plan.t, plan.x)
    vh = v / math.sqrt(G * leg)
    # feet
    w2 = 0.5 * body.ankle_spacing_m
    toe_out = math.radians(cfg.toe_out_deg)
    foot_yaw = {"l": toe_out, "r": -toe_out}
    sole0: dict[str, Array] = {}
    pitch: dict[str, Array] = {}
    contact: dict[str, Array] = {}
    for s, sign in (("l", 1.0), ("r", -1.0)):
        sole0[s], pitch[s], contact[s] = foot_motion(t, swings, s, sign * w2, foot_yaw[s], body)
    # pelvis orientation
    rel = [abs(sw.length_m) / leg for sw in swings]
    deg = math.radians
    yaw_knots_t = [plan.t_go] + [sw.t_hs for sw in swings] + [swings[-1].t_hs + cfg.weight_shift_s]
    yaw_knots_v = [0.0] + [(-1.0 if sw.side == "l" else 1.0) * min(deg(cfg.pelvis_yaw_deg) * r, deg(6.0))
                           for sw, r in zip(swings, rel, strict=True)] + [0.0]
    yaw_knots_v[-2] = 0.0  # the closing step ends square
    kt, idx = np.unique(np.asarray(yaw_knots_t), return_index=True)
    yaw = PchipInterpolator(kt, np.asarray(yaw_knots_v)[idx], extrapolate=False)(t)
    yaw = np.nan_to_num(yaw, nan=0.0)
    roll = _bumps(t, swings, [(1.0 if sw.side == "r" else -1.0) * min(deg(cfg.pelvis_roll_deg) * r, deg(5.0))
                              for sw, r in zip(swings, rel, strict=True)])
    pitch_p = _bumps(t, swings, [min(deg(cfg.pelvis_pitch_deg) * r, deg(3.0)) for r in rel])
    r_pelvis = mm(rot_z(yaw), mm(rot_x(roll), rot_y(pitch_p)))
    # lateral shift towards the stance foot
    frac = np.clip(vh / 0.45, 0.0, 1.0)
    shift = w2 * (cfg.lateral_shift_slow + (cfg.lateral_shift_fast - cfg.lateral_shift_slow) * frac)
    beta = np.clip(vh / 0.3, 0.0, 1.0) * 0.9
    support = _support_signal(t, swings, beta, cfg.weight_shift_s)
    yp = shift * support
    # the shift amplitude follows the speed; keep it smooth where the speed is ~0 (standing)
    # pelvis height: as high as both legs reach with the least knee flexion, eroded + smoothed
    knee_min = np.radians(cfg.knee_min_deg + cfg.knee_min_fast_deg * frac)
    l1, l2 = body.thigh_length_m, body.shank_length_m
    reach = np.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * np.cos(knee_min))
    r_foot: dict[str, Array] = {}
    ankle: dict[str, Array] = {}
    allowed = np.full(n, np.inf)
    hip_off: dict[str, Array] = {}
    for s, sign in (("l", 1.0), ("r", -1.0)):
        r_foot[s] = mm(rot_z(np.full(n, foot_yaw[s])), rot_y(pitch[s]))
        ankle[s] = sole0[s] + mv(r_foot[s], np.array([0.0, 0.0, body.ankle_height_m]))
        hip_off[s] = mv(r_pelvis, np.array([0.0, sign * 0.5 * body.hip_spacing_m, 0.0]))
        dx = xp + hip_off[s][:, 0] - ankle[s][:, 0]
        dy = yp + hip_off[s][:, 1] - ankle[s][:, 1]
        zmax = ankle[s][:, 2] + np.sqrt(np.maximum(reach * reach - dx * dx - dy * dy, 0.0)) - hip_off[s][:, 2]
        allowed = np.minimum(allowed, zmax)
    half = max(1, int(round(cfg.pelvis_smooth_s * cfg.rate_hz)))
    eroded = minimum_filter1d(allowed, size=2 * half + 1, mode="nearest")
    kernel = np.hanning(2 * half + 3)[1:-1]
    kernel /= kernel.sum()
    padded = np.pad(eroded, half, mode="edge")
    zp = np.convolve(padded, kernel, mode="valid") - 1e-6
    zp = np.minimum(zp, allowed - 1e-6)
    pelvis = np.stack([xp + cfg.start_x_m, yp + cfg.start_y_m, zp], axis=1)
    hip: dict[str, Array] = {}
    knee: dict[str, Array] = {}
    sole: dict[str, Array] = {}
    angles: dict[str, Array] = {}
    rots: dict[str, Array] = {"pelvis": r_pelvis}
    origin = np.array([cfg.start_x_m, cfg.start_y_m, 0.0])
    for s in SIDES:
        ankle[s] = ankle[s] + origin
        hip[s] = pelvis + hip_off[s]
        angles[s] = leg_ik(r_pelvis, hip[s], ankle[s], r_foot[s], body)
        fk = leg_fk(r_pelvis, hip[s], angles[s], body)
        knee[s] = fk["knee"]
        ankle[s] = fk["ankle"]  # equal to the target to ~1e-12 m
        sole[s] = fk["sole"]
        rots[f"thigh_{s}"], rots[f"shank_{s}"], rots[f"foot_{s}"] = fk["r_thigh"], fk["r_shank"], fk["r_foot"]
    ypr = np.stack(zxy_angles(r_pelvis), axis=1)
    return Motion(t, body, pelvis, r_pelvis, ypr, hip, knee, ankle, sole, contact, angles, rots, plan, gait, foot_yaw)


# ---------------------------------------------------------------------------------------------------
# LEDs, noise, occlusion, the CSV


def led_positions(motion: Motion, offsets: dict[str, tuple[str, Array]]) -> dict[str, Array]:
    """Noise-free LED positions ``(N, 3)`` [m] (world) by canonical name."""
    origins = {"pelvis": motion.pelvis}
    for s in SIDES:
        origins[f"thigh_{s}"] = motion.hip[s]
        origins[f"shank_{s}"] = motion.knee[s]
        origins[f"foot_{s}"] = motion.ankle[s]
    return {name: origins[seg] + mv(motion.rotations[seg], off) for name, (seg, off) in offsets.items()}


def occlusion_mask(n: int, rate_hz: float, level: str, rng: np.random.Generator, n_leds: int) -> Array:
    """``(N, n_leds)`` bool, True = seen. Gaps: Poisson starts, log-uniform lengths (2 frames .. max)."""
    seen = np.ones((n, n_leds), bool)
    per_min, longest = OCCLUSION_TABLE[level]
    if per_min <= 0:
        return seen
    duration = n / rate_hz
    shortest = 2.0 / rate_hz
    for j in range(n_leds):
        k = rng.poisson(per_min * duration / 60.0)
        starts = rng.uniform(0.0, duration, size=k)
        lengths = np.exp(rng.uniform(math.log(shortest), math.log(max(longest, shortest * 1.01)), size=k))
        for s0, ln in zip(starts, lengths, strict=True):
            a = int(s0 * rate_hz)
            b = min(n, a + max(2, int(round(ln * rate_hz))))
            seen[a:b, j] = False
    return seen


def world_to_phasespace(p: Array, heading_deg: float) -> Array:
    """World (X fwd, Y left, Z up) [m] -> PhaseSpace [mm] (Y up, Z = -world Y), turned by heading about up."""
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    xw = c * p[..., 0] - s * p[..., 1]
    yw = s * p[..., 0] + c * p[..., 1]
    return np.stack([xw, p[..., 2], -yw], axis=-1) * 1000.0


def capture_table(motion: Motion, cfg: SynthConfig, offsets: dict[str, tuple[str, Array]]) -> Array:
    """``(N, 2 + 4 * 21)`` array: frame, time, then x y z [mm] and cond per LED id (noise and gaps applied)."""
    rng = np.random.default_rng(cfg.seed)
    pos = led_positions(motion, offsets)
    n = len(motion.time_s)
    out = np.empty((n, 2 + 4 * len(LEDS)))
    out[:, 0] = np.arange(n)
    out[:, 1] = motion.time_s
    noise = rng.normal(0.0, cfg.noise_mm, size=(n, len(LEDS), 3)) if cfg.noise_mm > 0 else np.zeros((n, len(LEDS), 3))
    seen = occlusion_mask(n, cfg.rate_hz, cfg.occlusion, rng, len(LEDS))
    for j, (led_id, name, _seg) in enumerate(LEDS):
        ps = world_to_phasespace(pos[name], cfg.heading_deg) + noise[:, j]
        ps = np.round(ps, 2)
        ps[~seen[:, j]] = 0.0
        col = 2 + 4 * led_id
        out[:, col:col + 3] = ps
        out[:, col + 3] = np.where(seen[:, j], 1.0, -1.0)
    return out


def csv_bytes(table: Array, *, gz: bool) -> bytes:
    """The PhaseSpace wide CSV text of ``capture_table`` (gzip with mtime 0 when ``gz``): deterministic."""
    header = ["frame", "time_s"] + [f"{i}_{c}" for i, _, _ in LEDS for c in ("x", "y", "z", "cond")]
    fmt = "%d,%.6f," + ",".join(["%.2f,%.2f,%.2f,%d"] * len(LEDS))
    rows = [fmt % tuple(r) for r in table.tolist()]
    text = (",".join(header) + "\n" + "\n".join(rows) + "\n").encode()
    text = text.replace(b"-0.00,", b"0.00,")
    return gzip.compress(text, compresslevel=9, mtime=0) if gz else text


# ---------------------------------------------------------------------------------------------------
# truth


def truth_frame(motion: Motion) -> pd.DataFrame:
    """The kinematics Parquet columns of the contract, noise-free, on the capture's grid."""
    cols: dict[str, Array] = {"time_s": motion.time_s}
    for joint, src in (("hip", motion.hip), ("knee", motion.knee), ("ankle", motion.ankle)):
        for s in SIDES:
            for i, c in enumerate("xyz"):
                cols[f"{joint}_centre_{s}_{c}"] = src[s][:, i]
    for i, c in enumerate("xyz"):
        cols[f"pelvis_{c}"] = motion.pelvis[:, i]
    cols["pelvis_yaw"], cols["pelvis_roll"], cols["pelvis_pitch"] = (motion.pelvis_ypr[:, i] for i in range(3))
    for s in SIDES:
        for i, a in enumerate(ANGLE_NAMES):
            cols[f"{a}_{s}"] = motion.angles[s][:, i]
    for s in SIDES:
        for i, c in enumerate("xyz"):
            cols[f"sole_{s}_{c}"] = motion.sole[s][:, i]
    for s in SIDES:
        cols[f"contact_{s}"] = motion.contact[s]
    return pd.DataFrame(cols)


def _median(vals: list[float]) -> float:
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.median(vals)) if vals else float("nan")


def truth_summary(motion: Motion, cfg: SynthConfig, offsets: dict[str, tuple[str, Array]],
                  profile: list[tuple[float, float]]) -> dict[str, Any]:
    """The kinematics JSON keys (events, steps, walking parameters, body) plus the synth parameters."""
    t = motion.time_s
    swings = motion.plan.swings
    events = []
    for sw in swings:
        events.append({"side": sw.side, "kind": "toe_off", "time_s": sw.t_lo})
        events.append({"side": sw.side, "kind": "heel_strike", "time_s": sw.t_hs})
    events.sort(key=lambda e: (e["time_s"], e["side"]))
    steps = []
    for k, sw in enumerate(swings):
        sel = (t >= sw.t_lo) & (t <= sw.t_hs)
        height = float(motion.sole[sw.side][sel, 2].max()) if sel.any() else 0.0
        nxt = next((s for s in swings[k + 1:] if s.side == sw.side), None)
        other = next((s for s in swings[k + 1:] if s.side != sw.side), None)
        rec: dict[str, Any] = {"side": sw.side, "start_s": sw.t_lo, "end_s": sw.t_hs,
                               "step_length_m": sw.length_m, "step_height_m": height, "steady": sw.steady,
                               "target_speed_mps": sw.target_mps,
                               "stride_time_s": None, "speed_mps": None, "single_support_s": None,
                               "double_support_s": None, "duty_ratio": None}
        if nxt is not None and other is not None and other.t_lo < nxt.t_lo:
            period = nxt.t_lo - sw.t_lo
            single = (sw.t_hs - sw.t_lo) + (other.t_hs - other.t_lo)
            double = period - single
            rec.update(stride_time_s=period, speed_mps=sw.length_m / period, single_support_s=single,
                       double_support_s=double, duty_ratio=single / double)
        steps.append(rec)
    steady = [s for s in steps if s["steady"] and s["stride_time_s"] is not None]
    pick = steady or [s for s in steps if s["stride_time_s"] is not None]
    if steady:
        # a speed profile: the summary is the level with the most steady strides (the earliest on a tie),
        # never a median across levels; steady_by_speed has every level
        counts: dict[float, int] = {}
        for s in steady:
            counts[s["target_speed_mps"]] = counts.get(s["target_speed_mps"], 0) + 1
        main = max(counts, key=lambda v: (counts[v], -min(x["start_s"] for x in steady if x["target_speed_mps"] == v)))
        pick = [s for s in steady if s["target_speed_mps"] == main]
    keys = ("step_length_m", "step_height_m", "stride_time_s", "speed_mps", "single_support_s",
            "double_support_s", "duty_ratio")
    med = {k: _median([s[k] for s in pick]) for k in keys}
    spread = {k: float(np.std([s[k] for s in pick])) if pick else None for k in keys}
    by_level = []
    for target in sorted({s["target_speed_mps"] for s in steady}):
        sel = [s for s in steady if s["target_speed_mps"] == target]
        rec = {k: _median([s[k] for s in sel]) for k in keys}
        rec.update(target_speed_mps=target, n_steps=len(sel))
        by_level.append(rec)
    summary: dict[str, Any] = {
        "speed_mps": med["speed_mps"],
        "stride_time_s": med["stride_time_s"],
        "step_length_m": med["step_length_m"],
        "step_height_m": med["step_height_m"],
        "cadence_steps_per_min": 120.0 / med["stride_time_s"] if pick else None,
        "single_support_s": med["single_support_s"],
        "double_support_s": med["double_support_s"],
        "duty_ratio": med["duty_ratio"],
        "events": events,
        "steps": steps,
        "body": motion.body.as_truth(),
        "methods": {"all": "synth ground truth (generating model, noise-free)"},
        "spread": {k: v for k, v in spread.items()},
        "trust": {k: True for k in keys},
        "n_steady_steps": len(steady),
        "steady_by_speed": by_level,
        "definitions": {
            "step_length_m": "forward travel of one foot per swing (flat foothold to flat foothold)",
            "stride_time_s": "lift-off to the same foot's next lift-off",
            "step_height_m": "largest height of the sole centre (sole point under the ankle) in the swing",
            "sole": "sole_* = the point of the sole plane under the ankle centre (ankle_height_m below it)",
            "contact": "heel strike to toe-off (rockers included: the heel or toe edge is on the floor)",
            "summary": "medians over the steady strides (constant target speed, ramps finished) of the speed "
                       "level with the most of them (the earliest on a tie); all strides if none; "
                       "steady_by_speed: the same for every target speed of a speed profile",
            "pelvis": "mid-point of the hip centres; R_pelvis = Rz(yaw) Rx(roll) Ry(pitch)",
        },
        "synth": {
            "config": asdict(cfg),
            "speed_profile": [list(p) for p in profile],
            "speed_levels": [list(p) for p in motion.plan.levels],
            "walk_start_s": motion.plan.t_go,
            "walk_stop_s": motion.plan.t_stop,
            "duration_s": float(t[-1]),
            "n_frames": int(len(t)),
            "rate_hz": cfg.rate_hz,
            "gait_style_factor": motion.gait.style,
            "body_full": motion.body.as_dict(),
            "foot_yaw_rad": motion.foot_yaw,
            "leds": [{"id": i, "name": nm, "segment": offsets[nm][0], "offset_m": offsets[nm][1].tolist()}
                     for i, nm, _ in LEDS],
            "segment_frames": "pelvis: origin mid-hip; thigh: hip centre; shank: knee centre; foot: ankle centre;"
                              " axes x fwd, y left, z up at the neutral pose",
            "phasespace_axes": "X = world X, Y = world Z (up), Z = -world Y, in mm, after turning the world by "
                               "heading_deg about up",
            "unseen": "cond = -1 and x = y = z = 0",
        },
    }
    return summary


@dataclass
class Capture:
    """Everything one synthetic capture writes."""

    table: Array
    truth: pd.DataFrame
    summary: dict[str, Any]
    motion: Motion
    offsets: dict[str, tuple[str, Array]]


def synthesize(cfg: SynthConfig, profile: list[tuple[float, float]] | None = None) -> Capture:
    """Generate a capture and its ground truth (pure, deterministic from ``cfg.seed``)."""
    profile = profile or []
    motion = simulate(cfg, profile)
    offsets = led_offsets(motion.body, led_base_m=cfg.led_base_m)
    table = capture_table(motion, cfg, offsets)
    return Capture(table, truth_frame(motion), truth_summary(motion, cfg, offsets, profile), motion, offsets)
