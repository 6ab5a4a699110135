"""The kinematics stage: clean marker tracks -> joint centres, joint angles, gait events, walking
parameters and body geometry (docs/contracts.md "processed/kinematics").

:func:`compute_kinematics` is the pure transform (a tracks frame and its metadata in, the per-frame
kinematics frame and the JSON summary out); ``walklib kinematics`` reads and writes the files.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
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
    Step,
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
    straight_max_deviation_deg: float = param(
        10.0, unit="deg", min=0.5, max=90.0,
        doc="a straight stretch: consecutive steps each heading within this of the stretch's own heading")
    straight_min_steps: int = param(
        4, min=2, max=1000,
        doc="a trial with turning steps needs a straight stretch of this many steps (swings of either foot)")
    straight_min_travel_m: float = param(
        0.1, unit="m", min=0.0, max=2.0,
        doc="a step whose foot travels less than this has no heading of its own (it neither breaks nor "
            "steers a stretch)")
    cluster_min_gain_pct: float = param(
        10.0, min=0.0, max=100.0,
        doc="a marker-set cluster marker is left out of its segment's rigid fit when that makes the "
            "segment complete in this many more percent of the frames (a segment keeps at least 3 markers)")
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


def prune_cluster_markers(segments: Mapping[str, list[str]], markers: Mapping[str, Array],
                          min_gain_pct: float) -> tuple[dict[str, list[str]], list[str]]:
    """Leave out of each segment's rigid fit the marker-set cluster markers whose gaps blank it.

    A rigid frame needs every marker of its cluster in a frame, so one cluster marker that clean left
    unseen for most of the trial (OpenCap's ``r_thigh5``: 89 %) takes the whole segment, and with it the
    knee, ankle and sole, out of those frames. A non-canonical marker is dropped when the segment without it
    is complete in at least ``min_gain_pct`` percent more of the frames, while 3 markers remain; the
    canonical markers (which have roles: knee_lat ...) always stay. Returns the segments and what was dropped.
    """
    canon = canonical_segments(list(markers))
    out = {k: list(v) for k, v in segments.items()}
    notes: list[str] = []
    for seg, names in out.items():
        seen = {m: np.isfinite(markers[m]).all(axis=1) for m in names if m in markers}
        while len(seen) > 3:
            base = float(np.mean(np.logical_and.reduce(list(seen.values()))))
            gains = {m: float(np.mean(np.logical_and.reduce([v for k, v in seen.items() if k != m]))) - base
                     for m in seen if m not in canon.get(seg, [])}
            if not gains:
                break
            m = max(gains, key=lambda k: (gains[k], k))
            if 100.0 * gains[m] < min_gain_pct:
                break
            unseen = 100.0 * (1.0 - float(np.mean(seen.pop(m))))
            names.remove(m)
            notes.append(f"{m} left out of the {seg} fit: unseen in {unseen:.0f} % of the frames, it blanked the "
                         f"segment in {100 * gains[m]:.0f} % of them")
    return out, notes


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


# --------------------------------------------------------------------------------------------------------
# straight stretches: a trial that turns is measured on its longest straight part, never across the turn


@dataclass
class Straight:
    """The straight stretch the walking parameters come from.

    ``steps``: the used stretch's steps, measured along its heading and marked steady; ``step_dicts``: every
    step of the trial for the JSON, each with its stretch, whether it is used and why not; ``info``: the
    JSON's ``straight`` record; ``warnings``: one line each.
    """

    steps: list[Step]
    step_dicts: list[dict[str, Any]]
    info: dict[str, Any]
    warnings: list[str]


def step_headings(steps: Sequence[Step], min_travel_m: float) -> Array:
    """Each step's own heading [rad]: the direction its foot travelled, stance to stance (world frame);
    NaN where the foot moved less than ``min_travel_m`` (a shuffle: its direction is noise)."""
    return np.array([np.radians(st.heading_deg) if np.isfinite(st.travel_m) and st.travel_m >= min_travel_m
                     else np.nan for st in steps], float)


def _grow(u: Array, i: int, hi: int, cos_max: float) -> int:
    """End (exclusive) of the run of steps grown from step ``i``: each step joins while every member with a
    heading (unit vectors ``u`` ``(n, 2)``, NaN rows = no heading) stays within the deviation of the
    members' mean heading; the first step that would break it ends the run."""
    total = np.zeros(2)
    members: list[int] = []
    for j in range(i, hi):
        if not np.isfinite(u[j]).all():
            continue
        cand = total + u[j]
        norm = float(np.linalg.norm(cand))
        if norm < 1e-9:
            return j
        if float(np.min(u[members + [j]] @ (cand / norm))) < cos_max:
            return j
        total = cand
        members.append(j)
    return hi


def _run_score(steps: Sequence[Step], run: tuple[int, int]) -> tuple[int, int, float, int]:
    """Which straight run is the longest: most complete steps (with a stride time), most steps, longest
    time, earliest."""
    i, j = run
    if j <= i:
        return (0, 0, 0.0, -i)
    complete = sum(1 for st in steps[i:j] if np.isfinite(st.stride_time_s))
    return (complete, j - i, float(steps[j - 1].end_s - steps[i].start_s), -i)


def straight_runs(steps: Sequence[Step], heads_rad: Array, max_deviation_deg: float) -> list[tuple[int, int]]:
    """The trial's steps (time order) cut into runs ``[i, j)`` of straight walking, in time order.

    Best first: the longest run (:func:`_run_score`) grown from any step is taken, then the steps before and
    after it are cut the same way. Steps without a heading of their own (NaN) join whatever run reaches them.
    A straight trial is one run of all its steps.
    """
    n = len(steps)
    u = np.column_stack([np.cos(heads_rad), np.sin(heads_rad)]) if n else np.zeros((0, 2))
    cos_max = float(np.cos(np.radians(max_deviation_deg)))
    if n == 0:
        return []
    if _grow(u, 0, n, cos_max) == n:
        return [(0, n)]
    out: list[tuple[int, int]] = []
    todo = [(0, n)]
    while todo:
        lo, hi = todo.pop()
        if lo >= hi:
            continue
        best = max(((i, _grow(u, i, hi, cos_max)) for i in range(lo, hi)), key=lambda r: _run_score(steps, r))
        best = (best[0], max(best[1], best[0] + 1))
        out.append(best)
        todo += [(lo, best[0]), (best[1], hi)]
    return sorted(out)


def _run_span(t: Array, steps: Sequence[Step], run: tuple[int, int]) -> tuple[float, float, tuple[int, int]]:
    """The run's time span [s] and frames ``[i0, i1)``: from the landing of the last step before it (or the
    trial's start) to the lift-off of the first step after it (or the trial's end)."""
    i, j = run
    start = max((st.end_s for st in steps[:i]), default=float(t[0]))
    end = min((st.start_s for st in steps[j:]), default=float(t[-1]))
    if j > i:
        start, end = min(start, steps[i].start_s), max(end, steps[j - 1].end_s)
    return start, end, (int(np.searchsorted(t, start, "left")), int(np.searchsorted(t, end, "right")))


def footprint_heading(t: Array, steps: Sequence[Step], soles: Mapping[str, Array], contacts: Mapping[str, Array],
                      fallback_rad: float) -> float:
    """A stretch's heading [rad]: the direction of the straight line that best fits its footprints.

    The footprints are where its steps landed (each landing foot's median sole position over the stance
    that follows); each foot's own footprints are centred (the feet walk on two parallel lines), pooled, and
    their principal direction is the heading, signed along ``fallback_rad`` (the steps' mean heading, also
    used when there are too few footprints). The retargeted cycle's lateral positions are least scattered
    about this line.
    """
    pts: dict[str, list[Array]] = {s: [] for s in SIDES}
    for st in steps:
        i = int(np.searchsorted(t, st.end_s, "left"))
        c = contacts[st.side]
        k = i
        while k < len(t) and c[k]:
            k += 1
        if k > i:
            p = np.asarray(nan_median(soles[st.side][i:k, :2], axis=0), float)
            if np.isfinite(p).all():
                pts[st.side].append(p)
    centred = [np.asarray(v) - np.mean(v, axis=0) for v in pts.values() if len(v) >= 2]
    if not centred or sum(len(c) for c in centred) < 3:
        return fallback_rad
    _, _, vt = np.linalg.svd(np.vstack(centred), full_matrices=False)
    d = vt[0]
    if d[0] * np.cos(fallback_rad) + d[1] * np.sin(fallback_rad) < 0:
        d = -d
    return float(np.arctan2(d[1], d[0]))


def _mean_heading(heads_rad: Array, default: float) -> float:
    ok = np.isfinite(heads_rad)
    if not ok.any():
        return default
    return float(np.arctan2(np.sin(heads_rad[ok]).sum(), np.cos(heads_rad[ok]).sum()))


def _wrap_deg(a: Array | float) -> Array:
    return (np.asarray(a, float) + 180.0) % 360.0 - 180.0


def _withhold_cycle(st: Step) -> Step:
    nan = float("nan")
    return dataclasses.replace(st, stride_time_s=nan, speed_mps=nan, single_support_s=nan, double_support_s=nan,
                               duty_ratio=nan)


def straight_stretch(t: Array, events: Sequence[Event], soles: Mapping[str, Array], contacts: Mapping[str, Array],
                     pelvis_heading: Array, cfg: KinematicsConfig, *, trial: str = "",
                     ingest_turning_deg: float = 0.0, ingest_turning: bool = False) -> Straight:
    """The straight stretch of a trial its walking parameters come from (docs/contracts.md ``steps``).

    Every step gets its own heading (:func:`step_headings`); :func:`straight_runs` cuts the steps into runs
    whose steps all head within ``straight_max_deviation_deg`` of the run's mean. When that is one run of
    all the steps, the trial is straight and is measured as it always was: step lengths along the pelvis's
    median heading ``pelvis_heading`` ``(2,)``, and heading 0 (ingest turned the walking direction onto +X).
    Otherwise the runs of at least ``straight_min_steps`` steps are straight stretches, each with the
    heading of its footprints (:func:`footprint_heading`); the one with the most complete steps is used:
    its step lengths are measured along its own heading, a step whose gait cycle ends after the stretch
    keeps its swing but not its stride time, and every other step is listed with why it was left out.

    Raises:
        TrialUnusable: the trial turns and has no straight stretch of ``straight_min_steps`` steps.
    """
    steps_all = walking_steps(t, events, soles, pelvis_heading)
    heads = step_headings(steps_all, cfg.straight_min_travel_m)
    runs = straight_runs(steps_all, heads, cfg.straight_max_deviation_deg)
    n = len(steps_all)
    along_trial = float(np.degrees(np.arctan2(pelvis_heading[1], pelvis_heading[0])))
    own = _wrap_deg([st.heading_deg for st in steps_all])
    warnings: list[str] = []
    base_info: dict[str, Any] = {
        "max_deviation_deg": cfg.straight_max_deviation_deg, "min_steps": cfg.straight_min_steps,
        "ingest_turning": bool(ingest_turning), "ingest_turning_deg": float(ingest_turning_deg),
    }

    if len(runs) <= 1:
        # a straight trial: measured as before, along the pelvis's median heading; ingest aligned it with +X
        steps = mark_steady(steps_all, cfg.gait.steady_tolerance)
        start, end, frames = _run_span(t, steps_all, (0, n))
        mean = _mean_heading(heads, float(np.radians(along_trial)))
        dev = float(np.nanmax(np.abs(_wrap_deg(np.degrees(heads - mean))))) if np.isfinite(heads).any() else 0.0
        if ingest_turning:
            warnings.append(f"{trial}: ingest found the walking direction spanning {ingest_turning_deg:.0f} deg, "
                            f"but every step heads within {cfg.straight_max_deviation_deg:g} deg of the trial's "
                            "heading (a turn on the spot or while standing): the whole trial is one straight stretch")
        info = dict(base_info, whole_trial=True, heading_deg=0.0, along_deg=along_trial, start_s=start, end_s=end,
                    frames=list(frames), steps=list(range(n)), n_steps=n,
                    n_complete=sum(1 for st in steps if np.isfinite(st.stride_time_s)),
                    step_deviation_deg=dev, stretches=[], dropped=[],
                    method="one straight stretch: every step within the deviation of the trial's heading; heading "
                           "0 deg (ingest turned the walking direction onto +X), step lengths along the pelvis's "
                           "median heading")
        info["stretches"] = [{k: info[k] for k in ("start_s", "end_s", "frames", "steps", "heading_deg", "n_steps",
                                                    "n_complete")} | {"used": True}]
        dicts = [st.as_dict() | {"stretch": 0, "used": True, "along_deg": along_trial, "note": ""} for st in steps]
        return Straight(steps, dicts, info, warnings)

    long_runs = [r for r in runs if r[1] - r[0] >= cfg.straight_min_steps]
    if not long_runs:
        best = max(runs, key=lambda r: _run_score(steps_all, r))
        span = float(np.degrees(np.ptp(np.unwrap(np.radians(own[np.isfinite(own)]))))) if np.isfinite(own).any() else 0.0
        raise TrialUnusable(trial, "kinematics", f"the trial turns (its steps head over {span:.0f} deg) and "
                                                  f"has no straight stretch of {cfg.straight_min_steps} steps within "
                                                  f"{cfg.straight_max_deviation_deg:g} deg of its own heading: the "
                                                  f"longest has {best[1] - best[0]} ({steps_all[best[0]].start_s:.2f}-"
                                                  f"{steps_all[best[1] - 1].end_s:.2f} s); forward step length and "
                                                  "speed are not defined")
    used = max(long_runs, key=lambda r: _run_score(steps_all, r))
    stretches: list[dict[str, Any]] = []
    of_step: dict[int, int] = {}
    dicts: list[dict[str, Any] | None] = [None] * n
    steps: list[Step] = []
    for k, run in enumerate(long_runs):
        i, j = run
        start, end, frames = _run_span(t, steps_all, run)
        mean = _mean_heading(heads[i:j], float(np.radians(along_trial)))
        hd = footprint_heading(t, steps_all[i:j], soles, contacts, mean)
        head = np.array([np.cos(hd), np.sin(hd)])
        measured = walking_steps(t, events, soles, head)[i:j]
        cut = [idx for idx, st in enumerate(measured) if np.isfinite(st.stride_time_s)
               and st.start_s + st.stride_time_s > end + 1e-9]
        measured = [_withhold_cycle(st) if idx in cut else st for idx, st in enumerate(measured)]
        if run == used:
            measured = mark_steady(measured, cfg.gait.steady_tolerance)
            steps = measured
        dev = _wrap_deg(np.degrees(heads[i:j] - hd))
        hd_deg = float(np.degrees(hd))
        stretches.append({"start_s": start, "end_s": end, "frames": list(frames), "steps": list(range(i, j)),
                          "heading_deg": hd_deg, "n_steps": j - i,
                          "n_complete": sum(1 for st in measured if np.isfinite(st.stride_time_s)),
                          "step_deviation_deg": float(np.nanmax(np.abs(dev))) if np.isfinite(dev).any() else 0.0,
                          "used": run == used})
        for idx, st in enumerate(measured):
            note = "" if run == used else (f"straight, not used: stretch {k} has fewer complete steps than the "
                                           f"stretch used ({_run_score(steps_all, run)[0]} vs "
                                           f"{_run_score(steps_all, used)[0]})")
            if idx in cut:
                note = (note + "; " if note else "") + ("its gait cycle ends after the stretch: stride time, "
                                                        "support times and speed withheld")
            d = st.as_dict() | {"stretch": k, "used": run == used, "along_deg": hd_deg, "note": note}
            if run != used:
                d["steady"] = False
            dicts[i + idx] = d
            of_step[i + idx] = k
    dropped = []
    for idx, st in enumerate(steps_all):
        if dicts[idx] is not None:
            if not dicts[idx]["used"]:
                dropped.append({"step": idx, "side": st.side, "start_s": st.start_s,
                                "why": f"in straight stretch {of_step[idx]}, not the one used"})
            continue
        h = own[idx]
        why = (f"turning: heads {h:.0f} deg, in no straight run of {cfg.straight_min_steps} steps within "
               f"{cfg.straight_max_deviation_deg:g} deg" if np.isfinite(heads[idx]) else
               f"its foot moved {st.travel_m * 100:.0f} cm, between turning steps")
        length = st.travel_m
        speed = length / st.stride_time_s if np.isfinite(st.stride_time_s) else float("nan")
        dicts[idx] = dataclasses.replace(st, step_length_m=length, speed_mps=speed, steady=False).as_dict() | {
            "stretch": None, "used": False, "along_deg": float(h) if np.isfinite(h) else None,
            "note": why + " (step_length_m: the foot's horizontal travel)"}
        dropped.append({"step": idx, "side": st.side, "start_s": st.start_s, "why": why})
    u = stretches[long_runs.index(used)]
    n_turning = sum(1 for d in dicts if d is not None and d["stretch"] is None)
    warnings.append(f"{trial}: the trial turns: walking parameters from its longest straight stretch, "
                    f"{u['start_s']:.2f}-{u['end_s']:.2f} s ({u['n_steps']} steps heading {u['heading_deg']:.0f} deg); "
                    f"{n_turning} turning step(s) and {n - u['n_steps'] - n_turning} step(s) of "
                    f"{len(long_runs) - 1} other straight stretch(es) left out")
    info = dict(base_info, whole_trial=False, heading_deg=u["heading_deg"], along_deg=u["heading_deg"],
                start_s=u["start_s"], end_s=u["end_s"], frames=u["frames"], steps=u["steps"], n_steps=u["n_steps"],
                n_complete=u["n_complete"], step_deviation_deg=u["step_deviation_deg"], stretches=stretches,
                dropped=dropped,
                method="the trial turns: the straight stretch with the most complete steps; heading = the line "
                       "fitted to its footprints; step lengths along it")
    return Straight(steps, [d for d in dicts if d is not None], info, warnings)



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
    segments, pruned = prune_cluster_markers(marker_segments(list(markers), meta), markers, cfg.cluster_min_gain_pct)
    warnings += [f"{trial}: {w}" for w in pruned]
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

    # walking parameters, over the longest straight stretch (the whole trial when no step turns)
    mean_heading = unit(np.asarray(nan_median(heading, axis=0)))
    straight = straight_stretch(t, events, soles, contacts, mean_heading, cfg, trial=trial,
                                ingest_turning_deg=float(meta.get("turning_deg") or 0.0),
                                ingest_turning=bool(meta.get("turning")))
    warnings += straight.warnings
    steps = straight.steps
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
        "straight": straight.info["method"],
    }
    quality = {
        "joint_centres": jc.quality,
        "knee_offaxis_rms_deg": {s: float(np.degrees(np.sqrt(np.nanmean(angles[f"knee_offaxis_{s}"] ** 2))))
                                 for s in SIDES},
    }
    out: dict[str, Any] = {k: summary.get(k) for k in PARAMETER_KEYS}
    out.update(
        events=[e.as_dict() for e in events],
        steps=straight.step_dicts,
        straight=straight.info,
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
