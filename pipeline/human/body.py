"""Markers as arrays, rigid segment frames from markers, and the person's body geometry.

Shapes: ``(N, 3)`` a point per frame [m]; ``(N, 3, 3)`` a rotation per frame whose *columns* are the
segment's x, y, z axes in the world frame. NaN marks a frame where a point (or a frame) is unknown.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

Array = np.ndarray

# Winter (2009), Biomechanics and Motor Control of Human Movement, fig. 4.1: the hip joint (greater
# trochanter) sits at 0.530 of the body height above the floor.
HIP_HEIGHT_RATIO = 0.530


def marker_names(df: pd.DataFrame) -> list[str]:
    """Marker names present in a wide tracks frame (those with ``_x``, ``_y`` and ``_z`` columns)."""
    cols = set(df.columns)
    return [c[:-2] for c in df.columns if c.endswith("_x") and f"{c[:-2]}_y" in cols and f"{c[:-2]}_z" in cols]


def markers_from_frame(df: pd.DataFrame) -> dict[str, Array]:
    """Every marker of a wide tracks frame as an ``(N, 3)`` float array [m]; markers never seen are left out."""
    out: dict[str, Array] = {}
    for name in marker_names(df):
        arr = df[[f"{name}_x", f"{name}_y", f"{name}_z"]].to_numpy(dtype=float)
        if np.isfinite(arr).all(axis=1).any():
            out[name] = arr
    return out


def unit(v: Array) -> Array:
    """Vectors ``(..., 3)`` scaled to unit length (zero vectors give NaN)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.where(n > 0, n, np.nan)


def frame_from_axes(x_hint: Array, z_hint: Array, *, primary: str = "z") -> Array:
    """Right-handed orthonormal frames ``(N, 3, 3)`` (columns x, y, z) from an x and a z direction.

    ``primary`` keeps that axis exactly and makes the other orthogonal to it.
    """
    if primary == "z":
        z = unit(z_hint)
        y = unit(np.cross(z, x_hint))
        x = np.cross(y, z)
    else:
        x = unit(x_hint)
        y = unit(np.cross(z_hint, x))
        z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def frame_from_y(y_hint: Array, z_hint: Array) -> Array:
    """Frames ``(N, 3, 3)`` whose z is ``z_hint`` exactly and whose y is ``y_hint`` made orthogonal to it."""
    z = unit(z_hint)
    x = unit(np.cross(y_hint, z))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def rigid_frames(points: Sequence[Array]) -> tuple[Array, Array]:
    """A technical frame per sample for a rigid cluster of >= 3 points (markers or fixed joint centres).

    The cluster's shape is taken as the median of its coordinates in a Gram-Schmidt frame of the first
    three points; each sample's frame is then the least-squares (Kabsch) fit of that shape, so noise on one
    marker tilts the frame less than in a three-point construction.

    Args:
        points: K arrays ``(N, 3)`` [m], K >= 3, not all collinear.
    Returns:
        ``(R, o)``: rotations ``(N, 3, 3)`` and origins ``(N, 3)`` [m]; NaN where any point is NaN.
    """
    if len(points) < 3:
        raise ValueError("a rigid frame needs at least 3 points")
    p = np.stack(points, axis=1)  # (N, K, 3)
    ok = np.isfinite(p).all(axis=(1, 2))
    n = p.shape[0]
    rot = np.full((n, 3, 3), np.nan)
    org = np.full((n, 3), np.nan)
    if not ok.any():
        return rot, org
    q = p[ok]
    # Gram-Schmidt frame of the first three points: only to get the cluster's shape
    r0 = frame_from_axes(q[:, 1] - q[:, 0], np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), primary="x")
    local = np.einsum("nji,nkj->nki", r0, q - q[:, :1])
    template = np.median(local, axis=0)
    template = template - template.mean(axis=0)
    centroid = q.mean(axis=1)
    h = np.einsum("ki,nkj->nij", template, q - centroid[:, None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))
    dmat = np.zeros((q.shape[0], 3, 3))
    dmat[:, 0, 0] = 1.0
    dmat[:, 1, 1] = 1.0
    dmat[:, 2, 2] = d
    r = np.einsum("nji,njk,nlk->nil", vt, dmat, u)
    rot[ok] = r
    org[ok] = centroid
    return rot, org


def to_local(rot: Array, org: Array, p: Array) -> Array:
    """World points ``(N, 3)`` expressed in the frames ``(rot, org)`` (``R^T (p - o)``)."""
    return np.einsum("nji,nj->ni", rot, p - org)


def to_world(rot: Array, org: Array, local: Array) -> Array:
    """Local points ``(3,)`` or ``(N, 3)`` in frames ``(rot, org)`` back to the world (``R c + o``)."""
    local = np.broadcast_to(local, org.shape)
    return np.einsum("nij,nj->ni", rot, local) + org


def pelvis_points(markers: Mapping[str, Array]) -> dict[str, Array]:
    """The pelvis markers present: ``asis_l asis_r`` and a posterior point (``psis`` mid-point or ``sacrum``)."""
    out: dict[str, Array] = {}
    for name in ("asis_l", "asis_r"):
        if name in markers:
            out[name] = markers[name]
    if "psis_l" in markers and "psis_r" in markers:
        out["posterior"] = 0.5 * (markers["psis_l"] + markers["psis_r"])
    elif "sacrum" in markers:
        out["posterior"] = markers["sacrum"]
    return out


def pelvis_marker_frame(markers: Mapping[str, Array]) -> tuple[Array, Array]:
    """The pelvis frame of its markers: origin mid-ASIS, y from right to left ASIS, x forward, z up [m].

    Raises:
        KeyError: when the ASIS pair or a posterior marker (PSIS pair or sacrum) is missing.
    """
    pts = pelvis_points(markers)
    missing = [k for k in ("asis_l", "asis_r", "posterior") if k not in pts]
    if missing:
        raise KeyError(", ".join(missing))
    mid = 0.5 * (pts["asis_l"] + pts["asis_r"])
    y = pts["asis_l"] - pts["asis_r"]
    x = mid - pts["posterior"]
    return frame_from_y(y, np.cross(x, y)), mid


def nan_median(a: Array, axis: int | None = 0) -> Array | float:
    """Median ignoring NaN, NaN (no warning) when nothing is finite."""
    a = np.asarray(a, dtype=float)
    if not np.isfinite(a).any():
        if axis is None or a.ndim == 1:
            return float("nan")
        shape = list(a.shape)
        del shape[axis]
        return np.full(shape, np.nan)
    return np.nanmedian(a, axis=axis)


def body_geometry(
    centres: Mapping[str, Array],
    *,
    stance: Array | None = None,
    floor_z_m: float = 0.0,
) -> dict[str, float]:
    """The person's leg geometry from joint-centre trajectories (medians over the trial) [m].

    Args:
        centres: ``hip_l knee_l ankle_l hip_r knee_r ankle_r`` -> ``(N, 3)`` [m].
        stance: ``(N,)`` bool, frames where both feet are on the ground (double support or standing); the
            ankle height and ankle spacing are measured there (all frames when None).
        floor_z_m: floor height in the world frame [m].
    Returns:
        ``thigh_length_m``, ``shank_length_m``, ``ankle_height_m``, ``leg_length_m`` (their sum, as the
        paper's robot leg a3 + a4 + a6), ``hip_spacing_m``, ``ankle_spacing_m`` (lateral distance between
        the ankle centres), ``height_m`` (leg length / 0.530, Winter's hip height ratio).
    """
    thigh = [nan_median(np.linalg.norm(centres[f"hip_{s}"] - centres[f"knee_{s}"], axis=1)) for s in "lr"]
    shank = [nan_median(np.linalg.norm(centres[f"knee_{s}"] - centres[f"ankle_{s}"], axis=1)) for s in "lr"]
    sel = np.ones(len(centres["hip_l"]), bool) if stance is None or not np.any(stance) else np.asarray(stance)
    ankle_h = [nan_median(centres[f"ankle_{s}"][sel, 2] - floor_z_m) for s in "lr"]
    hip_vec = centres["hip_l"] - centres["hip_r"]
    hip_spacing = nan_median(np.linalg.norm(hip_vec, axis=1))
    # lateral = along the hip axis: robust to the feet being one step apart in double support
    lat = unit(hip_vec)[sel]
    ank_vec = (centres["ankle_l"] - centres["ankle_r"])[sel]
    ankle_spacing = nan_median(np.abs(np.einsum("ni,ni->n", ank_vec, lat)))
    thigh_m, shank_m, ankle_m = float(np.nanmean(thigh)), float(np.nanmean(shank)), float(np.nanmean(ankle_h))
    leg = thigh_m + shank_m + ankle_m
    return {
        "thigh_length_m": thigh_m,
        "shank_length_m": shank_m,
        "ankle_height_m": ankle_m,
        "leg_length_m": leg,
        "hip_spacing_m": float(hip_spacing),
        "ankle_spacing_m": float(ankle_spacing),
        "height_m": leg / HIP_HEIGHT_RATIO,
    }
