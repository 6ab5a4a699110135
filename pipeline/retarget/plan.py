"""The retarget stage: a person's walk (processed/kinematics) -> a robot walking sample (processed/samples).

The whole transform, in order (each step a function of its own module):

1. the person's steady swings (``compose.human_swings`` / ``steady_swings``);
2. geometric scaling k_ij of hip and ankle (sole) trajectories after translating by the ankle marker
   (``scale``), and time scaling (Froude or fixed, stretched to the robot's speed and period limits);
3. the footstep plan: squat, accelerating steps, the scaled steady steps, decelerating and closing
   steps, stand up (``compose.compose_plan``); feet flat on the floor in contact, the scaled swing shape
   and height in the air (``compose.sample_plan``); the ZMP reference (``compose.zmp_reference``);
4. balance: the CoM planned by preview control from the ZMP reference, the pelvis' horizontal trajectory
   corrected until the whole-body CoM (robot FK) follows it (``balance``); the pelvis height from the
   scaled hip, lowered as much as the leg's reach needs;
5. leg IK of the pelvis and sole trajectories (``pipeline.robot.kinematics.legs_ik``);
6. joint angle limits by CoM shift and quintic re-planning (``limits.enforce_angle_limits``);
7. joint velocity limits by local time stretching (``limits.time_stretch``), CoM height kept;
8. flat-foot compensation of any residual sole tilt in contact (``flatfoot.compensate``);
9. moving average and per-segment fits of every joint (``fit``), the chosen family stored;
10. every constraint recomputed from the final trajectory with the robot FK (``checks.check_sample``);
    if the fitted trajectory breaks one, the smoothed unfitted trajectory is checked instead; if that
    fails too the trial is unusable (TrialUnusable with the reasons), and nothing is written.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import param
from pipeline.errors import TrialUnusable, UnreachableError
from pipeline.retarget import checks as chk
from pipeline.retarget import balance, compose, fit, flatfoot, limits, scale
from pipeline.retarget.balance import BalanceConfig
from pipeline.robot import kinematics as kin
from pipeline.robot.model import ROLES, RobotModel

# --------------------------------------------------------------------------------------------------------
# configuration ([retarget] of configs/pipeline.toml)


@dataclass(frozen=True)
class RetargetConfig:
    """The ``[retarget]`` table: every tunable number of the stage, with its unit."""

    robot: str = param("gorobot2", doc="robot name in configs/robots/ (or a TOML path)")
    control_rate_hz: float = param(1000.0, unit="Hz", min=100.0, max=2000.0,
                                   doc="rows per second of the sample (the CoM is planned at this rate)")
    # scaling
    time_scaling: str = param("froude", choices=("froude", "fixed"), doc="t_R = t_H sqrt(L_R/L_H) or fixed")
    fixed_time_factor: float = param(1.0, min=0.01, max=100.0, doc="t_R / t_H when time_scaling = fixed")
    max_speed_mps: float = param(0.22, unit="m/s", min=0.005, max=1.0, doc="fastest robot walk allowed")
    min_period_s: float = param(1.4, unit="s", min=0.5, max=60.0, doc="shortest robot stride time allowed")
    max_step_length_m: float = param(0.34, unit="m", min=0.01, max=0.5, doc="longest robot step (one swing)")
    max_step_leg_ratio: float = param(0.70, min=0.05, max=1.5,
                                      doc="longest robot step / its leg length (0.70: GOROBOT-II's 0.34 m)")
    min_step_height_m: float = param(0.02, unit="m", min=0.005, max=0.2, doc="lowest swing clearance")
    max_step_height_m: float = param(0.05, unit="m", min=0.005, max=0.2, doc="highest swing clearance")
    k_hip_forward: float = param(0.0, min=0.0, max=10.0, doc="k_11 override (0 = from geometry)")
    k_hip_lateral: float = param(0.0, min=0.0, max=10.0, doc="k_12 override (0 = from geometry)")
    k_hip_vertical: float = param(0.0, min=0.0, max=10.0, doc="k_13 override (0 = from geometry)")
    k_ankle_forward: float = param(0.0, min=0.0, max=10.0, doc="k_21 override (0 = from geometry)")
    k_ankle_lateral: float = param(0.0, min=0.0, max=10.0, doc="k_22 override (0 = from geometry)")
    k_ankle_vertical: float = param(0.0, min=0.0, max=10.0, doc="k_23 override (0 = from geometry)")
    # composition
    trim_swings: int = param(1, min=0, max=10, doc="swings dropped at each end of the person's walk")
    n_steady_cycles: int = param(2, min=0, max=100, doc="steady gait cycles used (0 = all)")
    min_steady_cycles: int = param(1, min=1, max=100, doc="fewer steady cycles make the trial unusable")
    first_double_support: str = param(
        "cycle_end", choices=("measured", "cycle_end"),
        doc="the first steady swing's double support when the record began during it (a walk through the "
            "capture volume): measured (else unusable), or cycle_end: the double support that closes the same "
            "gait cycle, from the last steady landing to that foot's next lift-off, when the record has it and "
            "the trial does not start standing")
    n_accel_steps: int = param(2, min=0, max=10, doc="accelerating steps before the steady cycles")
    n_decel_steps: int = param(2, min=0, max=10, doc="decelerating steps after them (then a closing step)")
    hold_s: float = param(1.0, unit="s", min=0.0, max=10.0, doc="standing still at each end")
    squat_s: float = param(2.0, unit="s", min=0.2, max=20.0, doc="squatting down / standing up")
    shift_s: float = param(1.0, unit="s", min=0.2, max=10.0, doc="first and last weight shift")
    transition_step_height_m: float = param(0.03, unit="m", min=0.005, max=0.2,
                                            doc="clearance of the accelerating and decelerating steps")
    min_foot_gap_m: float = param(0.02, unit="m", min=0.0, max=0.2, doc="smallest gap between the feet")
    swing_shape: str = param("human", choices=("human", "minjerk"), doc="the person's swing shape or min jerk")
    zmp_forward_offset_m: float = param(0.0, unit="m", min=-0.05, max=0.05,
                                        doc="ZMP reference ahead of the stance sole centre")
    # pelvis height
    stand_leg_extension: float = param(0.97, min=0.5, max=0.999,
                                       doc="hip-ankle distance / reach when standing (not straight: no singularity)")
    walk_leg_extension: float = param(0.95, min=0.5, max=0.999,
                                      doc="largest hip-ankle distance / reach while walking")
    pelvis_oscillation_gain: float = param(1.0, min=0.0, max=2.0,
                                           doc="share of the scaled hip's vertical oscillation kept")
    # limits
    limit_margin_deg: float = param(1.0, unit="deg", min=0.0, max=10.0, doc="how far inside a limit a fix aims")
    limit_ramp_s: float = param(0.3, unit="s", min=0.01, max=5.0, doc="ts of the CoM-shift / quintic re-plan")
    max_com_shift_m: float = param(0.05, unit="m", min=0.0, max=0.2, doc="largest CoM shift tried")
    velocity_safety: float = param(0.9, min=0.1, max=1.0, doc="velocities are stretched to this share of the limit")
    min_double_support_s: float = param(0.05, unit="s", min=0.0, max=5.0,
                                        doc="a lengthened swing takes its time from the double support down to this")
    swing_stretch_iterations: int = param(3, min=0, max=10,
                                          doc="re-plans lengthening the swings until their joint speeds fit the "
                                              "limits before balance (0 = only the local time stretch after it)")
    flatfoot_rule: str = param("margin", choices=("margin", "printed"), doc="flat-foot shares (PAPER 3.3 note)")
    # smoothing and fitting
    smoothing_window_s: float = param(0.02, unit="s", min=0.0, max=1.0, doc="moving-average window (2n+1)/rate")
    fit_family: str = param("sines", choices=("sines", "fourier", "gaussian"), doc="family the sample stores")
    fit_terms: int = param(8, min=1, max=20, doc="terms of every fit family")
    fit_rate_hz: float = param(50.0, unit="Hz", min=5.0, max=1000.0, doc="samples per second the fits use")
    fit_segment: str = param("support", choices=("support", "step", "cycle"),
                             doc="fit segments: every support phase, every step, or every gait cycle")
    fit_blend_s: float = param(0.2, unit="s", min=0.0, max=2.0, doc="cross-fade between segment fits")
    fit_max_frequency_hz: float = param(6.0, unit="Hz", min=0.1, max=100.0,
                                        doc="highest frequency a fit term may have (ripples move the ZMP)")
    fit_max_sole_error_m: float = param(0.0002, unit="m", min=0.0, max=0.01,
                                        doc="a fit is stored only if its stance soles stay this close to the plan")
    fit_compare: bool = param(True, doc="fit all three families (the table); false: only the chosen one")
    # checks
    max_sole_tilt_deg: float = param(0.5, unit="deg", min=0.0, max=10.0, doc="sole pitch/roll allowed in contact")
    min_zmp_margin_m: float = param(0.010, unit="m", min=0.0, max=0.1, doc="planned ZMP margin required")
    min_multibody_zmp_margin_m: float = param(0.005, unit="m", min=-0.1, max=0.1,
                                       doc="margin required of the multi-body ZMP of the stored trajectory")
    floor_tolerance_m: float = param(0.001, unit="m", min=0.0, max=0.01, doc="how far a foot may dip below z = 0")
    max_contact_error_m: float = param(0.002, unit="m", min=0.0, max=0.05,
                                       doc="FK sole vs planned sole while on the ground")
    balance: BalanceConfig = field(default_factory=BalanceConfig)

    def thresholds(self) -> chk.Thresholds:
        return chk.Thresholds(self.max_sole_tilt_deg, self.min_zmp_margin_m, self.min_multibody_zmp_margin_m,
                              self.floor_tolerance_m, self.max_contact_error_m)

    def validate(self) -> None:
        if self.min_step_height_m > self.max_step_height_m:
            raise ValueError("min_step_height_m must not exceed max_step_height_m")


# --------------------------------------------------------------------------------------------------------
# helpers


def robot_geometry(model: RobotModel) -> scale.Geometry:
    """The robot's k_ij lengths: leg (hip centre to sole), ankle height, hip and ankle spacing [m]."""
    leg = model.legs["l"]
    return scale.Geometry(leg.leg_length_m, leg.ankle_to_sole_m, model.hip_spacing_m, model.ankle_spacing_m)


def _human_arrays(df: pd.DataFrame, trial: str) -> dict[str, Any]:
    need = ["time_s"] + [f"sole_{s}_{a}" for s in "lr" for a in "xyz"] + ["contact_l", "contact_r"]
    need += ["pelvis_x", "pelvis_y", "pelvis_z"]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise TrialUnusable(trial, "retarget", f"kinematics lacks columns {', '.join(missing)}")
    return {
        "t": df["time_s"].to_numpy(float),
        "soles": {s: df[[f"sole_{s}_x", f"sole_{s}_y", f"sole_{s}_z"]].to_numpy(float) for s in "lr"},
        "contact": {s: df[f"contact_{s}"].to_numpy(bool) for s in "lr"},
        "pelvis": df[["pelvis_x", "pelvis_y", "pelvis_z"]].to_numpy(float),
    }


@dataclass(frozen=True)
class StraightStretch:
    """The part of the person's walk the cycle is taken from (the kinematics JSON's ``straight``): its time
    span [s] and heading [rad] in the kinematics world frame. A whole straight trial keeps the world +X
    that ingest aligned its walking direction with (heading 0, nothing rotated)."""

    whole_trial: bool
    start_s: float
    end_s: float
    heading_rad: float

    def as_dict(self) -> dict[str, Any]:
        return {"whole_trial": self.whole_trial, "start_s": self.start_s, "end_s": self.end_s,
                "heading_deg": float(np.degrees(self.heading_rad))}


def straight_stretch(info: dict[str, Any], t: np.ndarray, trial: str) -> StraightStretch:
    """The straight stretch kinematics chose (``info["straight"]``); the whole trial when the JSON has none
    (older kinematics, synth truth)."""
    st = info.get("straight")
    if not isinstance(st, dict) or st.get("whole_trial", True):
        return StraightStretch(True, float(t[0]), float(t[-1]), 0.0)
    try:
        return StraightStretch(False, float(st["start_s"]), float(st["end_s"]), float(np.radians(st["heading_deg"])))
    except (KeyError, TypeError, ValueError):
        raise TrialUnusable(trial, "retarget", "kinematics JSON: straight stretch without start_s, end_s and "
                                               "heading_deg") from None


def _along_stretch(h: dict[str, Any], stretch: StraightStretch) -> dict[str, Any]:
    """The person's soles and pelvis turned about the vertical by minus the stretch's heading, so that the
    stretch walks along +X (what the rest of the stage takes as forward)."""
    c, s = np.cos(stretch.heading_rad), np.sin(stretch.heading_rad)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # R_z(-heading)
    return dict(h, soles={k: v @ rot.T for k, v in h["soles"].items()}, pelvis=h["pelvis"] @ rot.T)


def close_first_cycle(steady: list[compose.HumanSwing], t: np.ndarray, contact: dict[str, np.ndarray], *,
                      end_s: float, standing_start_s: float) -> tuple[list[compose.HumanSwing], float | None]:
    """The steady swings with the first one's unmeasured double support taken from the end of the cycle.

    A capture that begins mid-walk (OpenCap's single strides) has no landing of the other foot before its
    first lift-off, so that swing's double support before it is not in the record. The gait cycle from that
    lift-off to the same foot's next one is, though: its two swings and the double support between them,
    and the double support after the last steady landing, up to that next lift-off, which is the same phase
    of the next cycle. With both feet down throughout it, and the trial not starting from standing (then
    the first swing is a start, not a steady step), it is the first swing's double support: the robot's
    steady cycle is the person's measured cycle, begun at a different phase. Returns the swings and the
    double support used [s] (None: nothing to close, or not closable).
    """
    if not steady or np.isfinite(steady[0].ds_before_s) or standing_start_s > 0:
        return steady, None
    if any(not np.isfinite(w.ds_before_s) for w in steady[1:]) or steady[-1].side == steady[0].side:
        return steady, None
    b = int(np.searchsorted(t, steady[-1].land_s))
    c_first = np.asarray(contact[steady[0].side], dtype=bool)
    c_last = np.asarray(contact[steady[-1].side], dtype=bool)
    lifts = np.flatnonzero(np.diff(c_first.astype(int)) == -1) + 1
    nxt = lifts[lifts > b]
    if nxt.size == 0 or t[nxt[0]] > end_s:
        return steady, None
    i = int(nxt[0])
    if not (c_first[b:i].all() and c_last[b:i].all()):
        return steady, None
    ds = float(t[i] - t[b])
    return [dataclasses.replace(steady[0], ds_before_s=ds), *steady[1:]], ds


def _stride_times(swings: list[compose.HumanSwing]) -> np.ndarray:
    out = []
    for s in "lr":
        lifts = [w.lift_s for w in swings if w.side == s]
        out += list(np.diff(lifts))
    return np.asarray(out)


@dataclass
class Sample:
    """The stage's result: the sample frame, its metadata (without provenance) and warnings."""

    frame: pd.DataFrame
    meta: dict[str, Any]
    warnings: list[str]
    smoothed: np.ndarray | None = None  # (N, 12) the smoothed, unfitted joint angles (for benchmarks)


@dataclass
class _Traj:
    """Trajectories on the control grid while the stage works on them."""

    t: np.ndarray
    pelvis: np.ndarray
    soles: dict[str, np.ndarray]
    contact: dict[str, np.ndarray]
    support: np.ndarray
    phase: np.ndarray
    com: np.ndarray
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 12)))


def _ik(model: RobotModel, soles: dict[str, np.ndarray], pelvis: np.ndarray) -> np.ndarray:
    return kin.legs_ik(model, soles["l"], soles["r"], pelvis_pos=pelvis)


def _walk_height_limit(model: RobotModel, soles: dict[str, np.ndarray], pelvis_xy: np.ndarray,
                       extension: float) -> np.ndarray:
    """Highest pelvis z (N,) [m] at which both hip-ankle distances stay <= extension * reach."""
    out = np.full(pelvis_xy.shape[0], np.inf)
    for s in "lr":
        leg = model.legs[s]
        ankle = soles[s] - leg.sole_offset_m  # flat soles: the ankle is straight above the sole offset
        hip_xy = pelvis_xy + leg.hip_m[:2]
        d2 = ((hip_xy - ankle[:, :2]) ** 2).sum(axis=1)
        r = extension * leg.max_reach_m
        dz = np.sqrt(np.clip(r**2 - d2, 0.0, None))
        out = np.minimum(out, ankle[:, 2] + dz - leg.hip_m[2])
    return out


def _segment_boundaries(plan: compose.Plan, kind: str) -> list[float]:
    """Fit segment edges: the phase boundaries, plus per ``kind``: ``cycle`` the double-support mid-points
    after every second step, ``step`` after every step, ``support`` every lift-off and landing."""
    edges = {b for a, b in plan.phase_spans.values()}
    steps = plan.steps
    if kind == "support":
        for st in steps:
            edges.update((st.lift_s, st.land_s))
        return sorted(edges)
    every = 2 if kind == "cycle" else 1
    count = 0
    for a, b in zip(steps[:-1], steps[1:], strict=True):
        count = count + 1 if a.phase == b.phase else 0
        if a.phase == b.phase and count % every == 0:
            edges.add(0.5 * (a.land_s + b.lift_s))
    return sorted(edges)


def _frame(tr: _Traj, q: np.ndarray, model: RobotModel, zmp: np.ndarray) -> pd.DataFrame:
    cols: dict[str, Any] = {"time_s": tr.t}
    for i, name in enumerate(model.joint_names):
        cols[name] = q[:, i]
    cols["phase"] = tr.phase.astype(str)
    cols["support"] = tr.support.astype(str)
    cols["com_x_m"], cols["com_y_m"], cols["com_z_m"] = tr.com[:, 0], tr.com[:, 1], tr.com[:, 2]
    cols["zmp_x_m"], cols["zmp_y_m"] = zmp[:, 0], zmp[:, 1]
    for s in "lr":
        for i, a in enumerate("xyz"):
            cols[f"sole_{s}_{a}_m"] = tr.soles[s][:, i]
    for i, a in enumerate("xyz"):
        cols[f"pelvis_{a}_m"] = tr.pelvis[:, i]
    return pd.DataFrame(cols)


# --------------------------------------------------------------------------------------------------------
# the stage


def retarget(
    kin_df: pd.DataFrame,
    info: dict[str, Any],
    model: RobotModel,
    cfg: RetargetConfig,
    /,
    *,
    trial: str,
) -> Sample:
    """The whole retarget transform of one trial (see the module docstring for the order).

    Args:
        kin_df: the kinematics frame (processed/kinematics/<t>.parquet columns).
        info: the kinematics JSON (``body``, walking parameters, ...).
        model: the robot; cfg: the ``[retarget]`` configuration; trial: the trial id (for errors).
    Raises:
        TrialUnusable: too few steady cycles, a body figure missing, or a sample that breaks a constraint
            even unfitted (the reason says which).
    """
    warnings: list[str] = []
    h = _human_arrays(kin_df, trial)
    try:
        human = scale.human_geometry(info.get("body", {}))
    except ValueError as exc:
        raise TrialUnusable(trial, "retarget", f"kinematics JSON: {exc}") from None
    robot = robot_geometry(model)
    # the cycle comes from the straight stretch kinematics chose, turned onto +X: a trial that turns gives
    # only the swings of that stretch (lift-off and landing inside it), never one across a turn
    stretch = straight_stretch(info, h["t"], trial)
    if not stretch.whole_trial:
        h = _along_stretch(h, stretch)
    swings_all = compose.human_swings(h["t"], h["soles"], h["contact"])
    if not stretch.whole_trial:
        swings_all = [w for w in swings_all if w.lift_s >= stretch.start_s and w.land_s <= stretch.end_s]
    where = "" if stretch.whole_trial else f" in the straight stretch {stretch.start_s:.2f}-{stretch.end_s:.2f} s"
    steady = compose.steady_swings(swings_all, trim=cfg.trim_swings, n_cycles=cfg.n_steady_cycles)
    if len(steady) < 2 * cfg.min_steady_cycles:
        raise TrialUnusable(trial, "retarget", f"{len(steady) // 2} steady gait cycles (of {len(swings_all)} "
                                                f"swings{where}), needs {cfg.min_steady_cycles}")
    if cfg.first_double_support == "cycle_end":
        steady, closed_ds = close_first_cycle(
            steady, h["t"], h["contact"], end_s=stretch.end_s,
            standing_start_s=float((info.get("methods") or {}).get("standing_start_s") or 0.0))
        if closed_ds is not None:
            warnings.append(f"{trial}: the record begins mid-walk: the first steady swing's double support "
                            f"({closed_ds:.3f} s) is the one that closes the same gait cycle")
    # a walk of about one step: the first swing has no measured double support before it (NaN), which
    # would make the whole plan's duration NaN
    untimed = [w for w in steady if not np.all(np.isfinite([w.lift_s, w.land_s, w.ds_before_s]))]
    if untimed:
        raise TrialUnusable(trial, "retarget", f"{len(untimed)} of the {len(steady)} steady swings have no measured "
                                                "double support before them (a walk of about one step)")

    # --- 1-2: scaling -------------------------------------------------------------------------------
    human_len = float(np.median([w.end[0] - w.start[0] for w in steady]))
    if human_len < 0:
        raise TrialUnusable(trial, "retarget", f"the person's steady steps go backwards (median {human_len:.2f} m "
                                                "along +x): the trial turns or is not aligned with +x")
    if human_len <= 0.01:
        raise TrialUnusable(trial, "retarget", f"the person's steps are {human_len * 1000:.0f} mm long (no walk)")
    strides = _stride_times(steady)
    human_period = float(np.median(strides)) if strides.size else 2 * float(
        np.median([w.land_s - w.lift_s + w.ds_before_s for w in steady]))
    robot_len = scale.robot_step_length(human_len, human, robot, max_step_length_m=min(
        cfg.max_step_length_m, cfg.max_step_leg_ratio * robot.leg_length_m))
    ratios = scale.default_ratios(human, robot, human_step_length_m=human_len, robot_step_length_m=robot_len)
    ratios = scale.override_ratios(ratios, {k: getattr(cfg, k) for k in ratios.as_dict()})
    ts = scale.time_scaling(method=cfg.time_scaling, human_period_s=human_period,
                            robot_step_length_m=human_len * ratios.ankle[0],
                            human=human, robot=robot, fixed_factor=cfg.fixed_time_factor,
                            max_speed_mps=cfg.max_speed_mps, min_period_s=cfg.min_period_s)
    if ts.stretch > 1.0:
        warnings.append(f"{trial}: robot time stretched x{ts.stretch:.2f} beyond {ts.method} scaling ({ts.reason})")
    factor = ts.factor
    first = steady[0]
    origin = np.array([first.other_end[0], 0.5 * (first.start[1] + first.other_end[1]), 0.0])
    origin[2] = 0.0
    mid_soles = 0.5 * (h["soles"]["l"][:, 1] + h["soles"]["r"][:, 1])
    if not stretch.whole_trial:
        # the lateral reference is the midline of the chosen cycles: a stretch may bend within its allowed
        # deviation, and its mean over other frames (a standing end) would put a foot across the midline
        mid_soles = mid_soles[(h["t"] >= first.lift_s) & (h["t"] <= steady[-1].land_s)]
    mid_y = float(np.nanmean(mid_soles))
    origin[1] = mid_y
    half_w = robot.ankle_spacing_m / 2
    min_half = (model.foot_width_m + cfg.min_foot_gap_m) / 2
    steady_steps: list[compose.SteadyStep] = []
    for w in steady:
        end = scale.scale_points(w.end[None, :], origin=origin, k=ratios.ankle)[0]
        oth = scale.scale_points(w.other_end[None, :], origin=origin, k=ratios.ankle)[0]
        height = float(np.clip(w.height_m * ratios.ankle[2], cfg.min_step_height_m, cfg.max_step_height_m))
        shape = cfg.swing_shape == "human"
        steady_steps.append(compose.SteadyStep(
            w.side, float(end[0] - oth[0]), float(end[1]), (w.land_s - w.lift_s) * factor,
            w.ds_before_s * factor, height, w.progress if shape else None, w.lift if shape else None))
    # the scaled hip: its vertical oscillation about its mean, on the robot's steady time axis
    hip_scaled = scale.scale_points(h["pelvis"], origin=origin, k=ratios.hip)

    leg = model.legs["l"]
    stand_z = float(leg.ankle_to_sole_m + cfg.stand_leg_extension * leg.max_reach_m - leg.hip_m[2])
    hz = hip_scaled[:, 2]
    hsel = (h["t"] >= first.lift_s) & (h["t"] <= steady[-1].land_s)
    # hip centres can be NaN where clean left a long gap: interpolate the oscillation over the seen frames
    hok = hsel & np.isfinite(hz)
    # the scaled hip is the hip centre's height; the pelvis (base) frame sits hip_m above or below it
    human_z = float(np.mean(hz[hok])) - float(leg.hip_m[2]) if hok.any() else stand_z

    # --- 3: footstep plan, with swings slow enough for the joint velocity limits --------------------
    # A fast person's scaled swing can need more joint speed than the robot has. Stretching time locally
    # after the balance plan (step 7) slows the swing but leaves the CoM plan made for the fast one: the
    # planned ZMP then leaves the reference (p176_v032: 4.5 mm margin). So the swing durations are set
    # here, before preview control: the IK of a first pelvis guess measures the joint speeds of every
    # swing, and every swing is lengthened by what the worst needs, taken from the double support before it
    # (down to min_double_support_s) so that the stride time is kept where it can be.
    swing_stretch = 1.0
    for it in range(cfg.swing_stretch_iterations + 1):
        # the time a swing gains comes out of the double support before it, down to min_double_support_s:
        # the person's stride time (so the speed) is kept while it can be
        steps_now = [dataclasses.replace(
            s, swing_s=s.swing_s * swing_stretch,
            ds_s=max(s.ds_s - s.swing_s * (swing_stretch - 1.0), min(s.ds_s, cfg.min_double_support_s)))
            for s in steady_steps]
        plan = compose.compose_plan(
            steps_now, half_width_m=max(half_w, min_half), hold_s=cfg.hold_s, squat_s=cfg.squat_s,
            shift_s=cfg.shift_s, n_accel=cfg.n_accel_steps, n_decel=cfg.n_decel_steps,
            transition_height_m=float(np.clip(cfg.transition_step_height_m, cfg.min_step_height_m,
                                              cfg.max_step_height_m)),
            min_half_width_m=min_half)
        tl = compose.sample_plan(plan, cfg.control_rate_hz)
        t = tl.t
        zmp_ref = compose.zmp_reference(plan, t, forward_offset_m=cfg.zmp_forward_offset_m)

        # pelvis height: standing, and the scaled hip's oscillation during the steady steps (the person's
        # steady span mapped linearly onto the robot's)
        osc = np.zeros(t.size)
        a, b = plan.phase_spans["steady"]
        steady_sel = tl.phase == "steady"
        th = first.lift_s + (t[steady_sel] - a) / max(b - a, 1e-9) * (steady[-1].land_s - first.lift_s)
        if hok.sum() >= 2:
            osc_h = hz - np.mean(hz[hok])
            osc[steady_sel] = np.interp(th, h["t"][hok], osc_h[hok]) * cfg.pelvis_oscillation_gain
        # fade the oscillation in and out over one step so the pelvis height stays smooth
        fade_s = max(plan.steps[0].land_s - plan.steps[0].lift_s, 0.1)
        osc *= fit.smootherstep((t - a) / fade_s) * (1 - fit.smootherstep((t - (b - fade_s)) / fade_s))

        # --- 4: balance: CoM plan, pelvis height, pelvis correction ----------------------------------
        walk = plan.phase_spans["accelerate"][0], plan.phase_spans["decelerate"][1]
        wsel = (t >= walk[0]) & (t <= walk[1])
        target = min(human_z, stand_z) + osc

        def height(pel_xy: np.ndarray, plan: compose.Plan = plan, tl: compose.Timeline = tl,
                   wsel: np.ndarray = wsel, target: np.ndarray = target, t: np.ndarray = t) -> np.ndarray:
            # the scaled hip height, lowered by what the leg's reach needs anywhere in the walk
            z_lim = _walk_height_limit(model, tl.soles, pel_xy, cfg.walk_leg_extension)
            over = float(np.max(target[wsel] - z_lim[wsel])) if wsel.any() else 0.0
            return compose.pelvis_height_profile(plan, t, stand_m=stand_z, walk_m=target - max(over, 0.0))

        # first guess of the pelvis path: preview control of the reference with the pelvis as the CoM
        guess = balance.preview_control(t, zmp_ref, float(np.mean(target)), cfg.balance).com
        pelvis_z = height(guess)
        need = _swing_speed_ratio(model, tl, plan, np.column_stack([guess, pelvis_z])) / cfg.velocity_safety
        if need <= 1.0 or it == cfg.swing_stretch_iterations:
            break
        swing_stretch *= need * 1.02  # a little more: the balanced pelvis moves a bit differently
    if swing_stretch > 1.0:
        warnings.append(f"{trial}: swings lengthened x{swing_stretch:.2f} for the joint velocity limits")
    bp = None
    for attempt in range(6):
        try:
            bp = balance.plan_balance(model, t, tl.soles, tl.support.astype(str), pelvis_z, zmp_ref=zmp_ref,
                                      pelvis_xy0=guess, cfg=cfg.balance)
        except UnreachableError as exc:
            # the corrected pelvis wandered out of reach: walk 5 mm lower and plan again
            if attempt == 5:
                raise TrialUnusable(trial, "retarget", f"the balanced plan is out of the leg's reach: {exc}") from None
            pelvis_z = compose.pelvis_height_profile(plan, t, stand_m=stand_z, walk_m=pelvis_z - 0.005)
            continue
        guess = bp.pelvis_pos[:, :2]
        new_z = np.minimum(pelvis_z, height(guess))
        if float(np.max(pelvis_z - new_z)) < 1e-4:
            break
        pelvis_z = new_z - 1e-3
    assert bp is not None
    pelvis = bp.pelvis_pos.copy()
    q = bp.q
    com_plan = bp.com_plan.copy()

    # --- 6: joint angle limits ----------------------------------------------------------------------
    pitch_cols = np.array(["pitch" in r for r in ROLES])
    ik_fn = _ik_closure(model, tl.soles)
    pelvis_lim, q, lim_report = limits.enforce_angle_limits(
        t, pelvis, ik_fn, model.lower, model.upper, pitch_joints=pitch_cols, ts_s=cfg.limit_ramp_s,
        margin_rad=np.radians(cfg.limit_margin_deg), max_shift_m=cfg.max_com_shift_m)
    com_plan[:, :2] += (pelvis_lim - pelvis)[:, :2]  # the CoM moves with the shifted pelvis (paper 3.2)
    pelvis = pelvis_lim
    for v in lim_report.unresolved:
        # joint-space re-planning where the CoM shift could not help
        j = v.joint
        q[:, j] = limits.replan_quintic(t, q[:, j], model.lower[j], model.upper[j], ts_s=cfg.limit_ramp_s,
                                        margin=np.radians(cfg.limit_margin_deg))
        lim_report.replanned.append(j)

    tr = _Traj(t, pelvis, tl.soles, tl.contact, tl.support, tl.phase, com_plan, q)

    # --- 7: joint velocity limits -------------------------------------------------------------------
    tau, max_stretch = limits.time_stretch(t, q, model.velocity, safety=cfg.velocity_safety)
    if max_stretch > 1.0:
        tr = _stretch(tr, tau, cfg.control_rate_hz, model)
        warnings.append(f"{trial}: joint velocities locally stretched time up to x{max_stretch:.2f}")
    q = tr.q

    # --- 8: flat-foot compensation ------------------------------------------------------------------
    q, n_flat = _flat_feet(model, q, tr, cfg.flatfoot_rule)

    # --- 9: smoothing and fitting -------------------------------------------------------------------
    half = int(round(cfg.smoothing_window_s * cfg.control_rate_hz / 2))
    q_smooth = fit.moving_average(q, half_width=half)
    q_smooth, _ = _flat_feet(model, q_smooth, tr, cfg.flatfoot_rule)
    families = fit.FAMILIES if cfg.fit_compare else (cfg.fit_family,)
    bounds = _segment_boundaries(plan, cfg.fit_segment)
    if tr.t[-1] < plan.duration_s - 1e-9 or tr.t.size != t.size:
        bounds = [b * tr.t[-1] / plan.duration_s for b in bounds]  # stretched time: rough but smooth
    fits = fit.fit_segments(tr.t, q_smooth, bounds, joints=list(model.joint_names), families=families,
                            chosen=cfg.fit_family, n_terms=cfg.fit_terms, fit_rate_hz=cfg.fit_rate_hz,
                            blend_s=cfg.fit_blend_s, max_frequency_hz=cfg.fit_max_frequency_hz)
    zmp_plan = balance.cart_table_zmp(tr.t, tr.com, gravity_mps2=cfg.balance.gravity_mps2)

    # --- 10: checks on the final trajectory ---------------------------------------------------------
    fitted = fits.trajectories[cfg.fit_family]
    frame = _frame(tr, fitted, model, zmp_plan)
    report = chk.check_sample(frame, model, cfg.thresholds())
    stored = cfg.fit_family
    fallback_reason = ""
    if report["passed"] and report["max_contact_sole_error_m"] > cfg.fit_max_sole_error_m:
        # within the done-when limits, but a fit that puts a stance foot a fraction of a millimetre off
        # lands it on a corner in simulation (the CoP goes to the foot's edge): keep the exact feet
        report = dict(report, passed=False, reasons=[
            f"fitted soles {report['max_contact_sole_error_m'] * 1000:.2f} mm from the plan in contact "
            f"(fit_max_sole_error_m {cfg.fit_max_sole_error_m * 1000:.2f} mm)"])
    if not report["passed"]:
        fallback_reason = "; ".join(report["reasons"])
        frame_s = _frame(tr, q_smooth, model, zmp_plan)
        report_s = chk.check_sample(frame_s, model, cfg.thresholds())
        if not report_s["passed"]:
            raise TrialUnusable(trial, "retarget", "sample breaks its checks: " + "; ".join(report_s["reasons"]))
        frame, report, stored = frame_s, report_s, "smoothed"
        warnings.append(f"{trial}: the {cfg.fit_family} fit broke a check ({fallback_reason}); "
                        "stored the smoothed unfitted trajectory")

    meta = {
        "params": _robot_params(plan),
        "steps": [_step_dict(s) for s in plan.steps],
        "phases": {k: list(v) for k, v in plan.phase_spans.items()},
        "scaling": {"ratios": ratios.as_dict(), "time": dict(ts.as_dict(), swing_stretch=swing_stretch),
                    "origin_m": origin.tolist(),
                    "human_step_length_m": human_len, "human_period_s": human_period,
                    "robot_step_length_m": robot_len, "human_geometry": dataclasses.asdict(human),
                    "robot_geometry": dataclasses.asdict(robot),
                    "steady_human_span_s": [first.lift_s, steady[-1].land_s],
                    "steady_human_events_s": [[w.lift_s, w.land_s] for w in steady],
                    "steady_robot_span_s": list(plan.phase_spans["steady"])},
        "limits": {"com_shifts": lim_report.shifts, "replanned_joints": [model.joint_names[j] for j in
                                                                           lim_report.replanned],
                   "velocity_time_stretch": max_stretch, "flatfoot_samples": n_flat,
                   "flatfoot_rule": cfg.flatfoot_rule},
        "fit": {"table": fits.table, "chosen": cfg.fit_family, "stored": stored, "n_terms": cfg.fit_terms,
                "segments_s": [list(s) for s in fits.segments], "fallback_reason": fallback_reason,
                "summary": _fit_summary(fits.table)},
        "checks": report,
        "straight": dict(stretch.as_dict(), n_swings=len(swings_all)),
        "control_rate_hz": cfg.control_rate_hz,
        "pelvis": {"orientation": "upright (identity)", "stand_z_m": stand_z},
    }
    return Sample(frame, meta, warnings, q_smooth)


# --------------------------------------------------------------------------------------------------------
# pieces of the stage


def _swing_speed_ratio(model: RobotModel, tl: compose.Timeline, plan: compose.Plan, pelvis: np.ndarray) -> float:
    """Largest |qdot| / velocity limit during any swing of ``plan`` with the pelvis (N, 3) [m] (a guess).

    The swing leg's speed comes from the foot's motion relative to the hip, so a first pelvis guess is
    enough. An unreachable guess gives 1.0 (the balance step and the local time stretch handle it)."""
    try:
        q = _ik(model, tl.soles, pelvis)
    except UnreachableError:
        return 1.0
    ratio = np.abs(np.gradient(q, tl.t, axis=0)) / model.velocity
    sel = np.zeros(tl.t.size, dtype=bool)
    for st in plan.steps:
        sel |= (tl.t >= st.lift_s) & (tl.t <= st.land_s)
    return float(ratio[sel].max()) if sel.any() else 0.0


def _ik_or_unusable(model: RobotModel, soles: dict[str, np.ndarray], pelvis: np.ndarray, trial: str) -> np.ndarray:
    try:
        return _ik(model, soles, pelvis)
    except UnreachableError as exc:
        raise TrialUnusable(trial, "retarget", f"the plan is out of the leg's reach: {exc}") from None


def _ik_closure(model: RobotModel, soles: dict[str, np.ndarray]) -> Callable[[np.ndarray, np.ndarray | None], np.ndarray]:
    def ik(pelvis: np.ndarray, index: np.ndarray | None) -> np.ndarray:
        if index is None:
            return _ik(model, soles, pelvis)
        return _ik(model, {s: soles[s][index] for s in soles}, pelvis)

    return ik


def _stretch(tr: _Traj, tau: np.ndarray, rate_hz: float, model: RobotModel) -> _Traj:
    """Re-interpolate every trajectory at stretched times ``tau`` onto the uniform grid; re-solve the IK."""
    grid, pel = limits.resample_uniform(tau, tr.pelvis, rate_hz)
    _, com = limits.resample_uniform(tau, tr.com, rate_hz)
    soles = {s: limits.resample_uniform(tau, tr.soles[s], rate_hz)[1] for s in tr.soles}
    idx = np.clip(np.searchsorted(tau, grid, side="right") - 1, 0, tau.size - 1)
    contact = {s: tr.contact[s][idx] for s in tr.contact}
    for s in soles:
        soles[s][contact[s], 2] = 0.0
    q = _ik(model, soles, pel)
    return _Traj(grid, pel, soles, contact, tr.support[idx], tr.phase[idx], com, q)


def _flat_feet(model: RobotModel, q: np.ndarray, tr: _Traj, rule: str) -> tuple[np.ndarray, int]:
    """Flat-foot compensation of both legs: pitch by hip/knee/ankle pitch, roll by hip/ankle roll."""
    total = 0
    for s in "lr":
        cols_p = [ROLES.index(f"{j}_{s}") for j in ("hip_pitch", "knee_pitch", "ankle_pitch")]
        cols_r = [ROLES.index(f"{j}_{s}") for j in ("hip_roll", "ankle_roll")]
        for cols, which in ((cols_p, 0), (cols_r, 1)):
            rot = kin.sole_poses(model, q, base_pos=tr.pelvis)[s].rot
            tilt = chk.sole_tilt(rot)[which]

            def angle(qq: np.ndarray, s: str = s, which: int = which) -> np.ndarray:
                return chk.sole_tilt(kin.sole_poses(model, qq)[s].rot)[which]

            # the constraint's signs from the FK at a walking pose (all +1 in the contracts' convention)
            signs = flatfoot.constraint_signs(angle, q[q.shape[0] // 2], cols)
            q, n = flatfoot.compensate(q, tilt, tr.contact[s], model.lower, model.upper, columns=cols,
                                       signs=signs, rule=rule, min_tilt_rad=0.0)
            total += n if np.abs(tilt[tr.contact[s]]).max(initial=0.0) > 1e-12 else 0
    return q, total


def _robot_params(plan: compose.Plan) -> dict[str, float]:
    """The robot's walking parameters over the steady steps (docs/contracts.md definitions)."""
    st = [s for s in plan.steps if s.phase == "steady"]
    lengths = [s.length_m for s in st]
    heights = [s.height_m for s in st]
    periods = []
    for i, a in enumerate(plan.steps):
        # lift-off to the same foot's next lift-off, for every steady step (the next may be decelerating)
        nxt = next((b for b in plan.steps[i + 1:] if b.side == a.side), None)
        if a.phase == "steady" and nxt is not None:
            periods.append(nxt.lift_s - a.lift_s)
    period = float(np.median(periods))
    single = float(np.mean([s.land_s - s.lift_s for s in st])) * 2
    double = max(period - single, 1e-9)
    length = float(np.median(lengths))
    return {"step_length_m": length, "step_height_m": float(np.median(heights)), "period_s": period,
            "speed_mps": length / period, "duty_ratio": single / double,
            "single_support_s": single, "double_support_s": double}


def _step_dict(s: compose.RobotStep) -> dict[str, Any]:
    return {"side": s.side, "phase": s.phase, "lift_s": s.lift_s, "land_s": s.land_s,
            "start_m": list(s.start), "end_m": list(s.end), "step_length_m": s.length_m,
            "step_height_m": s.height_m}


def _fit_summary(table: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per family: SSE summed over joints, mean R^2, RMS of the joints' RMSE."""
    fams = sorted({f for j in table.values() for f in j})
    out = {}
    for f in fams:
        rows = [j[f] for j in table.values() if f in j]
        out[f] = {"sse": float(sum(r["sse"] for r in rows)), "r2": float(np.mean([r["r2"] for r in rows])),
                  "rmse": float(np.sqrt(np.mean([r["rmse"] ** 2 for r in rows])))}
    return out
