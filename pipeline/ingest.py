"""Ingest: a capture as read (any format) -> canonical marker tracks in the world frame.

Pure functions, no file I/O: :class:`RawCapture` is what every reader in ``pipeline.io`` returns;
:func:`ingest_capture` turns it into the wide frame of docs/contracts.md ("processed/ingested"):

1. time: evenly stamped captures keep their samples; uneven ones are resampled onto a uniform grid
   (:func:`to_uniform_grid`);
2. names: the marker set maps source labels / LED ids to canonical names (others sanitised);
3. units -> metres;
4. axes: the vertical axis is detected from the data (:func:`detect_up_axis`) or taken from config, and
   mapped to world +Z with a proper rotation;
5. heading: the main walking direction of the pelvis in the horizontal plane (PCA) is rotated onto +X;
   a trial whose direction of travel changes by more than a threshold is flagged ``turning``.
"""

from __future__ import annotations

import math
import warnings as _pywarn
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import param
from pipeline.errors import InputError
from pipeline.io.markersets import CANONICAL_MARKERS, PELVIS_MARKERS, MarkerSet, order_markers, output_names

UNIT_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "millimeters": 1e-3, "millimetres": 1e-3, "meters": 1.0,
             "metres": 1.0}
AXES = ("x", "y", "z")
MAX_GRID_GROWTH = 10.0  # a resampling grid this many times longer than the capture means a broken time stamp


@dataclass(frozen=True)
class IngestConfig:
    """The ``[ingest]`` table of configs/pipeline.toml."""

    up_axis: str = param("auto", choices=("auto", "+x", "-x", "+y", "-y", "+z", "-z"),
                         doc="source axis that points up; auto = detect from the data")
    uniform_jitter_frac: float = param(0.25, unit="sample intervals", min=0.0, max=0.5,
                                       doc="time stamps within this of a uniform grid count as evenly sampled")
    nominal_rate_tolerance_frac: float = param(0.005, min=0.0, max=0.1,
                                               doc="a measured rate this close to the nominal one is the nominal")
    resample_rate: str = param("measured", choices=("measured", "nominal"),
                               doc="grid rate for uneven captures: 1/median interval, or the nominal rate")
    max_interp_interval_samples: float = param(1.5, unit="median sample intervals", min=1.0, max=10.0,
                                               doc="never interpolate across a longer interval (dropped frames)")
    mhad_nominal_rate_hz: float = param(480.0, unit="Hz", min=1.0, max=10000.0,
                                        doc="nominal rate of MHAD text captures (PhaseSpace Impulse)")
    detect_min_canonical: int = param(4, min=1, max=25,
                                      doc="a marker set is detected when it names at least this many canonical markers")
    detect_min_led_fraction: float = param(0.9, min=0.0, max=1.0,
                                           doc="an LED-id set must list this fraction of the file's LED ids")
    heading_min_travel_m: float = param(0.3, unit="m", min=0.0, max=100.0,
                                        doc="below this pelvis travel the walking direction is not estimated")
    turning_threshold_deg: float = param(45.0, unit="deg", min=1.0, max=360.0,
                                         doc="a trial whose heading spans more than this is turning")
    turning_chord_m: float = param(1.0, unit="m", min=0.05, max=20.0,
                                   doc="heading measured over pelvis displacements of this length")
    c3d_read_timeout_s: float = param(60.0, unit="s", min=0.0, max=3600.0,
                                      doc="a C3D reader (ezc3d, in a child process) is stopped after this "
                                          "long and the file refused; 0 = read in-process, no limit")


@dataclass
class RawCapture:
    """A capture as read from its file, before any mapping (what every reader returns).

    Attributes:
        path: the source file (for messages).
        source_format: ``phasespace_csv_wide``, ``phasespace_csv_long``, ``phasespace_mhad``, ``c3d``, ``trc``.
        labels: (M,) source labels, or LED ids as decimal strings when ``label_kind == "led_id"``.
        label_kind: ``"name"`` or ``"led_id"``.
        positions: (N, M, 3) positions in source units and source axes; NaN = not seen.
        time_s: (N,) sample times [s] from the first sample, strictly increasing (maybe uneven).
        frames: (N,) source frame numbers (for messages).
        nominal_rate_hz: the rate the file declares, if any [Hz].
        units: source length unit (``mm``, ``cm``, ``m``).
        up_axis: the source's vertical axis when the format defines it (PhaseSpace: ``+y``), else None.
        warnings: recoverable problems found while reading (no file name; the CLI adds it).
        source_start_s: the file's time of the first sample [s] (TRC), recorded in the metadata.
    """

    path: str
    source_format: str
    labels: tuple[str, ...]
    label_kind: str
    positions: np.ndarray
    time_s: np.ndarray
    frames: np.ndarray
    nominal_rate_hz: float | None
    units: str
    up_axis: str | None = None
    warnings: list[str] = field(default_factory=list)
    source_start_s: float = 0.0


@dataclass(frozen=True)
class Ingested:
    """Ingest result: the wide frame (contract columns) and its metadata (without provenance)."""

    frame: pd.DataFrame
    meta: dict[str, Any]

    @property
    def warnings(self) -> list[str]:
        return list(self.meta["warnings"])


# --- time -------------------------------------------------------------------------------------------------

def to_uniform_grid(
    time_s: np.ndarray,
    positions: np.ndarray,
    nominal_rate_hz: float | None,
    cfg: IngestConfig,
) -> tuple[np.ndarray, float, dict[str, Any]]:
    """Put samples on a uniform time grid ``k / rate``.

    Evenly stamped samples (every stamp within ``uniform_jitter_frac`` of an interval from the uniform grid
    through the first and last stamp) are kept as they are, at the mean rate (the nominal rate when within
    ``nominal_rate_tolerance_frac`` of it). Otherwise every marker is linearly interpolated onto
    ``t0 + k / rate`` (rate: 1 / median interval, or the nominal rate), using only the two raw samples that
    bracket a grid time, and only when both are seen and no more than ``max_interp_interval_samples``
    median intervals apart: a not-seen sample or a dropped frame stays a gap (NaN), never bridged.

    Args:
        time_s: (N,) strictly increasing sample times [s].
        positions: (N, M, 3) positions, NaN = not seen.
        nominal_rate_hz: the declared rate [Hz], if any.
    Returns:
        (K, M, 3) positions on the grid, the grid rate [Hz], and a description for the metadata.
    """
    t = np.asarray(time_s, dtype=float) - float(time_s[0])
    n = len(t)
    if n < 2:
        if nominal_rate_hz:
            return positions.copy(), float(nominal_rate_hz), {"resampled": False, "measured_rate_hz": None}
        raise ValueError("one sample and no nominal rate: the rate is unknown")
    mean_dt = t[-1] / (n - 1)
    dev = np.abs(t - np.arange(n) * mean_dt)
    d = np.diff(t)
    med_dt = float(np.median(d))
    info: dict[str, Any] = {
        "measured_rate_hz": 1.0 / mean_dt,
        "median_interval_rate_hz": 1.0 / med_dt,
        "max_stamp_deviation_s": float(dev.max()),
        "n_source_samples": n,
    }
    if dev.max() <= cfg.uniform_jitter_frac * mean_dt:
        rate = 1.0 / mean_dt
        if nominal_rate_hz and abs(rate / nominal_rate_hz - 1.0) <= cfg.nominal_rate_tolerance_frac:
            rate = float(nominal_rate_hz)
        info.update(resampled=False)
        return positions.copy(), rate, info
    if cfg.resample_rate == "nominal" and nominal_rate_hz:
        rate = float(nominal_rate_hz)
    else:
        rate = 1.0 / med_dt
    # one wrong stamp (a jump of hours) would make a grid of millions of empty samples (gigabytes)
    n_grid = t[-1] * rate + 1.0
    if not math.isfinite(n_grid) or n_grid > MAX_GRID_GROWTH * n + 1000:
        big = int(np.argmax(d))
        raise ValueError(f"time stamps span {t[-1]:.6g} s for {n} samples at {rate:.6g} Hz: a uniform grid would "
                         f"have {n_grid:.3g} samples (largest jump {d[big]:.6g} s, after sample {big}); "
                         "a time stamp is wrong")
    k = np.arange(int(math.floor(t[-1] * rate + 1e-9)) + 1)
    grid = k / rate
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, n - 1)
    j = np.minimum(i + 1, n - 1)
    gap = t[j] - t[i]
    exact = np.abs(grid - t[i]) <= 1e-6 * med_dt
    w = np.where(gap > 0, (grid - t[i]) / np.where(gap > 0, gap, 1.0), 0.0)
    w = np.where(exact, 0.0, w)[:, None, None]
    with np.errstate(invalid="ignore"):
        out = (1.0 - w) * positions[i] + w * np.where(exact[:, None, None], 0.0, positions[j])
    out[exact] = positions[i[exact]]
    too_far = ~exact & (gap > cfg.max_interp_interval_samples * med_dt)
    out[too_far] = np.nan
    info.update(resampled=True, method="linear, no interpolation across not-seen samples or dropped frames",
                n_long_intervals=int(np.sum(d > cfg.max_interp_interval_samples * med_dt)))
    return out, rate, info


# --- axes -------------------------------------------------------------------------------------------------

def _axis_code(k: int, sign: float) -> str:
    return ("+" if sign > 0 else "-") + AXES[k]


def _parse_axis(code: str) -> tuple[int, float]:
    return AXES.index(code[1]), (1.0 if code[0] == "+" else -1.0)


def detect_up_axis(
    positions_m: np.ndarray, names: list[str], segments: dict[str, str]
) -> tuple[int, float, dict[str, Any]]:
    """The source axis that points up, from the data.

    The vertical axis is the one along which the body is *tall* within a frame and markers *travel
    little* over the trial: score = median over frames of the spread of the markers (max - min) minus
    the median over markers of each marker's own range (5th to 95th percentile) over time. Walking
    direction: short spread, long travel; lateral: small spread; vertical: the largest score.
    The sign: feet below the pelvis when the marker set says which markers are which, otherwise the
    side on which most markers lie (labs put the origin on the floor).

    Args:
        positions_m: (N, M, 3) positions [m] in source axes, NaN = not seen.
    Returns:
        axis index (0, 1, 2), sign (+1/-1), and the evidence (scores, how the sign was chosen).
    """
    # a few thousand evenly spaced frames decide as well as all of them (long 480 Hz captures)
    P = positions_m[:: max(1, positions_m.shape[0] // 5000)]
    seen_per_frame = np.sum(np.isfinite(P[..., 0]), axis=1)
    rows = P[seen_per_frame >= 3] if np.any(seen_per_frame >= 3) else P
    with _pywarn.catch_warnings():
        _pywarn.simplefilter("ignore", RuntimeWarning)  # all-NaN slices are expected (unseen markers)
        spread = np.nanmedian(np.nanmax(rows, axis=1) - np.nanmin(rows, axis=1), axis=0)
        travel = np.nanmedian(np.nanpercentile(P, 95, axis=0) - np.nanpercentile(P, 5, axis=0), axis=0)
    score = np.nan_to_num(spread, nan=-np.inf) - np.nan_to_num(travel, nan=0.0)
    k = int(np.argmax(score))
    feet = [i for i, n in enumerate(names) if segments.get(n, "").startswith("foot")]
    pelvis = [i for i, n in enumerate(names) if segments.get(n) == "pelvis"]
    how = "median marker coordinate (floor at the origin)"
    sign = 0.0
    if feet and pelvis:
        with _pywarn.catch_warnings():
            _pywarn.simplefilter("ignore", RuntimeWarning)
            diff = np.nanmean(P[:, pelvis, k]) - np.nanmean(P[:, feet, k])
        if np.isfinite(diff) and diff != 0:
            sign = float(np.sign(diff))
            how = "pelvis markers above foot markers"
    if sign == 0.0:
        med = np.nanmedian(P[..., k])
        sign = 1.0 if not np.isfinite(med) or med >= 0 else -1.0
    evidence = {
        "scores_m": {AXES[a]: (float(score[a]) if np.isfinite(score[a]) else None) for a in range(3)},
        "sign_from": how,
    }
    return k, sign, evidence


def up_rotation(k: int, sign: float) -> np.ndarray:
    """Proper rotation (3, 3) taking source coordinates to a frame whose +Z is ``sign * e_k``.

    The other two source axes follow cyclically (up = +y: world X = source z, Y = source x), so the
    matrix has determinant +1 whatever the vertical axis and its sign.
    """
    z = np.zeros(3)
    z[k] = sign
    x = np.zeros(3)
    x[(k + 1) % 3] = 1.0
    y = np.cross(z, x)
    return np.vstack([x, y, z])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --- walking direction ------------------------------------------------------------------------------------

def pelvis_track(positions: np.ndarray, names: list[str]) -> tuple[np.ndarray, str]:
    """(N, 3) per-frame centroid of the pelvis markers (all markers when there are none), and which."""
    idx = [i for i, n in enumerate(names) if n in PELVIS_MARKERS]
    which = "the pelvis markers"
    if not idx:
        idx = list(range(len(names)))
        which = "all markers (no pelvis markers)"
    sub = positions[:, idx]
    seen = np.isfinite(sub[..., 0])
    cnt = seen.sum(axis=1)
    with np.errstate(invalid="ignore"):
        c = np.where(seen[..., None], sub, 0.0).sum(axis=1) / cnt[:, None]
    c[cnt == 0] = np.nan
    return c, which


def walking_heading(track: np.ndarray, *, min_travel_m: float) -> tuple[float | None, float]:
    """Main horizontal walking direction [rad] of a (N, 3) track, and the travel along it [m].

    The direction from where the trial starts to where it ends (means of the first and last 10 % of the
    seen samples) when that is at least ``min_travel_m``; otherwise the principal axis of the x, y samples
    (a back-and-forth capture), signed the same way. None when the travel is below ``min_travel_m``
    (standing, treadmill).
    """
    xy = track[np.isfinite(track[:, 0]), :2]
    if len(xy) < 3:
        return None, 0.0
    centred = xy - xy.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    u = vt[0]
    m = max(1, len(xy) // 10)
    disp = xy[-m:].mean(axis=0) - xy[:m].mean(axis=0)
    dist = float(np.hypot(*disp))
    if dist >= min_travel_m:
        # Start-to-end displacement: unbiased by the pelvis' lateral sway and by how long the person
        # stood at either end (PCA of the samples was 0.2-0.7 deg off on synthetic straight walks).
        return math.atan2(disp[1], disp[0]), dist
    along = float(disp @ u)
    if along < 0:
        u, along = -u, -along
    if along < min_travel_m:
        return None, along
    return math.atan2(u[1], u[0]), along


def heading_span_deg(track: np.ndarray, time_s: np.ndarray, *, chord_m: float) -> float:
    """How much the direction of travel changes over a trial [deg] (0 for a straight walk).

    The horizontal track is averaged into 0.1 s bins; the direction is that of each chord from a bin to
    the first later bin at least ``chord_m`` away (so the pelvis' side-to-side sway and noise do not count);
    the span is the range of the unwrapped chord directions.
    """
    ok = np.isfinite(track[:, 0])
    if ok.sum() < 3:
        return 0.0
    t, xy = time_s[ok], track[ok, :2]
    bins = np.floor(t / 0.1).astype(np.int64)
    ub, inv = np.unique(bins, return_inverse=True)
    pts = np.zeros((len(ub), 2))
    np.add.at(pts, inv, xy)
    pts /= np.bincount(inv)[:, None]
    heads = []
    j = 0
    for i in range(len(pts)):
        j = max(j, i + 1)
        while j < len(pts) and np.hypot(*(pts[j] - pts[i])) < chord_m:
            j += 1
        if j >= len(pts):
            break
        dx, dy = pts[j] - pts[i]
        heads.append(math.atan2(dy, dx))
    if len(heads) < 2:
        return 0.0
    un = np.unwrap(np.asarray(heads))
    return float(np.degrees(un.max() - un.min()))


def lateral_side_check(P_w: np.ndarray, names: list[str], track_w: np.ndarray, rate_hz: float) -> float | None:
    """Median signed lateral offset [m] of ``*_l`` from ``*_r`` markers, left of travel positive.

    The direction of travel is the pelvis track's displacement over +-0.25 s (world +X where the pelvis
    hardly moves), so a trial that turns is judged frame by frame. None when no left/right pair is seen.
    """
    w = max(1, int(round(0.25 * rate_hz)))
    v = np.full_like(track_w[:, :2], np.nan)
    if len(track_w) > 2 * w:
        v[w:-w] = track_w[2 * w:, :2] - track_w[:-2 * w, :2]
    speed = np.hypot(v[:, 0], v[:, 1])
    moving = np.isfinite(speed) & (speed > 0.05)
    d = np.where(moving[:, None], v / np.where(moving, speed, 1.0)[:, None], np.array([1.0, 0.0]))
    offsets = []
    for base in sorted({c[:-2] for c in CANONICAL_MARKERS if c.endswith("_l")}):
        left, right = f"{base}_l", f"{base}_r"
        if left in names and right in names:
            lr = P_w[:, names.index(left), :2] - P_w[:, names.index(right), :2]
            cross = d[:, 0] * lr[:, 1] - d[:, 1] * lr[:, 0]
            if np.isfinite(cross).any():
                offsets.append(float(np.nanmedian(cross)))
    return float(np.median(offsets)) if offsets else None


# --- the transform ----------------------------------------------------------------------------------------

def ingest_capture(raw: RawCapture, marker_set: MarkerSet | None, cfg: IngestConfig,
                   *, set_choice: dict[str, Any] | None = None) -> Ingested:
    """A read capture -> contract frame + metadata (see the module docstring for the steps).

    Args:
        raw: what a reader returned.
        marker_set: the set naming the markers (None: sanitised source names).
        cfg: the ``[ingest]`` config.
        set_choice: how the set was chosen (recorded in the metadata).
    Raises:
        InputError: nothing is ever seen, the rate cannot be told, or the units are unknown.
    """
    warnings = list(raw.warnings)
    if raw.positions.ndim != 3 or raw.positions.shape[0] == 0 or raw.positions.shape[1] == 0:
        raise InputError(raw.path, "no markers or no frames in the capture")
    unit = raw.units.strip().lower()
    if unit not in UNIT_TO_M:
        raise InputError(raw.path, f"unknown length unit {raw.units!r} (expected mm, cm or m)")
    scale = UNIT_TO_M[unit]

    names_or_none, dup_notes = output_names(raw.labels, marker_set, label_kind=raw.label_kind)
    warnings += dup_notes
    keep = [i for i, n in enumerate(names_or_none) if n is not None]
    dropped = len(raw.labels) - len(keep)
    names = [names_or_none[i] for i in keep]
    if not names:
        raise InputError(raw.path, "the marker set drops every marker of the capture")
    P = raw.positions[:, keep, :].astype(float) * scale
    if marker_set is not None and marker_set.label_kind == "led_id" and raw.label_kind == "led_id":
        # an LED layout is fixed: LEDs the logger did not write are kept as all-NaN columns, so every
        # capture of one layout has the same columns
        absent = [e for e in marker_set.entries if e.name not in names]
        if absent:
            warnings.append(f"{len(absent)} LED(s) of marker set {marker_set.name} absent from the file, kept as "
                            "all-NaN columns: " + ", ".join(f"{e.name} ({'/'.join(e.labels)})" for e in absent))
            names = names + [e.name for e in absent]
            P = np.concatenate([P, np.full((P.shape[0], len(absent), 3), np.nan)], axis=1)

    seen = np.isfinite(P[..., 0])
    if not seen.any():
        raise InputError(raw.path, "no marker is ever seen: every sample is not seen (cond <= 0, 0 0 0, NaN or Inf)")
    never = [names[i] for i in np.flatnonzero(~seen.any(axis=0)) if i < len(keep)]
    if never:
        warnings.append(f"{len(never)} marker(s) never seen, kept as all-NaN columns: {', '.join(never)}")

    try:
        P, rate, time_info = to_uniform_grid(raw.time_s, P, raw.nominal_rate_hz, cfg)
    except ValueError as exc:
        raise InputError(raw.path, str(exc)) from None
    if time_info.get("resampled"):
        warnings.append(
            f"uneven time stamps (up to {time_info['max_stamp_deviation_s'] * 1e3:.2f} ms off a uniform grid): "
            f"resampled onto a uniform {rate:.3f} Hz grid by linear interpolation")

    segments = marker_set.segments if marker_set is not None else {}
    segments = {n: segments[n] for n in names if n in segments}

    # --- vertical axis
    if cfg.up_axis != "auto":
        k, sign = _parse_axis(cfg.up_axis)
        up_info: dict[str, Any] = {"method": "config"}
    else:
        k, sign, up_info = detect_up_axis(P, names, segments)
        up_info["method"] = "detected"
        declared = raw.up_axis or (marker_set.up_axis if marker_set is not None else None)
        if declared and declared != _axis_code(k, sign):
            warnings.append(f"vertical axis detected as {_axis_code(k, sign)}, but the source usually has "
                            f"{declared} up: using the detected axis (set [ingest] up_axis to override)")
    A = up_rotation(k, sign)

    # --- heading
    P_up = P @ A.T
    track, track_from = pelvis_track(P_up, names)
    if not any(n in PELVIS_MARKERS for n in names):
        warnings.append("no pelvis markers (asis_l/asis_r/psis_l/psis_r/sacrum) "
                        f"(marker set: {marker_set.name if marker_set else 'none detected'}): walking direction "
                        "taken from the centroid of all markers; later stages need the pelvis")
    heading, travel = walking_heading(track, min_travel_m=cfg.heading_min_travel_m)
    if heading is None:
        warnings.append(f"the centroid of {track_from} travels only {travel:.2f} m: walking direction not estimated, "
                        "heading left at 0")
        heading = 0.0
    R = rot_z(-heading) @ A
    P_w = P @ R.T
    time_s = np.arange(P_w.shape[0]) / rate
    track_w = track @ rot_z(-heading).T
    span = heading_span_deg(track_w, time_s, chord_m=cfg.turning_chord_m)
    turning = span > cfg.turning_threshold_deg
    if turning:
        warnings.append(f"the trial turns: its walking direction spans {span:.0f} deg "
                        f"(> {cfg.turning_threshold_deg:.0f}); the mean direction is aligned with +X, "
                        "straight-walk analyses should split or skip it")

    # --- left/right consistency: left markers should lie to the left of the direction of travel (a
    # mirrored, left-handed source or swapped side labels put them on the right)
    side = lateral_side_check(P_w, names, track_w, rate)
    if side is not None and side < 0:
        warnings.append("left-side markers lie to the right of the direction of travel: the source axes may be "
                        "mirrored (left-handed) or the side labels swapped")

    ordered = order_markers(names)
    cols: dict[str, np.ndarray] = {"frame": np.arange(P_w.shape[0], dtype=np.int64), "time_s": time_s}
    for n in ordered:
        i = names.index(n)
        for a, axis in enumerate(AXES):
            cols[f"{n}_{axis}"] = np.ascontiguousarray(P_w[:, i, a], dtype=np.float64)
    df = pd.DataFrame(cols)

    meta: dict[str, Any] = {
        "rate_hz": float(rate),
        "n_frames": int(P_w.shape[0]),
        "markers": ordered,
        "segments": {n: segments[n] for n in ordered if n in segments},
        "source_file": raw.path.replace("\\", "/").rsplit("/", 1)[-1],
        "source_format": raw.source_format,
        "source_units": unit,
        "source_labels": {n: raw.labels[keep[names.index(n)]] for n in ordered if names.index(n) < len(keep)},
        "n_dropped_labels": dropped,
        "marker_set": marker_set.name if marker_set is not None else None,
        "marker_set_choice": set_choice or {},
        "time": {"nominal_rate_hz": raw.nominal_rate_hz, "source_start_s": raw.source_start_s, **time_info},
        "axes": {
            "up_source_axis": _axis_code(k, sign),
            "up": up_info,
            "source_to_world": [[float(v) for v in row] for row in R],
            "note": "world = source_to_world @ source (after units -> m); X forward, Y left, Z up",
        },
        "heading_deg": float(-math.degrees(heading)),
        "walking_direction_deg": float(math.degrees(heading)),
        "heading_from": track_from,
        "travel_m": float(travel),
        "turning": bool(turning),
        "turning_deg": float(span),
        "warnings": warnings,
    }
    return Ingested(df, meta)
