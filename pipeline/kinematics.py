"""The kinematics stage: clean marker tracks -> joint centres, joint angles, gait events, walking
parameters and body geometry (docs/contracts.md "processed/kinematics").

:func:`compute_kinematics` is the pure transform (a tracks frame and its metadata in, the per-frame
kinematics frame and the JSON summary out); ``walklib kinematics`` reads and writes the files.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import param
from pipeline.errors import TrialUnusable, WalklibError
from pipeline.human import angles as ang
from pipeline.human.body import Array, body_geometry, markers_from_frame, nan_median, unit
from pipeline.human.gait import (
    Event,
    GaitConfig,
    contact_from_events,
    events_foot_height,
    events_hybrid,
    events_zeni,
    ground_height,
    mark_steady,
    standing_start,
    summarise,
    walking_steps,
)
from pipeline.human.joint_centres import JointCentreConfig, canonical_segments, locate_joint_centres

JOINTS = ("hip", "knee", "ankle")
SIDES = ("l", "r")
PARAMETER_KEYS = ("speed_mps", "stride_time_s", "step_length_m", "step_height_m", "cadence_steps_per_min",
                  "single_support_s", "double_support_s", "duty_ratio")
BODY_KEYS = ("height_m", "leg_length_m", "thigh_length_m", "shank_length_m", "ankle_height_m", "hip_spacing_m",
             "ankle_spacing_m")


@dataclass(frozen=True)
class KinematicsConfig:
    """``[kinematics]`` of configs/pipeline.toml (sub-tables ``centres`` and ``gait``)."""

    calibration: str = param("foot", choices=("none", "foot", "standing"),
                             doc="neutral offsets: none; foot (level each foot where flat); standing (+ all "
                                 "segments aligned with the pelvis during the standing start)")
    floor_z_m: float = param(0.0, unit="m", min=-5.0, max=5.0, doc="floor height in the world frame")
    max_turning_deg: float = param(20.0, unit="deg", min=0.0, max=360.0,
                                   doc="more heading change than this: step lengths and speed are not trusted")
    centres: JointCentreConfig = field(default_factory=JointCentreConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)


def column_order() -> list[str]:
    """The kinematics Parquet's columns, in order."""
    cols = ["time_s"]
    cols += [f"{j}_centre_{s}_{a}" for j in JOINTS for s in SIDES for a in "xyz"]
    cols += ["pelvis_x", "pelvis_y", "pelvis_z", "pelvis_yaw", "pelvis_roll", "pelvis_pitch"]
    cols += [f"{n}_{s}" for s in SIDES for n in ang.ANGLE_NAMES]
    cols += [f"sole_{s}_{a}" for s in SIDES for a in "xyz"]
    cols += ["contact_l", "contact_r"]
    return cols


@dataclass
class KinematicsResult:
    """The stage's output: the per-frame frame, the JSON summary (without provenance) and warnings."""

    frame: pd.DataFrame
    summary: dict[str, Any]
    warnings: list[str]


def _foot_flat(heel: Array | None, toe: Array | None, standing: Array, cfg: GaitConfig) -> Array:
    """Frames where both shoe markers are within delta1 of their ground height: the sole is flat."""
    flat: Array | None = None
    for m in (heel, toe):
        if m is None:
            continue
        z0 = ground_height(m[:, 2], standing if standing.any() else None, cfg.ground_percentile)
        ok = np.nan_to_num(np.abs(m[:, 2] - z0), nan=np.inf) <= cfg.delta1_m
        flat = ok if flat is None else flat & ok
    return flat if flat is not None else np.zeros(len(standing), bool)


def sole_centres(centres: Mapping[str, Array], foot: Mapping[str, Array], flat: Mapping[str, Array],
                 floor_z_m: float) -> tuple[dict[str, Array], dict[str, float]]:
    """Sole centre ``(N, 3)`` [m] per side: the point of the sole plane right under the ankle centre
    (along the foot's normal), as the robot's sole frame sits under its ankle.

    The ankle's height above its sole is measured over the foot-flat frames (sole on the floor at
    ``floor_z_m``); returns the sole trajectories and those heights per side.
    """
    out: dict[str, Array] = {}
    heights: dict[str, float] = {}
    for s in SIDES:
        ankle = centres[f"ankle_{s}"]
        sel = flat[s] if np.any(flat[s]) else np.ones(len(ankle), bool)
        h = float(nan_median(ankle[sel, 2] - floor_z_m))
        heights[s] = h
        out[s] = ankle - h * foot[s][:, :, 2]
    return out, heights


def marker_segments(names: list[str], meta: Mapping[str, Any]) -> dict[str, list[str]]:
    """Segment (``thigh_l`` ...) -> markers on it: the trial's marker set where it is known, else canonical."""
    out = canonical_segments(names)
    set_name = meta.get("marker_set")
    if isinstance(set_name, str) and set_name:
        try:
            from pipeline.io.markersets import load_marker_set

            for m, seg in load_marker_set(set_name).segments.items():
                if m in names and seg in out and m not in out[seg]:
                    out[seg].append(m)
        except (WalklibError, ImportError):
            pass
    return out


def _events(t: Array, markers: Mapping[str, Array], standing: Array, pelvis_origin: Array, heading: Array,
            cfg: GaitConfig, method: str) -> tuple[list[Event], dict[str, Array]]:
    events: list[Event] = []
    for s in SIDES:
        heel, toe = markers.get(f"heel_{s}"), markers.get(f"toe_{s}")
        if heel is None and toe is None:
            raise TrialUnusable("", "kinematics", f"no heel or toe marker on side {s}: no gait events")
        if method == "zeni" and heel is not None and toe is not None:
            events += events_zeni(t, heel, toe, pelvis_origin, heading, s, cfg)
        elif method == "hybrid" and heel is not None and toe is not None:
            events += events_hybrid(t, heel, toe, pelvis_origin, heading, s, cfg,
                                    standing=standing if standing.any() else None)
        else:
            ev, _ = events_foot_height(t, heel, toe, s, cfg, standing=standing if standing.any() else None)
            events += ev
    events.sort(key=lambda e: (e.time_s, e.side, e.kind))
    contacts = {s: contact_from_events(t, events, s) for s in SIDES}
    return events, contacts


def compute_kinematics(df: pd.DataFrame, meta: Mapping[str, Any], cfg: KinematicsConfig, *,
                       trial: str = "") -> KinematicsResult:
    """Joint centres, angles, events, walking parameters and body geometry of one trial.

    Args:
        df: tracks frame (docs/contracts.md: ``time_s``, ``<marker>_x/_y/_z`` [m], world frame).
        meta: its ``walklib`` metadata (``rate_hz``, ``turning``, ``turning_deg`` are used).
        cfg: the stage's configuration.
    Raises:
        TrialUnusable: when markers the stage cannot do without (pelvis, thigh, shoes) are missing.
    """
    warnings: list[str] = []
    t = df["time_s"].to_numpy(float)
    if len(t) < 10:
        raise TrialUnusable(trial, "kinematics", f"only {len(t)} frames")
    rate = float(meta.get("rate_hz") or 1.0 / np.median(np.diff(t)))
    markers = markers_from_frame(df)
    try:
        # the standing start, first from the pelvis and shoe markers (joint centres need it)
        asis = [markers[k] for k in ("asis_l", "asis_r")]
        mid_asis = 0.5 * (asis[0] + asis[1])
    except KeyError as exc:
        raise TrialUnusable(trial, "kinematics", f"marker {exc.args[0]} missing throughout: no pelvis frame") from None
    shoes = [markers[k] for k in ("heel_l", "heel_r", "toe_l", "toe_r") if k in markers]
    standing = standing_start([mid_asis, *shoes], rate, cfg.gait)
    segments = marker_segments(list(markers), meta)
    try:
        jc = locate_joint_centres(markers, cfg.centres, standing=standing if standing.any() else None,
                                  segments=segments)
    except KeyError as exc:
        raise TrialUnusable(trial, "kinematics", f"marker {exc.args[0]} missing throughout") from None
    warnings += [f"{trial}: {w}" for w in jc.warnings]
    rp, _ = jc.pelvis
    centres = {k: v for k, v in jc.centres.items()}
    pelvis_pos = 0.5 * (centres["hip_l"] + centres["hip_r"])
    heading = unit(rp[:, :2, 0])
    events, contacts = _events(t, markers, standing, pelvis_pos, heading, cfg.gait, cfg.gait.event_method)

    # segment frames and joint angles
    knee_axes = {s: jc.axes[f"knee_{s}"] for s in SIDES}
    frames = ang.segment_frames(markers, centres, knee_axes, rp)
    flat = {s: _foot_flat(markers.get(f"heel_{s}"), markers.get(f"toe_{s}"), standing, cfg.gait) & contacts[s]
            for s in SIDES}
    frames, calib = ang.calibrate(frames, standing=standing if standing.any() else None, foot_flat=flat,
                                  mode=cfg.calibration)
    angles = ang.joint_angles(frames)
    soles, _ = sole_centres(centres, {s: frames[f"foot_{s}"] for s in SIDES}, flat, cfg.floor_z_m)

    # walking parameters
    mean_heading = nan_median(heading, axis=0)
    steps = mark_steady(walking_steps(t, events, soles, unit(np.asarray(mean_heading))), cfg.gait.steady_tolerance)
    summary, spread = summarise(steps)
    body = body_geometry({f"{j}_{s}": centres[f"{j}_{s}"] for j in JOINTS for s in SIDES},
                         stance=(contacts["l"] & contacts["r"]) | standing, floor_z_m=cfg.floor_z_m)

    # trust: a number that cannot be trusted is withheld (null) with the reason
    trust: dict[str, Any] = {k: True for k in (*PARAMETER_KEYS, "events", "angles", "ankle_roll", "body")}
    n_side = {s: sum(1 for st in steps if st.side == s and np.isfinite(st.stride_time_s)) for s in SIDES}
    if sum(n_side.values()) < cfg.gait.min_steps or min(n_side.values()) < 1:
        reason = (f"too few complete steps: {n_side['l']} left, {n_side['r']} right "
                  f"(need {cfg.gait.min_steps}, at least one per foot)")
        for k in PARAMETER_KEYS:
            trust[k] = reason
    turning_deg = float(meta.get("turning_deg") or 0.0)
    if meta.get("turning") or turning_deg > cfg.max_turning_deg:
        reason = f"the trial turns ({turning_deg:.0f} deg): forward step length and speed are not defined"
        for k in ("speed_mps", "step_length_m"):
            trust[k] = reason
    if np.isfinite(summary.get("double_support_s", np.nan)) and summary["double_support_s"] <= 0:
        trust["duty_ratio"] = "no double support: tS/tD is not defined"
    for s in SIDES:
        for m in ("heel", "toe"):
            if f"{m}_{s}" not in markers:
                trust["events"] = f"{m}_{s} missing throughout: events of side {s} from one shoe marker only"
    no_meta5 = [s for s in SIDES if f"meta5_{s}" not in markers]
    if no_meta5:
        trust["ankle_roll"] = (f"no meta5 marker on side {', '.join(no_meta5)}: the foot's roll is not measured "
                               "(its frame takes the shank's lateral axis)")
        warnings.append(f"{trial}: ankle_roll: {trust['ankle_roll']}")
    if not standing.any() and cfg.calibration == "standing":
        trust["angles"] = ("no standing start: neutral offsets only from the flat foot; pelvis tilt and "
                           "thigh/shank offsets are those of the marker frames")
    for name, how in jc.methods.items():
        if how.startswith("predictive") and cfg.centres.hip_method != "predictive":
            trust["body"] = f"{name} centre predicted ({how}): hip spacing and leg length are estimates"
    n_full = sum(n_side.values())
    n_steady = sum(1 for st in steps if st.steady and np.isfinite(st.stride_time_s))
    if n_full >= 4 and n_steady < 0.6 * n_full:
        warnings.append(f"{trial}: the pace changes within the trial: the summary is of the {n_steady} steady "
                        f"steps (of {n_full}) at the most common pace")
    for k in PARAMETER_KEYS:
        if trust[k] is not True:
            summary[k] = None
            warnings.append(f"{trial}: {k} not trusted: {trust[k]}")
    if trust["angles"] is not True:
        warnings.append(f"{trial}: angles: {trust['angles']}")

    # the per-frame frame
    data: dict[str, Array] = {"time_s": t}
    for j in JOINTS:
        for s in SIDES:
            for i, a in enumerate("xyz"):
                data[f"{j}_centre_{s}_{a}"] = centres[f"{j}_{s}"][:, i]
    for i, a in enumerate("xyz"):
        data[f"pelvis_{a}"] = pelvis_pos[:, i]
    for k in ("pelvis_yaw", "pelvis_roll", "pelvis_pitch"):
        data[k] = angles[k]
    for s in SIDES:
        for n in ang.ANGLE_NAMES:
            data[f"{n}_{s}"] = angles[f"{n}_{s}"]
    for s in SIDES:
        for i, a in enumerate("xyz"):
            data[f"sole_{s}_{a}"] = soles[s][:, i]
    data["contact_l"], data["contact_r"] = contacts["l"], contacts["r"]
    frame = pd.DataFrame(data)[column_order()]

    methods = {
        "joint_centres": dict(jc.methods),
        "events": cfg.gait.event_method,
        "calibration": calib,
        "standing_start_s": float(t[standing][-1] - t[0]) if standing.any() else 0.0,
        "sole": "under the ankle centre along the foot normal, at the ankle height found where the foot is flat",
        "height": "leg length / 0.530 (Winter's hip height ratio)",
        "summary": f"medians over the {n_steady} steady steps of {n_full} complete ones"
                   if n_steady else f"medians over all {n_full} complete steps (none steady)",
    }
    quality = {
        "joint_centres": jc.quality,
        "knee_offaxis_rms_deg": {s: float(np.degrees(np.sqrt(np.nanmean(angles[f"knee_offaxis_{s}"] ** 2))))
                                 for s in SIDES},
    }
    out: dict[str, Any] = {k: summary.get(k) for k in PARAMETER_KEYS}
    out.update(
        events=[e.as_dict() for e in events],
        steps=[st.as_dict() for st in steps],
        body=body,
        methods=methods,
        spread=spread,
        trust=trust,
        quality=quality,
        n_steps={"l": n_side["l"], "r": n_side["r"], "steady": sum(1 for st in steps if st.steady)},
        median_step_speed_mps=summary.get("median_step_speed_mps"),
        config=dataclasses.asdict(cfg),
    )
    return KinematicsResult(frame, out, warnings)


def align_to_truth(frame: pd.DataFrame, truth: pd.DataFrame) -> tuple[pd.DataFrame, float]:
    """``frame`` with ingest's global heading and offset removed: the rotation about Z and the shift
    that best map its pelvis path onto the truth's (2-D Kabsch), applied to every x/y position column
    and to ``pelvis_yaw``. Returns the aligned frame and the rotation [deg]. Ingest turns the capture by
    its *estimated* walking direction; a few tenths of a degree of that grow to centimetres over a walk,
    which is ingest's error, not this stage's."""
    p = frame[["pelvis_x", "pelvis_y"]].to_numpy(float)
    q = truth[["pelvis_x", "pelvis_y"]].to_numpy(float)
    ok = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
    pm, qm = p[ok].mean(axis=0), q[ok].mean(axis=0)
    h = (p[ok] - pm).T @ (q[ok] - qm)
    ang = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
    c, s = np.cos(ang), np.sin(ang)
    out = frame.copy()
    for col in frame.columns:
        if col.endswith("_x") and col[:-2] + "_y" in frame.columns:
            x, y = frame[col].to_numpy(float) - pm[0], frame[col[:-2] + "_y"].to_numpy(float) - pm[1]
            out[col] = c * x - s * y + qm[0]
            out[col[:-2] + "_y"] = s * x + c * y + qm[1]
    out["pelvis_yaw"] = frame["pelvis_yaw"] + ang
    return out, float(np.degrees(ang))
