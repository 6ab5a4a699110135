"""Rerun recordings of trials, robot samples and follow trials.

Each ``log_*`` function writes one kind of recording into a :class:`rerun.RecordingStream` it is given
(never a global ``rr.init``): static things (view coordinates, the URDF, summaries) once with
``static=True``, whole series with ``send_columns``. :func:`save_recording` opens an explicit stream
saved to a temp file beside the target, lets a builder log into it, closes it (which writes the file's
footer) and renames it into place, so a killed run leaves no half-written ``.rrd`` under the target name.

Entity paths (the recording's public layout, read back by the tests):

trial
    ``world/human/markers/raw`` measured markers (gaps are simply absent), ``world/human/markers/filled``
    gap-filled samples (colour by method), ``world/human/joints`` joint centres, ``world/human/skeleton``
    the stick figure, ``world/human/events`` gait events on the floor, ``plots/angles_deg/<joint>``,
    ``plots/contact/<side>``, ``events`` (text), ``summary`` (text).
sample
    ``world/robot/<robot>/...`` the URDF (static), ``robot_transforms/<joint>`` and ``robot_transforms/base``
    the animated frames, ``world/plan/com``, ``world/plan/zmp``, ``world/plan/soles``,
    ``world/plan/support_polygon``, ``world/verify/cop`` (when the verify JSON has a CoP trace),
    ``plots/joints_deg/<joint>``, ``plots/zmp/{x,y}`` and ``plots/cop/{x,y}``, ``events``, ``summary``.
follow
    ``world/person/markers`` (when the person's tracks are at hand), ``world/person/position``,
    ``world/robot/...`` (URDF, when the log carries joint angles) or ``world/robot/position``,
    ``plots/error_mm``, ``plots/position_m/{person,robot}``, ``follow/sample``, ``follow/decisions``,
    ``events``, ``summary``.

Every recording has the timeline ``time`` (duration, seconds from the start); a trial also ``frame``.
"""

from __future__ import annotations

import contextlib
import math
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import param
from pipeline.errors import InputError
from pipeline.io.artifacts import atomic_path

APPLICATION_ID = "walklib"
TIME = "time"
FRAME = "frame"

SIDES = ("l", "r")
JOINT_CENTRES = ("hip_centre", "knee_centre", "ankle_centre")
ANGLE_JOINTS = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")
# colours (RGB) by fill method code of docs/contracts.md: 1 linear, 2 pchip, 3 rigid
FILL_COLOURS = {1: (255, 215, 0), 2: (255, 140, 0), 3: (220, 0, 220)}
FILL_NAMES = {0: "measured", 1: "linear", 2: "pchip", 3: "rigid", -1: "left NaN"}
SIDE_COLOURS = {"l": (30, 120, 255), "r": (230, 50, 50)}


@dataclass(frozen=True)
class RecordConfig:
    """``[record]`` of configs/pipeline.toml: how recordings look."""

    max_rate_hz: float = param(120.0, unit="Hz", min=1.0, max=10000.0,
                               doc="3-D views (markers, skeleton, robot, plan) are decimated to at most this rate")
    series_max_rate_hz: float = param(250.0, unit="Hz", min=1.0, max=10000.0,
                                      doc="time series (angles, ZMP, error) are decimated to at most this rate")
    marker_radius_m: float = param(0.008, unit="m", min=0.0, max=0.1, doc="marker point radius")
    joint_radius_m: float = param(0.018, unit="m", min=0.0, max=0.1, doc="joint-centre point radius")
    line_radius_m: float = param(0.006, unit="m", min=0.0, max=0.1, doc="stick-figure line radius")
    person_height_m: float = param(1.0, unit="m", min=0.0, max=3.0,
                                   doc="height of the person's position marker in a follow trial")


# --------------------------------------------------------------------------------------------------
# the file


def save_recording(
    target: str | Path,
    build: Callable[[Any], Mapping[str, int] | None],
    *,
    recording_id: str,
    blueprint: Any | None = None,
) -> Mapping[str, int]:
    """Write one ``.rrd``: an explicit stream saved to a temp file, ``build(rec)`` logs, then rename.

    ``blueprint`` (see :func:`blueprint`) is stored as the file's default layout. Returns what ``build``
    returned (rows per entity). The stream is disconnected before the rename, which writes the footer
    (``rerun rrd verify`` fails on a footer-less file).
    """
    import rerun as rr

    with atomic_path(target) as tmp:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        try:
            rec.save(tmp, default_blueprint=blueprint)
            counts = build(rec) or {}
            rec.flush()
        finally:
            rec.disconnect()
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a recording is for everyone who reads reports/
    return counts


def scene_view(points: np.ndarray, *, min_size_m: float = 0.5) -> tuple[np.ndarray, float] | None:
    """(centre [m], size [m]) of the finite points (K, 3) of a scene, for the default camera."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return 0.5 * (lo + hi), float(max(min_size_m, np.max(hi - lo)))


TRACKED = {"trial": "/world/human/joints", "sample": "/world/plan/com", "follow": "/world/person/position"}


def blueprint(kind: str, view: tuple[np.ndarray, float] | None = None) -> Any:
    """The default viewer layout of a recording kind (``trial``, ``sample``, ``follow``): the 3-D world
    large on the left, the plots grouped per folder on the right, the text below.

    The camera follows the walker (``TRACKED``), starting from the right-front side of ``view`` =
    (centre, size) of the first moments (see :func:`scene_view`).
    """
    import rerun.blueprint as rrb

    eye = None
    if view is not None:
        centre, size = view
        eye = rrb.archetypes.EyeControls3D(look_target=centre, position=centre + size * np.array([0.6, -2.2, 0.9]),
                                           eye_up=(0.0, 0.0, 1.0), tracking_entity=TRACKED.get(kind))
    world = rrb.Spatial3DView(origin="/", contents=["/world/**"], name="world", eye_controls=eye)
    if kind == "trial":
        plots = rrb.Tabs(rrb.TimeSeriesView(origin="/plots/angles_deg", name="joint angles [deg]"),
                         rrb.TimeSeriesView(origin="/plots/contact", name="foot contact"))
    elif kind == "sample":
        plots = rrb.Tabs(rrb.TimeSeriesView(origin="/plots/joints_deg", name="joint angles [deg]"),
                         rrb.TimeSeriesView(origin="/plots", contents=["/plots/zmp/**", "/plots/cop/**"],
                                            name="ZMP plan vs CoP [m]"))
    else:
        plots = rrb.Vertical(rrb.TimeSeriesView(origin="/plots/error_mm", name="following error [mm]"),
                             rrb.TimeSeriesView(origin="/plots/position_m", name="forward position [m]"))
    texts = rrb.Tabs(rrb.TextLogView(origin="/", contents=["/events", "/follow/**"], name="events"),
                     rrb.TextDocumentView(origin="/summary", name="summary"))
    return rrb.Blueprint(rrb.Horizontal(world, rrb.Vertical(plots, texts, row_shares=[2, 1]), column_shares=[3, 2]),
                         collapse_panels=False)


# --------------------------------------------------------------------------------------------------
# small helpers


def marker_names(frame: pd.DataFrame, meta: Mapping[str, Any] | None = None) -> list[str]:
    """Markers of a wide marker frame: ``meta['markers']`` when given, else every ``<m>_x/_y/_z`` triple."""
    names = list((meta or {}).get("markers") or [])
    if not names:
        names = [c[:-2] for c in frame.columns if c.endswith("_x") and f"{c[:-2]}_y" in frame and f"{c[:-2]}_z" in frame]
    return [m for m in names if f"{m}_x" in frame and f"{m}_y" in frame and f"{m}_z" in frame]


def marker_array(frame: pd.DataFrame, names: Sequence[str]) -> np.ndarray:
    """(N, M, 3) positions [m] of ``names`` (NaN where not seen)."""
    if not names:
        return np.zeros((len(frame), 0, 3))
    cols = [f"{m}_{a}" for m in names for a in "xyz"]
    return frame[cols].to_numpy(dtype=float).reshape(len(frame), len(names), 3)


def decimation_step(time_s: np.ndarray, max_rate_hz: float) -> int:
    """Keep every k-th frame so that the kept rate is at most ``max_rate_hz`` (k >= 1)."""
    if len(time_s) < 2:
        return 1
    dt = float(np.nanmedian(np.diff(time_s)))
    if not math.isfinite(dt) or dt <= 0:
        return 1
    return max(1, math.ceil((1.0 / dt) / max_rate_hz - 1e-9))


def _points_by_row(pos: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flatten (N, M, 3) positions where ``keep`` (N, M) into (K, 3) plus the per-row counts (N,)."""
    keep = keep & np.isfinite(pos).all(axis=2)
    return pos[keep].reshape(-1, 3), keep.sum(axis=1)


def _send_points(rec: Any, path: str, times: Sequence[Any], flat: np.ndarray, lengths: np.ndarray,
                 *, radius: float, colours: np.ndarray | None = None) -> int:
    import rerun as rr

    kw: dict[str, Any] = {"positions": flat, "radii": np.full(len(flat), radius, dtype=np.float32)}
    if colours is not None:
        kw["colors"] = colours
    rec.send_columns(path, indexes=list(times), columns=rr.Points3D.columns(**kw).partition(lengths))
    return len(lengths)


def _send_series(rec: Any, max_rate_hz: float, path: str, time_s: np.ndarray, values: np.ndarray, *, name: str,
                 colour: tuple[int, int, int] | None = None) -> int:
    """A scalar series (decimated to at most ``max_rate_hz``; NaN samples left out), styled once."""
    import rerun as rr

    k = decimation_step(np.asarray(time_s, dtype=float), max_rate_hz)
    time_s, values = np.asarray(time_s, dtype=float)[::k], np.asarray(values, dtype=float)[::k]
    ok = np.isfinite(values)
    rec.log(path, rr.SeriesLines(names=name, colors=[colour] if colour else None), static=True)
    rec.send_columns(path, indexes=[rr.TimeColumn(TIME, duration=time_s[ok])],
                     columns=rr.Scalars.columns(scalars=values[ok].astype(float)))
    return int(ok.sum())


def _send_text(rec: Any, path: str, time_s: Sequence[float], texts: Sequence[str]) -> int:
    import rerun as rr

    if not len(texts):
        return 0
    order = np.argsort(np.asarray(time_s, dtype=float), kind="stable")
    t = np.asarray(time_s, dtype=float)[order]
    rec.send_columns(path, indexes=[rr.TimeColumn(TIME, duration=t)],
                     columns=rr.TextLog.columns(text=[texts[i] for i in order], level=["INFO"] * len(t)))
    return len(t)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _markdown_table(title: str, rows: Mapping[str, Any]) -> str:
    lines = [f"### {title}", "", "| | |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in rows.items() if not isinstance(v, (dict, list))]
    return "\n".join(lines) + "\n"


def _log_view(rec: Any) -> None:
    import rerun as rr

    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)


# --------------------------------------------------------------------------------------------------
# a trial


def log_trial(
    rec: Any,
    tracks: pd.DataFrame,
    tracks_meta: Mapping[str, Any] | None = None,
    *,
    raw: pd.DataFrame | None = None,
    kinematics: pd.DataFrame | None = None,
    summary: Mapping[str, Any] | None = None,
    cfg: RecordConfig = RecordConfig(),
) -> dict[str, int]:
    """Log a trial: raw markers (gaps visible), filled samples, joint centres, stick figure, angles, events.

    Args:
        tracks: processed/tracks frame (``time_s``, ``<m>_x/_y/_z`` [m], ``<m>_fill``).
        tracks_meta: its walklib metadata (``markers``).
        raw: processed/ingested frame (gaps NaN); without it the raw view is the tracks where ``fill == 0``.
        kinematics: processed/kinematics frame (joint centres [m], angles [rad], ``contact_*``).
        summary: the kinematics JSON (``events``, walking parameters, ``body``).

    Returns: rows sent per entity path.
    """
    import rerun as rr

    if "time_s" not in tracks:
        raise InputError("<tracks>", "no time_s column")
    counts: dict[str, int] = {}
    _log_view(rec)
    time_s = tracks["time_s"].to_numpy(dtype=float)
    step = decimation_step(time_s, cfg.max_rate_hz)
    idx = np.arange(0, len(tracks), step)
    t_dec = time_s[idx]
    frames = tracks["frame"].to_numpy()[idx] if "frame" in tracks else idx
    times = [rr.TimeColumn(TIME, duration=t_dec), rr.TimeColumn(FRAME, sequence=frames.astype(np.int64))]

    names = marker_names(tracks, tracks_meta)
    cleaned = marker_array(tracks, names)[idx]
    fill = np.zeros(cleaned.shape[:2], dtype=np.int8)
    for j, m in enumerate(names):
        if f"{m}_fill" in tracks:
            fill[:, j] = tracks[f"{m}_fill"].to_numpy()[idx]
    if raw is not None and len(raw) == len(tracks):
        raw_pos = marker_array(raw, [m for m in names if f"{m}_x" in raw])[idx]
        raw_keep = np.ones(raw_pos.shape[:2], dtype=bool)
    else:  # the tracks where nothing was filled are the measurements
        raw_pos, raw_keep = cleaned, fill == 0
    flat, lengths = _points_by_row(raw_pos, raw_keep)
    counts["world/human/markers/raw"] = _send_points(rec, "world/human/markers/raw", times, flat, lengths,
                                                     radius=cfg.marker_radius_m,
                                                     colours=np.tile([200, 200, 200], (len(flat), 1)))
    filled = fill > 0
    flat, lengths = _points_by_row(cleaned, filled)
    methods = fill[filled & np.isfinite(cleaned).all(axis=2)]
    colours = np.array([FILL_COLOURS.get(int(k), (255, 255, 255)) for k in methods], dtype=np.uint8).reshape(-1, 3)
    counts["world/human/markers/filled"] = _send_points(rec, "world/human/markers/filled", times, flat, lengths,
                                                        radius=cfg.marker_radius_m * 1.3, colours=colours)

    if kinematics is not None:
        counts.update(_log_kinematics(rec, kinematics, cfg))
    if summary:
        counts.update(_log_gait_summary(rec, summary, kinematics))
    return counts


def _joint_centre_array(kin: pd.DataFrame) -> tuple[np.ndarray, list[str]]:
    names = [f"{j}_{s}" for s in SIDES for j in JOINT_CENTRES] + [f"sole_{s}" for s in SIDES]
    names = [n for n in names if f"{n}_x" in kin]
    return marker_array(kin, names), names


def _log_kinematics(rec: Any, kin: pd.DataFrame, cfg: RecordConfig) -> dict[str, int]:
    import rerun as rr

    counts: dict[str, int] = {}
    time_s = kin["time_s"].to_numpy(dtype=float)
    step = decimation_step(time_s, cfg.max_rate_hz)
    idx = np.arange(0, len(kin), step)
    times = [rr.TimeColumn(TIME, duration=time_s[idx])]
    pos, names = _joint_centre_array(kin)
    pos = pos[idx]
    if names:
        flat, lengths = _points_by_row(pos, np.ones(pos.shape[:2], dtype=bool))
        counts["world/human/joints"] = _send_points(rec, "world/human/joints", times, flat, lengths,
                                                    radius=cfg.joint_radius_m)
    # stick figure: pelvis line between the hip centres, then hip-knee-ankle-sole per leg
    chains = [(["hip_centre_l", "hip_centre_r"], (240, 240, 240))]
    chains += [([f"{j}_{s}" for j in (*JOINT_CENTRES, "sole")], SIDE_COLOURS[s]) for s in SIDES]
    chains = [([n for n in ch if n in names], c) for ch, c in chains]
    chains = [(ch, c) for ch, c in chains if len(ch) >= 2]
    if chains:
        strips, colours = [], []
        col = {n: i for i, n in enumerate(names)}
        for k in range(len(idx)):
            for ch, c in chains:
                strips.append(pos[k, [col[n] for n in ch]])
                colours.append(c)
        rec.send_columns(
            "world/human/skeleton", indexes=times,
            columns=rr.LineStrips3D.columns(strips=strips, colors=np.array(colours, dtype=np.uint8),
                                            radii=np.full(len(strips), cfg.line_radius_m, dtype=np.float32),
                                            ).partition(np.full(len(idx), len(chains))),
        )
        counts["world/human/skeleton"] = len(idx)
    for s in SIDES:
        for j in ANGLE_JOINTS:
            name = f"{j}_{s}"
            if name in kin:
                counts[f"plots/angles_deg/{name}"] = _send_series(
                    rec, cfg.series_max_rate_hz, f"plots/angles_deg/{name}", time_s, np.degrees(kin[name].to_numpy(dtype=float)),
                    name=f"{name} [deg]", colour=SIDE_COLOURS[s])
        if f"contact_{s}" in kin:
            counts[f"plots/contact/{s}"] = _send_series(
                rec, cfg.series_max_rate_hz, f"plots/contact/{s}", time_s, kin[f"contact_{s}"].to_numpy(dtype=float),
                name=f"foot {s} on the ground", colour=SIDE_COLOURS[s])
    return counts


def _log_gait_summary(rec: Any, summary: Mapping[str, Any], kin: pd.DataFrame | None) -> dict[str, int]:
    import rerun as rr

    counts: dict[str, int] = {}
    events = [e for e in summary.get("events") or [] if isinstance(e, Mapping) and "time_s" in e]
    if events:
        t = [float(e["time_s"]) for e in events]
        texts = [f"{e.get('kind', 'event')} {e.get('side', '?')}" for e in events]
        counts["events"] = _send_text(rec, "events", t, texts)
        if kin is not None and len(kin):
            # each event drawn at its foot's sole position at that instant
            kt = kin["time_s"].to_numpy(dtype=float)
            pts, cols, tt = [], [], []
            for e, te in zip(events, t, strict=True):
                s = e.get("side")
                if f"sole_{s}_x" not in kin:
                    continue
                i = int(np.clip(np.searchsorted(kt, te), 0, len(kt) - 1))
                pts.append([kin[f"sole_{s}_{a}"].iloc[i] for a in "xyz"])
                cols.append((0, 220, 0) if e.get("kind") == "heel_strike" else (255, 80, 0))
                tt.append(te)
            if pts:
                order = np.argsort(tt, kind="stable")
                rec.send_columns("world/human/events", indexes=[rr.TimeColumn(TIME, duration=np.asarray(tt)[order])],
                                 columns=rr.Points3D.columns(positions=np.asarray(pts)[order],
                                                             colors=np.asarray(cols, dtype=np.uint8)[order],
                                                             radii=np.full(len(pts), 0.03, dtype=np.float32)))
                counts["world/human/events"] = len(pts)
    params = {k: v for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    text = _markdown_table("Walking parameters", params)
    if isinstance(summary.get("body"), Mapping):
        text += "\n" + _markdown_table("Body geometry", summary["body"])
    colours = {1: "gold", 2: "orange", 3: "magenta"}
    text += ("\n### Colours\n\nmarkers: grey measured; filled " + ", ".join(f"{colours[k]} {FILL_NAMES[k]}" for k in colours)
             + " (a gap is a marker that disappears); skeleton blue left, red right; events green heel strike, "
               "orange toe-off\n")
    rec.log("summary", rr.TextDocument(text, media_type="text/markdown"), static=True)
    counts["summary"] = 1
    return counts


# --------------------------------------------------------------------------------------------------
# the robot: URDF forward kinematics (for the floating base) and the robot's TOML


@dataclass(frozen=True)
class RobotFiles:
    """What a recording needs of a robot: its URDF, base link, sole frames and foot size."""

    urdf: Path
    base_link: str | None = None
    soles: Mapping[str, tuple[str, tuple[float, float, float]]] | None = None  # side -> (link, offset [m])
    foot_length_m: float = 0.16
    foot_width_m: float = 0.10


def robot_files(urdf: str | Path, toml_path: str | Path | None = None) -> RobotFiles:
    """Read the robot's TOML (``base_link``, ``[soles.<side>]``, ``[foot]``) beside its URDF."""
    urdf = Path(urdf)
    if not urdf.is_file():
        raise InputError(urdf, "robot URDF not found")
    if toml_path is None and urdf.with_suffix(".toml").is_file():
        toml_path = urdf.with_suffix(".toml")
    if toml_path is None or not Path(toml_path).is_file():
        return RobotFiles(urdf)
    with open(toml_path, "rb") as fh:
        data = tomllib.load(fh)
    soles = {}
    for side, s in (data.get("soles") or {}).items():
        off = tuple(float(v) for v in s.get("offset_m", (0.0, 0.0, 0.0)))
        soles[side] = (str(s["link"]), off)
    foot = data.get("foot") or {}
    return RobotFiles(urdf, data.get("base_link"), soles or None,
                      float(foot.get("length_m", 0.16)), float(foot.get("width_m", 0.10)))


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_angle(axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about unit ``axis`` by angles ``q`` (N,) [rad] (Rodrigues)."""
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    return np.eye(3)[None] + s * k[None] + (1 - c) * (k @ k)[None]


def urdf_link_poses(tree: Any, angles: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """(N, 4, 4) pose of every link in the root link's frame, for joint angles [rad] (missing -> 0)."""
    root = tree.root_link().name
    poses = {root: np.broadcast_to(np.eye(4), (n, 4, 4)).copy()}
    joints = list(tree.joints())
    pending = True
    while pending:  # joints in any order: resolve children once their parent is known
        pending = False
        for j in joints:
            if j.child_link in poses:
                continue
            if j.parent_link not in poses:
                pending = True
                continue
            origin = np.eye(4)
            origin[:3, :3] = _rpy_matrix(j.origin_rpy)
            origin[:3, 3] = j.origin_xyz
            motion = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            q = np.asarray(angles.get(j.name, np.zeros(n)), dtype=float)
            if j.joint_type in ("revolute", "continuous"):
                motion[:, :3, :3] = _axis_angle(np.asarray(j.axis, dtype=float), q)
            elif j.joint_type == "prismatic":
                motion[:, :3, 3] = q[:, None] * np.asarray(j.axis, dtype=float)[None]
            poses[j.child_link] = poses[j.parent_link] @ origin[None] @ motion
        if pending and all(j.child_link in poses or j.parent_link not in poses for j in joints):
            break  # disconnected joints: ignore them
    return poses


def sole_positions(tree: Any, robot: RobotFiles, angles: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """(N, 3) sole centre of each side in the base (root link) frame [m]."""
    poses = urdf_link_poses(tree, angles, n)
    out = {}
    for side, (link, off) in (robot.soles or {}).items():
        if link in poses:
            out[side] = (poses[link] @ np.array([*off, 1.0]))[:, :3]
    return out


def base_positions(sample: pd.DataFrame, soles_in_base: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """(N, 3) base position [m] in the world: the sample's planned ``pelvis_*_m`` when it has them, else
    the position that puts the supporting sole(s) on the planned sole(s).

    The trunk is taken upright (the plan keeps it so); in double support the mean of both feet's
    estimates is used. None when the sample has neither pelvis nor soles, or the robot no sole frames.
    """
    if all(f"pelvis_{a}_m" in sample for a in "xyz"):
        # the retarget stage plans the base itself (pelvis = the base link's origin)
        return sample[[f"pelvis_{a}_m" for a in "xyz"]].to_numpy(dtype=float)
    est = {}
    for s in SIDES:
        cols = [f"sole_{s}_{a}_m" for a in "xyz"]
        if s in soles_in_base and all(c in sample for c in cols):
            est[s] = sample[cols].to_numpy(dtype=float) - soles_in_base[s]
    if not est:
        return None
    support = sample["support"].astype(str).to_numpy() if "support" in sample else np.full(len(sample), "double")
    both = np.nanmean(np.stack(list(est.values())), axis=0)
    base = both.copy()
    for s, name in (("l", "left"), ("r", "right")):
        if s in est:
            base[support == name] = est[s][support == name]
    return base


def support_polygons(sample: pd.DataFrame, foot_length_m: float, foot_width_m: float) -> list[np.ndarray]:
    """Per row, the closed outline (K, 3) of the support polygon: the convex hull of the feet in contact."""
    from scipy.spatial import ConvexHull

    support = sample["support"].astype(str).to_numpy() if "support" in sample else np.full(len(sample), "double")
    hx, hy = foot_length_m / 2, foot_width_m / 2
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    soles = {s: sample[[f"sole_{s}_{a}_m" for a in "xyz"]].to_numpy(dtype=float) for s in SIDES
             if all(f"sole_{s}_{a}_m" in sample for a in "xyz")}
    out = []
    for i, sup in enumerate(support):
        feet = [s for s in SIDES if s in soles and (sup == "double" or sup == {"l": "left", "r": "right"}[s])]
        if not feet:
            out.append(np.zeros((0, 3)))
            continue
        pts = np.concatenate([soles[s][i, :2] + corners for s in feet])
        z = float(np.mean([soles[s][i, 2] for s in feet]))
        hull = pts[ConvexHull(pts).vertices] if len(feet) > 1 else pts
        ring = np.vstack([hull, hull[:1]])
        out.append(np.column_stack([ring, np.full(len(ring), z)]))
    return out


def cop_trace(verified: Mapping[str, Any] | None) -> pd.DataFrame | None:
    """The verification run's CoP trace from the verify JSON, if it has one: ``time_s, x_m, y_m``.

    Accepts ``cop`` or ``cop_trace`` as a table of lists (``time_s`` and ``x_m``/``y_m`` or
    ``cop_x_m``/``cop_y_m``) or as a list of records.
    """
    if not verified:
        return None
    raw = verified.get("cop_trace", verified.get("cop"))
    if raw is None:
        return None
    try:
        df = pd.DataFrame(raw)
    except (ValueError, TypeError):
        return None
    df = df.rename(columns={"cop_x_m": "x_m", "cop_y_m": "y_m", "t_s": "time_s", "x": "x_m", "y": "y_m"})
    if not {"time_s", "x_m", "y_m"} <= set(df.columns) or df.empty:
        return None
    return df[["time_s", "x_m", "y_m"]].astype(float)


def joint_columns(frame: pd.DataFrame, tree: Any) -> list[str]:
    """The frame's columns that are movable URDF joints, in URDF order."""
    return [j.name for j in tree.joints() if j.joint_type != "fixed" and j.name in frame]


def _log_robot(rec: Any, urdf: Path, tree: Any, time_s: np.ndarray, angles: Mapping[str, np.ndarray],
               base: np.ndarray | None) -> dict[str, int]:
    """The URDF (static) under ``world/robot`` animated by joint angles [rad] and a base position [m]."""
    import rerun as rr

    counts: dict[str, int] = {}
    rec.log_file_from_path(urdf, entity_path_prefix="world/robot", static=True)
    times = [rr.TimeColumn(TIME, duration=time_s)]
    for j in tree.joints():
        if j.name not in angles or j.joint_type == "fixed":
            continue
        q = np.asarray(angles[j.name], dtype=float)
        lo, hi = j.limit_lower, j.limit_upper
        if j.joint_type == "revolute" and lo is not None and hi is not None and hi > lo:
            q = np.clip(q, lo, hi)  # limit violations are reported by the checks, not the viewer
        rec.send_columns(f"robot_transforms/{j.name}", indexes=times,
                         columns=j.compute_transform_columns(q.tolist(), clamp=False))
        counts[f"robot_transforms/{j.name}"] = len(q)
    if base is not None:
        # the floating base: root link frame placed in the world entity's frame
        rec.send_columns("robot_transforms/base", indexes=times,
                         columns=rr.Transform3D.columns(
                             translation=base, child_frame=[tree.root_link().name] * len(base),
                             parent_frame=["tf#/world"] * len(base)))
        counts["robot_transforms/base"] = len(base)
    return counts


# --------------------------------------------------------------------------------------------------
# a sample


def log_sample(
    rec: Any,
    sample: pd.DataFrame,
    meta: Mapping[str, Any] | None,
    robot: RobotFiles,
    *,
    verified: Mapping[str, Any] | None = None,
    cfg: RecordConfig = RecordConfig(),
) -> dict[str, int]:
    """Log a robot sample: the URDF animated by the joint trajectories, planned CoM/ZMP/soles, support
    polygon, and the verification run's CoP beside the plan when the verify JSON has a CoP trace.

    Args:
        sample: processed/samples frame (``time_s``, one column per URDF joint [rad], ``support``,
            ``com_*_m``, ``zmp_*_m``, ``sole_*_m``).
        meta: its walklib metadata (``params``, ``source_trial``).
        robot: the robot's files (:func:`robot_files`).
        verified: the verify JSON of this sample.
    """
    import rerun as rr
    import rerun.urdf as rru

    if "time_s" not in sample:
        raise InputError("<sample>", "no time_s column")
    counts: dict[str, int] = {}
    _log_view(rec)
    full = sample
    full_t = full["time_s"].to_numpy(dtype=float)
    sample = full.iloc[::decimation_step(full_t, cfg.max_rate_hz)].reset_index(drop=True)
    time_s = sample["time_s"].to_numpy(dtype=float)
    n = len(sample)
    tree = rru.UrdfTree.from_file_path(robot.urdf)
    joints = joint_columns(sample, tree)
    angles = {j: sample[j].to_numpy(dtype=float) for j in joints}
    soles = sole_positions(tree, robot, angles, n) if robot.soles else {}
    base = base_positions(sample, soles)
    counts.update(_log_robot(rec, robot.urdf, tree, time_s, angles, base))
    times = [rr.TimeColumn(TIME, duration=time_s)]

    def cols(*names: str) -> bool:
        return all(c in sample for c in names)

    if cols("com_x_m", "com_y_m", "com_z_m"):
        com = sample[["com_x_m", "com_y_m", "com_z_m"]].to_numpy(dtype=float)
        rec.send_columns("world/plan/com", indexes=times,
                         columns=rr.Points3D.columns(positions=com, radii=np.full(n, 0.02, dtype=np.float32),
                                                     colors=np.tile([255, 255, 0], (n, 1)).astype(np.uint8)))
        counts["world/plan/com"] = n
        # the CoM's ground projection, so it can be read against the ZMP and the support polygon
        counts["world/plan/com_ground"] = _send_points(rec, "world/plan/com_ground", times,
                                                       np.column_stack([com[:, :2], np.zeros(n)]), np.ones(n, int),
                                                       radius=0.01, colours=np.tile([255, 255, 0], (n, 1)).astype(np.uint8))
    if cols("zmp_x_m", "zmp_y_m"):
        zmp = np.column_stack([sample["zmp_x_m"], sample["zmp_y_m"], np.zeros(n)]).astype(float)
        if cols("sole_l_z_m", "sole_r_z_m"):
            zmp[:, 2] = np.minimum(sample["sole_l_z_m"], sample["sole_r_z_m"])
        rec.send_columns("world/plan/zmp", indexes=times,
                         columns=rr.Points3D.columns(positions=zmp, radii=np.full(n, 0.015, dtype=np.float32),
                                                     colors=np.tile([0, 200, 255], (n, 1)).astype(np.uint8)))
        counts["world/plan/zmp"] = n
        counts["plots/zmp/x"] = _send_series(rec, cfg.series_max_rate_hz, "plots/zmp/x", full_t,
                                             full["zmp_x_m"].to_numpy(dtype=float), name="planned ZMP x [m]")
        counts["plots/zmp/y"] = _send_series(rec, cfg.series_max_rate_hz, "plots/zmp/y", full_t,
                                             full["zmp_y_m"].to_numpy(dtype=float), name="planned ZMP y [m]")
    if cols(*[f"sole_{s}_{a}_m" for s in SIDES for a in "xyz"]):
        soles_w = np.stack([sample[[f"sole_{s}_{a}_m" for a in "xyz"]].to_numpy(dtype=float) for s in SIDES], axis=1)
        flat, lengths = _points_by_row(soles_w, np.ones((n, 2), dtype=bool))
        counts["world/plan/soles"] = _send_points(rec, "world/plan/soles", times, flat, lengths, radius=0.012)
        rings = support_polygons(sample, robot.foot_length_m, robot.foot_width_m)
        rec.send_columns("world/plan/support_polygon", indexes=times,
                         columns=rr.LineStrips3D.columns(
                             strips=rings, radii=np.full(n, cfg.line_radius_m / 2, dtype=np.float32),
                             colors=np.tile([0, 255, 120], (n, 1)).astype(np.uint8)))
        counts["world/plan/support_polygon"] = n
    cop = cop_trace(verified)
    if cop is not None:
        m = len(cop)
        rec.send_columns("world/verify/cop", indexes=[rr.TimeColumn(TIME, duration=cop["time_s"].to_numpy())],
                         columns=rr.Points3D.columns(
                             positions=np.column_stack([cop["x_m"], cop["y_m"], np.zeros(m)]),
                             radii=np.full(m, 0.012, dtype=np.float32),
                             colors=np.tile([255, 0, 160], (m, 1)).astype(np.uint8)))
        counts["world/verify/cop"] = m
        counts["plots/cop/x"] = _send_series(rec, cfg.series_max_rate_hz, "plots/cop/x", cop["time_s"].to_numpy(), cop["x_m"].to_numpy(),
                                             name="measured CoP x [m]", colour=(255, 0, 160))
        counts["plots/cop/y"] = _send_series(rec, cfg.series_max_rate_hz, "plots/cop/y", cop["time_s"].to_numpy(), cop["y_m"].to_numpy(),
                                             name="measured CoP y [m]", colour=(255, 0, 160))
    for j in joints:
        counts[f"plots/joints_deg/{j}"] = _send_series(rec, cfg.series_max_rate_hz, f"plots/joints_deg/{j}", full_t,
                                                       np.degrees(full[j].to_numpy(dtype=float)),
                                                       name=f"{j} [deg]")
    if "phase" in full:
        phase = full["phase"].astype(str).to_numpy()
        change = np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]])
        counts["events"] = _send_text(rec, "events", full_t[change], [f"phase {phase[i]}" for i in change])
    text = _markdown_table("Robot walking parameters", dict((meta or {}).get("params") or {}))
    text += f"\nsource trial: {(meta or {}).get('source_trial', '?')}\n"
    if verified:
        text += "\n" + _markdown_table("Verification", {k: v for k, v in verified.items() if k != "provenance"})
    rec.log("summary", rr.TextDocument(text, media_type="text/markdown"), static=True)
    counts["summary"] = 1
    return counts


# --------------------------------------------------------------------------------------------------
# a follow trial


def sample_ids(log: pd.DataFrame) -> np.ndarray:
    """The follow log's ``sample_id`` as strings, "" where no sample is being walked (None, NaN, "")."""
    sid = log["sample_id"]
    return np.where(sid.isna().to_numpy(), "", sid.astype(str).to_numpy()).astype(str)


def log_follow(
    rec: Any,
    log: pd.DataFrame,
    summary: Mapping[str, Any] | None = None,
    *,
    person: pd.DataFrame | None = None,
    person_meta: Mapping[str, Any] | None = None,
    robot: RobotFiles | None = None,
    cfg: RecordConfig = RecordConfig(),
) -> dict[str, int]:
    """Log a follow trial: the person and the simulated robot in one world frame, the following error,
    the current sample and each switch.

    Args:
        log: reports/follow/<t>/log.parquet (``time_s``, ``person_x_m``, ``robot_x_m``, ``error_mm``,
            ``sample_id``, ``event``; optional URDF joint columns [rad] and ``robot_y_m``/``robot_z_m``).
        summary: its summary.json.
        person: the person's marker tracks (wide marker frame), when at hand.
        robot: the robot's files; the URDF is animated when the log carries its joint columns.
    """
    import rerun as rr

    if "time_s" not in log:
        raise InputError("<follow log>", "no time_s column")
    counts: dict[str, int] = {}
    _log_view(rec)
    time_s = log["time_s"].to_numpy(dtype=float)
    n = len(log)
    step = decimation_step(time_s, cfg.max_rate_hz)
    idx = np.arange(0, n, step)
    times_dec = [rr.TimeColumn(TIME, duration=time_s[idx])]

    if person is not None and "time_s" in person:
        names = marker_names(person, person_meta)
        pt = person["time_s"].to_numpy(dtype=float)
        pidx = np.arange(0, len(person), decimation_step(pt, cfg.max_rate_hz))
        pos = marker_array(person, names)[pidx]
        flat, lengths = _points_by_row(pos, np.ones(pos.shape[:2], dtype=bool))
        counts["world/person/markers"] = _send_points(rec, "world/person/markers", [rr.TimeColumn(TIME, duration=pt[pidx])],
                                                      flat, lengths, radius=cfg.marker_radius_m)
    if "person_x_m" in log:
        p = np.column_stack([log["person_x_m"], log.get("person_y_m", pd.Series(np.zeros(n))),
                             np.full(n, cfg.person_height_m)]).astype(float)[idx]
        flat, lengths = _points_by_row(p[:, None, :], np.ones((len(idx), 1), dtype=bool))
        counts["world/person/position"] = _send_points(rec, "world/person/position", times_dec, flat, lengths,
                                                       radius=0.04, colours=np.tile([30, 200, 30], (len(flat), 1)))
    robot_base = None
    if "robot_x_m" in log:
        robot_base = np.column_stack([log["robot_x_m"], log.get("robot_y_m", pd.Series(np.zeros(n))),
                                      log.get("robot_z_m", pd.Series(np.full(n, np.nan)))]).astype(float)
    animated = False
    if robot is not None:
        import rerun.urdf as rru

        tree = rru.UrdfTree.from_file_path(robot.urdf)
        joints = joint_columns(log, tree)
        if joints:
            angles = {j: log[j].to_numpy(dtype=float)[idx] for j in joints}
            base = None
            if robot_base is not None:
                base = robot_base[idx].copy()
                if np.isnan(base[:, 2]).any():
                    # no base height in the log: stand the lower sole on the floor
                    soles = sole_positions(tree, robot, angles, len(idx)) if robot.soles else {}
                    z = -np.min(np.stack([v[:, 2] for v in soles.values()]), axis=0) if soles else np.zeros(len(idx))
                    base[:, 2] = np.where(np.isnan(base[:, 2]), z, base[:, 2])
            counts.update(_log_robot(rec, robot.urdf, tree, time_s[idx], angles, base))
            animated = True
    if robot_base is not None and not animated:
        # no joint angles in the log: the robot is a box of its size standing at its base position
        half = np.array([0.5 * (robot.foot_length_m if robot else 0.16), 0.15, 0.3])
        b = robot_base[idx].copy()
        b[:, 2] = half[2]
        rec.send_columns("world/robot/position", indexes=times_dec,
                         columns=rr.Boxes3D.columns(centers=b, half_sizes=np.tile(half, (len(b), 1)),
                                                    colors=np.tile([230, 120, 0], (len(b), 1)).astype(np.uint8)))
        counts["world/robot/position"] = len(b)
    if "error_mm" in log:
        counts["plots/error_mm"] = _send_series(rec, cfg.series_max_rate_hz, "plots/error_mm", time_s, log["error_mm"].to_numpy(dtype=float),
                                                name="following error [mm]", colour=(230, 50, 50))
    for who in ("person", "robot"):
        if f"{who}_x_m" in log:
            counts[f"plots/position_m/{who}"] = _send_series(
                rec, cfg.series_max_rate_hz, f"plots/position_m/{who}", time_s, log[f"{who}_x_m"].to_numpy(dtype=float),
                name=f"{who} x [m]", colour=(30, 200, 30) if who == "person" else (230, 120, 0))
    if "sample_id" in log:
        sid = sample_ids(log)
        change = [i for i in np.flatnonzero(np.r_[True, sid[1:] != sid[:-1]]) if sid[i]]
        texts = [("current sample " if k == 0 else "switch to ") + sid[i] for k, i in enumerate(change)]
        counts["follow/sample"] = _send_text(rec, "follow/sample", time_s[change], texts)
    if "event" in log:
        ev = log["event"]
        mask = ev.notna().to_numpy() & (ev.astype(str).str.len() > 0).to_numpy()
        mask &= ~ev.astype(str).isin(["None", "nan"]).to_numpy()
        counts["events"] = _send_text(rec, "events", time_s[mask], ev[mask].astype(str).tolist())
    decisions = [d for d in (summary or {}).get("decisions") or [] if isinstance(d, Mapping) and "time_s" in d]
    if decisions:
        def _f(d: Mapping[str, Any], k: str) -> str:
            v = d.get(k)
            return f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)

        texts = [f"person {_f(d, 'person_speed_mps')} m/s, error {_f(d, 'error_mm')} mm -> target "
                 f"{_f(d, 'target_speed_mps')} m/s; best {d.get('best')} (S_ret {_f(d, 's_ret')}), chosen "
                 f"{d.get('chosen')}" + (" [saturated]" if d.get("saturated") else "") for d in decisions]
        counts["follow/decisions"] = _send_text(rec, "follow/decisions", [float(d["time_s"]) for d in decisions], texts)
    if summary:
        text = _markdown_table("Follow trial", {k: v for k, v in summary.items() if k != "provenance"})
        rec.log("summary", rr.TextDocument(text, media_type="text/markdown"), static=True)
        counts["summary"] = 1
    return counts


# --------------------------------------------------------------------------------------------------
# reading back (tests, `walklib record --check`)


def read_recording(path: str | Path) -> dict[str, Any]:
    """Entity paths, timelines and rows per entity of an ``.rrd`` (read with ``rerun.chunk.RrdReader``)."""
    from rerun.chunk import RrdReader

    if not Path(path).is_file():
        raise InputError(path, "recording not found")
    store = RrdReader(str(path)).store()
    schema = store.schema()
    entities = sorted(str(e) for e in schema.entity_paths())
    timelines = sorted({str(c).split("timeline:")[-1].rstrip(")") for c in schema.index_columns()})
    rows: dict[str, int] = {}
    static: dict[str, int] = {}
    for e in entities:
        for ch in store.stream().filter(content=e).to_chunks():
            rb = ch.to_record_batch()
            if not rb.schema.metadata or rb.schema.metadata.get(b"rerun:entity_path", b"").decode() != e:
                continue  # a filter on a path may also yield its children
            is_static = not any((f.metadata or {}).get(b"rerun:kind") == b"index" for f in rb.schema)
            into = static if is_static else rows
            into[e] = into.get(e, 0) + ch.num_rows
    return {"entities": entities, "timelines": timelines, "rows": rows, "static": static}


def recording_id(kind: str, name: str) -> str:
    """A stable recording id (same inputs, same id) so re-recorded files replace each other in a viewer."""
    return f"walklib-{kind}-{name}"


def remove_stale_temps(folder: str | Path) -> None:
    """Remove temp files a killed run left in ``folder`` (``.<name>.*.tmp``)."""
    for p in Path(folder).glob(".*.rrd.*.tmp"):
        with contextlib.suppress(OSError):
            os.unlink(p)
