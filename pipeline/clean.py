"""Clean marker tracks: spikes become gaps, gaps are filled (linear, pchip or rigid), noise is filtered.

Pure functions over arrays; no file I/O. Positions are ``(N, M, 3)`` arrays [m] (time first, then
marker, then x y z) on a uniform time grid of ``rate_hz``; NaN means not seen or not trusted. The
command ``walklib clean`` (``pipeline/commands/clean.py``) reads and writes the files.

Order of the work, per trial:

1. :func:`detect_spikes`: samples a body cannot reach (faster than ``spike_max_speed_mps`` from the last
   trusted sample, or a second difference above ``spike_max_accel_mps2``) become gaps.
2. :func:`fill_gaps`: each interior gap gets one method (``auto``: ``rigid`` when at least three other
   markers of the same segment are measured through the gap and around it, otherwise the cubic
   (``pchip``, fill code 2) up to ``max_gap_s``; the cubic also for gaps up to ``auto_cubic_max_gap_s``,
   where it is the more accurate of the two). With only two partners, gaps longer than
   ``pair_fill_min_gap_s`` are filled from them (:func:`fill_pair`, also code 3). Longer gaps stay NaN and are reported as :class:`GapTooLong`. Gaps touching the
   start or the end of the trial are never extrapolated.
3. :func:`butterworth` (zero lag, ``sosfiltfilt``) or :func:`moving_average` (the paper's eq. 2), each
   applied per contiguous run of finite samples, so NaNs stay NaN.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.signal import butter as _butter_design
from scipy.signal import sosfiltfilt

from pipeline.config import param

FloatArray = NDArray[np.float64]

#: ``<marker>_fill`` codes of the tracks Parquet (docs/contracts.md).
FILL_MEASURED = 0
FILL_LINEAR = 1
FILL_PCHIP = 2
FILL_RIGID = 3
FILL_NAN = -1
FILL_CODES: dict[str, int] = {"linear": FILL_LINEAR, "pchip": FILL_PCHIP, "rigid": FILL_RIGID}
#: gap methods -> fill code: "pair" (two partners) is a segment fill like "rigid"
_METHOD_CODES: dict[str, int] = {**FILL_CODES, "pair": FILL_RIGID}
METHODS = ("linear", "pchip", "rigid")


@dataclass(frozen=True)
class CleanConfig:
    """``[clean]`` of configs/pipeline.toml."""

    method: str = param("auto", choices=("auto", "linear", "pchip", "rigid"),
                        doc="gap filler: auto = rigid where possible, else pchip; or one fixed method")
    max_gap_s: float = param(0.5, unit="s", min=0.0, max=60.0,
                             doc="longest gap filled by interpolation (linear, pchip)")
    rigid_max_gap_s: float = param(1.0, unit="s", min=0.0, max=60.0,
                                   doc="longest gap filled from the marker's segment partners")
    auto_cubic_max_gap_s: float = param(0.06, unit="s", min=0.0, max=60.0,
                                        doc="auto uses the cubic even where rigid is possible for gaps up to this long")
    pair_fill_min_gap_s: float = param(0.15, unit="s", min=0.0, max=60.0,
                                       doc="auto: with only two partners, gaps longer than this are filled from them")
    rigid_min_markers: int = param(3, min=3, max=64,
                                   doc="segment partners that must be measured through the gap")
    rigid_window_s: float = param(0.1, unit="s", min=0.0, max=5.0,
                                  doc="time each side of a gap whose frames the rigid transform is fitted on")
    rigid_min_spread_m: float = param(0.01, unit="m", min=0.0, max=1.0,
                                      doc="partners closer than this to a common line are not used")
    cubic_kind: str = param("spline", choices=("spline", "pchip"),
                            doc="the cubic interpolator behind method 'pchip' (fill code 2): spline or pchip")
    pchip_knot_spacing_s: float = param(0.02, unit="s", min=0.0, max=1.0,
                                        doc="spacing of the pchip knots taken each side of a gap")
    pchip_knots: int = param(3, min=2, max=20, doc="pchip knots taken each side of a gap")
    spike_max_speed_mps: float = param(12.0, unit="m/s", min=0.0, max=1000.0,
                                       doc="a marker moving faster than this from its last trusted sample is a spike; 0 = off")
    spike_max_duration_s: float = param(0.1, unit="s", min=0.0, max=10.0,
                                        doc="longest excursion (jump away and back) treated as a spike")
    spike_max_accel_mps2: float = param(1000.0, unit="m/s^2", min=0.0, max=1e6,
                                        doc="a second difference above this (at spike_accel_window_s) is a spike; 0 = off")
    spike_accel_window_s: float = param(0.01, unit="s", min=0.0, max=1.0,
                                        doc="time step of the second difference the acceleration test uses")
    filter: str = param("butterworth", choices=("butterworth", "moving_average", "none"),
                        doc="noise filter applied after gap filling")
    cutoff_hz: float = param(6.0, unit="Hz", min=0.01, max=1000.0, doc="Butterworth cut-off (-3 dB per pass)")
    filter_order: int = param(2, min=1, max=8, doc="Butterworth order per pass (filtfilt doubles it)")
    moving_average_window_s: float = param(0.05, unit="s", min=0.0, max=10.0,
                                           doc="moving-average window (2n+1 samples, eq. 2)")

    def validate(self) -> None:
        """Cross-field checks (called by pipeline.config.build)."""
        if self.method == "rigid" and self.rigid_max_gap_s <= 0:
            raise ValueError("method = 'rigid' needs rigid_max_gap_s > 0")


@dataclass(frozen=True)
class GapTooLong:
    """A gap longer than its method allows: left NaN and reported (a warning, counted in QC)."""

    marker: str
    start_s: float
    duration_s: float
    max_s: float

    def __str__(self) -> str:
        return (f"marker {self.marker}: gap at {self.start_s:.3f} s lasts {self.duration_s:.3f} s, "
                f"longer than {self.max_s:.3f} s: left NaN")


@dataclass(frozen=True)
class Gap:
    """One gap of one marker: frames ``start:stop`` (stop exclusive) and what was done with it."""

    marker: str
    start: int
    stop: int
    method: str  # linear | pchip | rigid | pair | too_long | edge | no_partners

    @property
    def n_frames(self) -> int:
        return self.stop - self.start


@dataclass
class CleanResult:
    """What :func:`clean_tracks` returns (arrays are new; the input is not modified)."""

    positions: FloatArray  # (N, M, 3) [m], filled and filtered
    fill: NDArray[np.int8]  # (N, M) fill codes
    spikes: NDArray[np.bool_]  # (N, M) samples removed as spikes
    gaps: list[Gap] = field(default_factory=list)
    too_long: list[GapTooLong] = field(default_factory=list)


# --------------------------------------------------------------------------------------------------
# runs and gaps


def true_runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Contiguous runs of True in a 1-D mask, as ``(start, stop)`` with stop exclusive."""
    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def missing(positions: FloatArray) -> NDArray[np.bool_]:
    """(N, M) True where a marker is not usable at a frame (any coordinate non-finite)."""
    return ~np.isfinite(positions).all(axis=-1)


# --------------------------------------------------------------------------------------------------
# spikes


def _jump_blocks(t: FloatArray, p: FloatArray, vmax: float, max_block_s: float, dt: float) -> NDArray[np.bool_]:
    """Samples a jump faster than ``vmax`` leads to, up to the jump back (or the gap) that follows.

    A block starts where the marker jumps away (faster than ``vmax``) and ends at the next jump, within
    ``max_block_s``, that lands nearest to where it was before; or, with no jump back, where the marker is
    lost (a gap in the samples) within ``max_block_s``: a ghost just before an occlusion. Run on the
    reversed samples too, which catches a ghost just after an occlusion. A lone jump with the marker
    seen on both sides (a real discontinuity, or a bad first sample) marks nothing: there is no telling
    which side is wrong.

    Args:
        t: (K,) times of the measured samples [s]; p: (K, 3) their positions [m]; dt: sample period [s].
    Returns:
        (K,) True for the samples of each such block.
    """
    out = np.zeros(t.size, dtype=bool)
    for order in (slice(None), slice(None, None, -1)):
        tt, pp = np.abs(t[order]), p[order]
        steps = np.abs(np.diff(tt))
        speed = np.linalg.norm(np.diff(pp, axis=0), axis=1) / steps
        jumps = np.flatnonzero(speed > vmax) + 1  # sample index entered by each jump
        lost = np.flatnonzero(steps > 1.5 * dt)  # the marker is lost after these samples
        mark = np.zeros(t.size, dtype=bool)
        i = 0
        while i < jumps.size:
            a = jumps[i]
            closing = [k for k in range(i + 1, jumps.size) if abs(tt[jumps[k]] - tt[a]) <= max_block_s + 1e-12]
            if closing:
                back = min(closing, key=lambda k: float(np.linalg.norm(pp[jumps[k]] - pp[a - 1])))
                mark[a:jumps[back]] = True
                i = back + 1
                continue
            gone = lost[lost >= a]
            if gone.size and abs(tt[gone[0]] - tt[a]) <= max_block_s + 1e-12:
                mark[a:gone[0] + 1] = True
            i += 1
        out |= mark[order]
    return out


def detect_spikes(
    positions: FloatArray,
    rate_hz: float,
    /,
    *,
    max_speed_mps: float,
    max_accel_mps2: float,
    accel_window_s: float,
    max_block_s: float = 0.1,
    max_passes: int = 3,
) -> NDArray[np.bool_]:
    """Samples a body cannot reach: (N, M) True where a measured sample is a spike.

    Speed test: a jump away from the track faster than ``max_speed_mps`` followed, within
    ``max_block_s``, by a jump back makes the samples in between a spike (a ghost or swapped marker).
    Acceleration test: the second difference at step ``k = round(accel_window_s * rate_hz)`` frames,
    ``|p[i-k] - 2 p[i] + p[i+k]| / (k dt)^2``, above ``max_accel_mps2`` at its local maximum; repeated
    up to ``max_passes`` times. A threshold of 0 switches its test off.

    Args:
        positions: (N, M, 3) marker positions [m], NaN = not seen.
        rate_hz: sample rate [Hz].
    """
    n, n_markers, _ = positions.shape
    spikes = np.zeros((n, n_markers), dtype=bool)
    dt = 1.0 / rate_hz
    seen = ~missing(positions)
    for j in range(n_markers):
        idx = np.flatnonzero(seen[:, j])
        if idx.size < 3:
            continue
        p = positions[idx, j, :]
        if max_speed_mps > 0:
            spikes[idx[_jump_blocks(idx * dt, p, max_speed_mps, max_block_s, dt)], j] = True
        if max_accel_mps2 > 0:
            k = max(1, round(accel_window_s * rate_hz))
            for _ in range(max_passes):
                x = np.where(spikes[:, j, None] | ~seen[:, j, None], np.nan, positions[:, j, :])
                acc = np.full(n, np.nan)
                if n <= 2 * k:
                    break
                acc[k:-k] = np.linalg.norm(x[:-2 * k] - 2 * x[k:-k] + x[2 * k:], axis=1) / (k * dt) ** 2
                over = np.nan_to_num(acc, nan=0.0)
                if not np.any(over > max_accel_mps2):
                    break
                # a single bad sample raises the second difference at i (2d) and at i +- k (d): keep the peak
                padded = np.pad(over, k)
                window_max = np.lib.stride_tricks.sliding_window_view(padded, 2 * k + 1).max(axis=1)
                # only where both neighbours' second differences exist: at a gap's edge a bad sample
                # raises its good neighbour's value, and the peak would point at the wrong sample
                both = np.zeros(n, dtype=bool)
                both[k:-k] = np.isfinite(acc[:-2 * k]) & np.isfinite(acc[2 * k:])
                new = (over > max_accel_mps2) & (over >= window_max) & both
                if not new.any():
                    break
                spikes[new, j] = True
    return spikes


# --------------------------------------------------------------------------------------------------
# gap fillers: each returns the (stop - start, 3) positions for frames start:stop of one marker


def fill_linear(traj: FloatArray, start: int, stop: int, /) -> FloatArray:
    """The paper's Lagrange linear interpolation between the samples either side of the gap.

    Args:
        traj: (N, 3) one marker's positions [m]; ``traj[start - 1]`` and ``traj[stop]`` finite.
        start, stop: the gap's frames ``start:stop``.
    Returns:
        (stop - start, 3) positions [m].
    """
    a, b = traj[start - 1], traj[stop]
    w = (np.arange(start, stop) - (start - 1)) / (stop - (start - 1))
    return a[None, :] + w[:, None] * (b - a)[None, :]


def _side_knots(valid: NDArray[np.bool_], start: int, stop: int, step: int, count: int) -> NDArray[np.intp]:
    """Up to ``count`` measured frames each side of a gap, about ``step`` frames apart, edges included."""
    n = valid.size
    before: list[int] = []
    i = start - 1
    while i >= 0 and len(before) < count and valid[i]:
        before.append(i)
        i -= step
    after: list[int] = []
    i = stop
    while i < n and len(after) < count and valid[i]:
        after.append(i)
        i += step
    return np.array(before[::-1] + after, dtype=np.intp)


def fill_cubic(
    traj: FloatArray, start: int, stop: int, /, *, kind: str = "spline", knot_step: int = 1, knots: int = 3,
    valid: NDArray[np.bool_] | None = None,
) -> FloatArray:
    """Cubic interpolation through a few measured samples either side of the gap (fill code 2).

    ``kind = "spline"``: not-a-knot cubic spline; ``"pchip"``: shape-preserving PCHIP, which never
    overshoots its knots and so flattens a peak that falls inside the gap (the spline errs about 40 % less
    on real walking data, see bench/bench_gapfill.py). Knots are taken ``knot_step`` frames apart (the
    samples next to the gap included), so the end slopes come from a stretch long enough that a
    millimetre of noise at a high rate does not tilt them.

    Args:
        traj: (N, 3) one marker's positions [m]; ``traj[start - 1]`` and ``traj[stop]`` finite.
        valid: (N,) frames that may serve as knots (default: finite frames of ``traj``).
    Returns:
        (stop - start, 3) positions [m].
    """
    ok = np.isfinite(traj).all(axis=1) if valid is None else valid
    frames = _side_knots(ok, start, stop, max(1, knot_step), knots)
    x = frames.astype(float)
    if kind == "pchip" or frames.size < 4:  # a not-a-knot spline needs 4 knots
        interp: Any = PchipInterpolator(x, traj[frames], axis=0)
    elif kind == "spline":
        interp = CubicSpline(x, traj[frames], axis=0, bc_type="not-a-knot")
    else:
        raise ValueError(f"unknown cubic kind {kind!r} (spline or pchip)")
    return np.asarray(interp(np.arange(start, stop, dtype=float)), dtype=np.float64)


def fill_pchip(
    traj: FloatArray, start: int, stop: int, /, *, knot_step: int = 1, knots: int = 3,
    valid: NDArray[np.bool_] | None = None,
) -> FloatArray:
    """PCHIP fill of one gap: :func:`fill_cubic` with ``kind="pchip"``."""
    return fill_cubic(traj, start, stop, kind="pchip", knot_step=knot_step, knots=knots, valid=valid)


def kabsch(source: FloatArray, target: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Best rigid transforms (no scaling, no reflection) taking point sets ``source`` onto ``target``.

    Batched least squares (Kabsch/SVD): ``target ~ source @ R^T + t``.

    Args:
        source, target: (..., K, 3) corresponding points [m], K >= 3 not on a line.
    Returns:
        R (..., 3, 3) rotations, t (..., 3) translations [m].
    """
    cs, ct = source.mean(axis=-2), target.mean(axis=-2)
    h = np.einsum("...ki,...kj->...ij", source - cs[..., None, :], target - ct[..., None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("...ji,...kj->...ik", vt, u)))  # det(V U^T)
    d = np.where(d == 0, 1.0, d)
    diag = np.ones(h.shape[:-2] + (3,))
    diag[..., 2] = d
    r = np.einsum("...ji,...j,...kj->...ik", vt, diag, u)  # V diag(1,1,d) U^T
    t = ct - np.einsum("...ij,...j->...i", r, cs)
    return r, t


def rigid_partners_ok(partners: FloatArray, min_spread_m: float) -> bool:
    """True when (K, 3) partner positions span a plane (second singular value of the spread >= min)."""
    if partners.shape[0] < 3 or not np.isfinite(partners).all():
        return False
    s = np.linalg.svd(partners - partners.mean(axis=0), compute_uv=False)
    return bool(s[1] >= min_spread_m)


def fill_rigid(
    traj: FloatArray,
    partners: FloatArray,
    start: int,
    stop: int,
    /,
    *,
    window: int,
    valid: NDArray[np.bool_] | None = None,
) -> FloatArray | None:
    """A marker rebuilt from its segment partners, which move with it as one rigid body.

    For every gap frame f and every reference frame r near the gap (up to ``window`` frames each side,
    where the marker and all partners are measured), the Kabsch transform taking the partners at r onto
    the partners at f carries the marker's position at r to a prediction at f. Predictions are averaged
    per side, and the two sides are blended linearly in time (weight 1 next to each side), so the filled
    stretch joins the measured samples at both ends and skin motion does not leave a step.

    Args:
        traj: (N, 3) the marker's positions [m].
        partners: (N, K, 3) positions of K >= 3 partners [m], finite over ``start:stop``.
        start, stop: the gap's frames.
        window: reference frames sought each side [frames].
        valid: (N,) frames where the marker itself may be used as reference (default: finite).
    Returns:
        (stop - start, 3) positions [m], or None when no side has a usable reference frame.
    """
    n = traj.shape[0]
    ok_m = np.isfinite(traj).all(axis=1) if valid is None else valid
    ok = ok_m & np.isfinite(partners).all(axis=(1, 2))
    # predict over the gap and the edge samples next to it (where marker and partners are seen): the
    # prediction's misfit there is spread over the gap
    has_before = start - 1 >= 0 and bool(ok[start - 1])
    has_after = stop < n and bool(ok[stop])
    frames = np.arange(start - int(has_before), stop + int(has_after))
    target = partners[frames]  # (G', K, 3)
    sides: list[FloatArray | None] = []
    for lo, hi in ((max(0, start - window), start), (stop, min(n, stop + window))):
        refs = np.arange(lo, hi)[ok[lo:hi]]
        if refs.size == 0:
            sides.append(None)
            continue
        src = partners[refs]  # (R, K, 3)
        r, t = kabsch(src[None, :, :, :], target[:, None, :, :])  # (G', R, 3, 3), (G', R, 3)
        pred = np.einsum("grij,rj->gri", r, traj[refs]) + t
        sides.append(pred.mean(axis=1))
    before, after = sides
    if before is None and after is None:
        return None
    if before is None or after is None:
        pred_all = before if before is not None else after
    else:
        w_before = np.clip((stop - frames) / (stop - start + 1), 0.0, 1.0)
        pred_all = w_before[:, None] * before + (1.0 - w_before[:, None]) * after
    assert pred_all is not None
    # skin slides over the segment: remove the prediction's misfit at the measured edge samples,
    # linearly across the gap, so the fill joins the measurements at both ends
    misfit_before = traj[start - 1] - pred_all[0] if has_before else np.zeros(3)
    misfit_after = traj[stop] - pred_all[-1] if has_after else np.zeros(3)
    w_edge = (np.arange(start, stop) - (start - 1)) / (stop - start + 1)
    core = pred_all[int(has_before):int(has_before) + (stop - start)]
    return core + (1.0 - w_edge)[:, None] * misfit_before + w_edge[:, None] * misfit_after


def fill_pair(
    traj: FloatArray, partners: FloatArray, start: int, stop: int, /, *, min_spread_m: float = 0.01,
) -> FloatArray | None:
    """A marker rebuilt from two partners of its segment: the segment's roll about their axis interpolated.

    Two points fix a segment's position and all of its rotation except the roll about the line through
    them. The frame (origin partner 0, x along the partners, y towards the world axis least aligned
    with them, z = x cross y) follows the segment; the marker's coordinates in it, known at the samples
    either side of the gap, are interpolated linearly across it. Exact when the segment does not roll
    about that axis (a foot's heel-toe line, a thigh's two markers); exact at both ends.

    Args:
        traj: (N, 3) the marker's positions [m]; partners: (N, 2, 3) [m], finite over ``start - 1:stop + 1``.
        min_spread_m: partners closer together than this give None.
    Returns:
        (stop - start, 3) positions [m], or None when the edge samples are missing or the partners coincide.
    """
    n = traj.shape[0]
    if start < 1 or stop >= n:
        return None
    edges = [start - 1, stop]
    if not (np.isfinite(traj[edges]).all() and np.isfinite(partners[start - 1:stop + 1]).all()):
        return None
    p0, p1 = partners[start - 1:stop + 1, 0], partners[start - 1:stop + 1, 1]
    axis = p1 - p0
    length = np.linalg.norm(axis, axis=1)
    if length.min() < max(min_spread_m, 1e-9):
        return None
    e1 = axis / length[:, None]
    ref = np.eye(3)[int(np.argmin(np.abs(e1[[0, -1]].mean(axis=0))))]
    e2 = ref[None, :] - np.sum(e1 * ref, axis=1, keepdims=True) * e1
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    rot = np.stack([e1, e2, np.cross(e1, e2)], axis=-1)  # (G + 2, 3, 3), columns = frame axes
    local_before = rot[0].T @ (traj[start - 1] - p0[0])
    local_after = rot[-1].T @ (traj[stop] - p0[-1])
    w = ((np.arange(start, stop) - (start - 1)) / (stop - start + 1))[:, None]
    local = (1.0 - w) * local_before + w * local_after
    return np.einsum("gij,gj->gi", rot[1:-1], local) + p0[1:-1]


# --------------------------------------------------------------------------------------------------
# segments


_SEGMENT_RULES: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"^(asis|psis)_[lr]$|^sacrum$"), "pelvis"),
    (re.compile(r"^(hip|thigh|knee_lat|knee_med)_([lr])$"), r"thigh_\2"),
    (re.compile(r"^(shank|ankle_lat|ankle_med)_([lr])$"), r"shank_\2"),
    (re.compile(r"^(heel|toe|meta5)_([lr])$"), r"foot_\2"),
)


def segments_from_names(markers: Sequence[str]) -> dict[str, list[str]]:
    """Segments implied by the canonical marker names (the fallback when no marker set assigns them).

    ``asis/psis/sacrum`` -> pelvis; ``hip, thigh, knee_lat, knee_med`` -> thigh_<side>;
    ``shank, ankle_lat, ankle_med`` -> shank_<side>; ``heel, toe, meta5`` -> foot_<side>.
    """
    out: dict[str, list[str]] = {}
    for m in markers:
        for pattern, seg in _SEGMENT_RULES:
            if pattern.match(m):
                out.setdefault(pattern.sub(seg, m), []).append(m)
                break
    return out


def partners_of(segments: Mapping[str, Sequence[str]], markers: Sequence[str]) -> dict[str, list[str]]:
    """For each marker, the other markers of its segment(s) present in ``markers`` (sorted by column)."""
    order = {m: i for i, m in enumerate(markers)}
    out: dict[str, set[str]] = {m: set() for m in markers}
    for members in segments.values():
        present = [m for m in members if m in order]
        for m in present:
            out[m].update(x for x in present if x != m)
    return {m: sorted(v, key=order.__getitem__) for m, v in out.items()}


# --------------------------------------------------------------------------------------------------
# filling a whole trial


def fill_gaps(
    positions: FloatArray,
    rate_hz: float,
    markers: Sequence[str],
    segments: Mapping[str, Sequence[str]],
    cfg: CleanConfig,
    /,
    *,
    method: str | None = None,
) -> tuple[FloatArray, NDArray[np.int8], list[Gap], list[GapTooLong]]:
    """Fill every interior gap of every marker with the method the policy picks for it.

    Rigid fills use measured partner samples only, never other fills, so the result does not depend on
    the order markers are processed in.

    Args:
        positions: (N, M, 3) [m], NaN = gap.
        markers: the M marker names; segments: segment -> member markers.
        method: overrides ``cfg.method`` (the benchmark calls each method in turn).
    Returns:
        filled (N, M, 3) [m], fill codes (N, M) int8, every gap, the gaps left NaN for being too long.
    """
    method = method or cfg.method
    n, n_markers, _ = positions.shape
    measured = ~missing(positions)
    out = positions.copy()
    fill = np.where(measured, FILL_MEASURED, FILL_NAN).astype(np.int8)
    gaps: list[Gap] = []
    too_long: list[GapTooLong] = []
    col = {m: j for j, m in enumerate(markers)}
    partner_map = partners_of(segments, markers)
    knot_step = max(1, round(cfg.pchip_knot_spacing_s * rate_hz))
    window = max(1, round(cfg.rigid_window_s * rate_hz))
    for j, name in enumerate(markers):
        traj = positions[:, j, :]
        for start, stop in true_runs(~measured[:, j]):
            if start == 0 or stop == n:
                gaps.append(Gap(name, start, stop, "edge"))
                continue
            duration_s = (stop - start) / rate_hz
            chosen: str | None = None
            filled: FloatArray | None = None
            short = method == "auto" and duration_s <= cfg.auto_cubic_max_gap_s + 1e-12
            if method in ("auto", "rigid") and duration_s <= cfg.rigid_max_gap_s + 1e-12 and not short:
                cols = [col[p] for p in partner_map[name]]
                filled = _try_rigid(positions, measured, j, cols, start, stop, window, cfg)
                if filled is not None:
                    chosen = "rigid"
                elif method == "auto" and duration_s > cfg.pair_fill_min_gap_s:
                    through = [c for c in cols if measured[start - 1:stop + 1, c].all()]
                    if len(through) >= 2:
                        filled = fill_pair(traj, positions[:, through[:2], :], start, stop,
                                           min_spread_m=cfg.rigid_min_spread_m)
                        if filled is not None:
                            chosen = "pair"
            if chosen is None and method in ("auto", "linear", "pchip"):
                if duration_s <= cfg.max_gap_s + 1e-12:
                    chosen = "linear" if method == "linear" else "pchip"
                    if chosen == "linear":
                        filled = fill_linear(traj, start, stop)
                    else:
                        filled = fill_cubic(traj, start, stop, kind=cfg.cubic_kind, knot_step=knot_step,
                                            knots=cfg.pchip_knots, valid=measured[:, j])
            if chosen is None or filled is None:
                if method == "rigid" and duration_s <= cfg.rigid_max_gap_s + 1e-12:
                    gaps.append(Gap(name, start, stop, "no_partners"))
                else:
                    limit = cfg.rigid_max_gap_s if method == "rigid" else cfg.max_gap_s
                    too_long.append(GapTooLong(name, start / rate_hz, duration_s, limit))
                    gaps.append(Gap(name, start, stop, "too_long"))
                continue
            out[start:stop, j, :] = filled
            fill[start:stop, j] = _METHOD_CODES[chosen]
            gaps.append(Gap(name, start, stop, chosen))
    return out, fill, gaps, too_long


def _try_rigid(
    positions: FloatArray, measured: NDArray[np.bool_], j: int, partner_cols: Sequence[int],
    start: int, stop: int, window: int, cfg: CleanConfig,
) -> FloatArray | None:
    """The rigid fill of one gap, or None when the segment cannot give one."""
    through = [c for c in partner_cols if measured[start:stop, c].all()]
    if len(through) < cfg.rigid_min_markers:
        return None
    partners = positions[:, through, :]
    # the partners must span a plane (their shape is the same all through the gap: test its first frame)
    if not rigid_partners_ok(partners[start], cfg.rigid_min_spread_m):
        return None
    return fill_rigid(positions[:, j, :], partners, start, stop, window=window, valid=measured[:, j])


# --------------------------------------------------------------------------------------------------
# noise


def _apply_per_run(x: FloatArray, func: Any, min_len: int) -> FloatArray:
    """Apply ``func`` to each contiguous finite run (along axis 0) of every column; NaNs stay NaN."""
    out = x.copy()
    flat = out.reshape(x.shape[0], -1)
    src = x.reshape(x.shape[0], -1)
    for c in range(flat.shape[1]):
        for a, b in true_runs(np.isfinite(src[:, c])):
            if b - a >= min_len:
                flat[a:b, c] = func(src[a:b, c])
    return out


def butterworth(x: FloatArray, rate_hz: float, /, *, cutoff_hz: float, order: int = 2) -> FloatArray:
    """Zero-lag low-pass Butterworth (forward-backward ``sosfiltfilt``), per contiguous finite run.

    Each pass has the given order and -3 dB at ``cutoff_hz``; the two passes give zero phase, twice the
    order and -6 dB at ``cutoff_hz``. Runs are padded by odd reflection over at most one cut-off period;
    runs shorter than 3 samples are left as they are.

    Args:
        x: (N, ...) samples along axis 0, NaN = missing.
        rate_hz: sample rate [Hz]; cutoff_hz must be below rate_hz / 2.
    Returns:
        filtered array of the same shape.
    Raises:
        ValueError: cut-off at or above the Nyquist frequency.
    """
    if not 0 < cutoff_hz < rate_hz / 2:
        raise ValueError(f"cut-off {cutoff_hz} Hz must be between 0 and half the rate ({rate_hz / 2} Hz)")
    sos = _butter_design(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    pad = max(1, round(rate_hz / cutoff_hz))

    def run(v: FloatArray) -> FloatArray:
        return np.asarray(sosfiltfilt(sos, v, padtype="odd", padlen=min(pad, v.size - 1)))

    return _apply_per_run(np.asarray(x, dtype=np.float64), run, 3)


def moving_average(x: FloatArray, rate_hz: float, /, *, window_s: float) -> FloatArray:
    """The paper's moving average (eq. 2): the mean of 2n+1 samples centred on each sample, per run.

    ``n = round(window_s * rate_hz / 2)``. Near a run's ends the window shrinks symmetrically (n = the
    distance to the end) so the average stays centred (no lag); the end samples themselves are kept.

    Args:
        x: (N, ...) samples along axis 0, NaN = missing.
        rate_hz: sample rate [Hz]; window_s: window length [s].
    """
    half = max(0, round(window_s * rate_hz / 2))
    if half == 0:
        return np.asarray(x, dtype=np.float64).copy()

    def run(v: FloatArray) -> FloatArray:
        n = v.size
        c = np.concatenate(([0.0], np.cumsum(v)))
        i = np.arange(n)
        h = np.minimum(half, np.minimum(i, n - 1 - i))
        return (c[i + h + 1] - c[i - h]) / (2 * h + 1)

    return _apply_per_run(np.asarray(x, dtype=np.float64), run, 1)


def filter_description(cfg: CleanConfig, rate_hz: float, /) -> str:
    """What :func:`smooth` applies at this rate (recorded in the QC file and the tracks metadata)."""
    if cfg.filter == "butterworth":
        if cfg.cutoff_hz >= rate_hz / 2:
            return f"none (cut-off {cfg.cutoff_hz} Hz >= Nyquist {rate_hz / 2} Hz)"
        return f"butterworth order {cfg.filter_order} forward-backward (zero lag), cut-off {cfg.cutoff_hz} Hz"
    if cfg.filter == "moving_average":
        n = max(0, round(cfg.moving_average_window_s * rate_hz / 2))
        return f"moving average of {2 * n + 1} samples ({cfg.moving_average_window_s} s)"
    return "none"


def smooth(positions: FloatArray, rate_hz: float, cfg: CleanConfig, /) -> FloatArray:
    """The configured noise filter (Butterworth, moving average or none), per contiguous run."""
    if cfg.filter == "butterworth" and cfg.cutoff_hz < rate_hz / 2:
        return butterworth(positions, rate_hz, cutoff_hz=cfg.cutoff_hz, order=cfg.filter_order)
    if cfg.filter == "moving_average":
        return moving_average(positions, rate_hz, window_s=cfg.moving_average_window_s)
    return positions.copy()


# --------------------------------------------------------------------------------------------------
# the whole stage, and its QC


def clean_tracks(
    positions: FloatArray,
    rate_hz: float,
    markers: Sequence[str],
    segments: Mapping[str, Sequence[str]],
    cfg: CleanConfig,
    /,
) -> CleanResult:
    """Spikes -> gaps, gaps filled, noise filtered: the clean stage on one trial.

    Args:
        positions: (N, M, 3) marker positions [m], NaN = not seen.
        rate_hz: sample rate [Hz]; markers: the M names; segments: segment -> member markers.
    """
    pos = np.where(np.isfinite(positions).all(axis=-1, keepdims=True), positions, np.nan)
    spikes = detect_spikes(pos, rate_hz, max_speed_mps=cfg.spike_max_speed_mps,
                           max_accel_mps2=cfg.spike_max_accel_mps2, accel_window_s=cfg.spike_accel_window_s,
                           max_block_s=cfg.spike_max_duration_s)
    pos[spikes] = np.nan
    filled, fill, gaps, too_long = fill_gaps(pos, rate_hz, markers, segments, cfg)
    smoothed = smooth(filled, rate_hz, cfg)
    return CleanResult(smoothed, fill, spikes, gaps, too_long)


def _pct(count: float, total: float) -> float:
    return round(100.0 * count / total, 4) if total else 0.0


def qc_report(result: CleanResult, rate_hz: float, markers: Sequence[str], /) -> dict[str, Any]:
    """The QC record (docs/contracts.md): per marker and for the trial.

    ``missing_pct`` counts frames without a trusted sample (not seen, or removed as a spike);
    ``missing_pct = sum(filled_pct) + left_nan_pct`` for every marker. ``longest_gap_s`` is the longest
    run of such frames, filled or not.
    """
    n = result.fill.shape[0]
    per: dict[str, Any] = {}
    longest = {m: 0 for m in markers}
    counts: dict[str, dict[str, int]] = {m: {} for m in markers}
    for g in result.gaps:
        longest[g.marker] = max(longest[g.marker], g.n_frames)
        counts[g.marker][g.method] = counts[g.marker].get(g.method, 0) + 1
    for j, m in enumerate(markers):
        f = result.fill[:, j]
        per[m] = {
            "missing_pct": _pct(int((f != FILL_MEASURED).sum()), n),
            "filled_pct": {k: _pct(int((f == code).sum()), n) for k, code in FILL_CODES.items()},
            "left_nan_pct": _pct(int((f == FILL_NAN).sum()), n),
            "longest_gap_s": round(longest[m] / rate_hz, 6),
            "spikes_removed": int(result.spikes[:, j].sum()),
            "n_gaps": sum(counts[m].values()),
            "gaps": dict(sorted(counts[m].items())),
        }
    total = result.fill.size
    gap_methods: dict[str, int] = {}
    for g in result.gaps:
        gap_methods[g.method] = gap_methods.get(g.method, 0) + 1
    totals = {
        "missing_pct": _pct(int((result.fill != FILL_MEASURED).sum()), total),
        "filled_pct": {k: _pct(int((result.fill == code).sum()), total) for k, code in FILL_CODES.items()},
        "left_nan_pct": _pct(int((result.fill == FILL_NAN).sum()), total),
        "longest_gap_s": round(max(longest.values(), default=0) / rate_hz, 6),
        "spikes_removed": int(result.spikes.sum()),
        "n_gaps": len(result.gaps),
        "gaps": dict(sorted(gap_methods.items())),
        "gaps_too_long": len(result.too_long),
    }
    return {
        "n_frames": n,
        "rate_hz": rate_hz,
        "markers": per,
        "totals": totals,
        "gaps_too_long": [dataclasses.asdict(g) for g in result.too_long],
    }


def gap_summary(result: CleanResult) -> dict[str, int]:
    """Gaps per method (what the tracks metadata ``clean`` records)."""
    out: dict[str, int] = {}
    for g in result.gaps:
        out[g.method] = out.get(g.method, 0) + 1
    return dict(sorted(out.items()))

