"""C3D captures: ezc3d for normal files, the pure-Python ``c3d`` package for files without parameters.

- Labels from POINT:LABELS (+ LABELS2, LABELS3, ... past 255 points), rate from POINT:RATE, units from
  POINT:UNITS. A sample is invalid when its residual is negative, a coordinate is NaN/Inf, or it is
  exactly ``0 0 0``.
- Model outputs are dropped: every label listed in POINT:ANGLES, FORCES, MOMENTS, POWERS (and SCALARS,
  REACTIONS and any other group named in POINT:TYPE_GROUPS).
- Duplicated labels are made unique (``LASI``, ``LASI_2``) with a warning.
- A file without a parameter section (PhaseSpace's own sample: ezc3d finds 0 points) is read with ``c3d``
  as numbered markers ``point_01``.., rate from the header, units assumed mm (C3D's usual unit).
"""

from __future__ import annotations

import struct
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.ingest import RawCapture

MODEL_OUTPUT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


def _check_header(path: Path) -> dict[str, int]:
    """The few header words we need; raises InputError for files that are not C3D at all."""
    try:
        head = path.read_bytes()[:512]
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    if not head:
        raise InputError(path, "file is empty")
    if len(head) < 512 or head[1] != 0x50:
        raise InputError(path, "not a C3D file (byte 2 of the header is not 0x50)")
    # processor type sits in the parameter block; the header words we need are little-endian on
    # Intel files and big-endian on others: try both, keep the sane reading
    for fmt in ("<", ">"):
        n_points, n_analog, first, last = struct.unpack(fmt + "HHHH", head[2:10])
        if last >= first and n_points < 65535:
            return {"param_block": head[0], "n_points": n_points, "first": first, "last": last}
    return {"param_block": head[0], "n_points": 0, "first": 0, "last": 0}


def _param(params: dict[str, Any], group: str, name: str) -> Any:
    g = params.get(group, {})
    v = g.get(name)
    return None if v is None else v.get("value")


def _strings(v: Any) -> list[str]:
    if v is None:
        return []
    return [str(s).strip() for s in list(v)]


def read_c3d(path: str | Path) -> RawCapture:
    """Read a C3D file into a RawCapture (source units and axes).

    Raises:
        InputError: not a C3D file, unreadable, or no point data.
    """
    p = Path(path)
    header = _check_header(p)
    try:
        import ezc3d

        c = ezc3d.c3d(str(p), extract_forceplat_data=False)
    except Exception as exc:  # noqa: BLE001 - ezc3d raises plain RuntimeError/IOError on bad files
        if header["n_points"] > 0:
            return _read_without_parameters(p, reason=f"ezc3d failed ({exc})")
        raise InputError(p, f"not a readable C3D file: {exc}") from None
    pts = c["data"]["points"]
    if pts.shape[1] == 0 and header["n_points"] > 0:
        return _read_without_parameters(p, reason="no parameter section")
    if pts.shape[1] == 0 or pts.shape[2] == 0:
        raise InputError(p, "the C3D file holds no 3-D point data")
    params = c["parameters"]
    n_pts = pts.shape[1]
    labels = _strings(_param(params, "POINT", "LABELS"))
    k = 2
    while len(labels) < n_pts and _param(params, "POINT", f"LABELS{k}") is not None:
        labels += _strings(_param(params, "POINT", f"LABELS{k}"))
        k += 1
    warn: list[str] = []
    if len(labels) < n_pts:
        warn.append(f"only {len(labels)} labels for {n_pts} points: the rest are numbered")
        labels += [f"point_{i + 1:02d}" for i in range(len(labels), n_pts)]
    labels = labels[:n_pts]
    labels = [lab if lab else f"point_{i + 1:02d}" for i, lab in enumerate(labels)]

    groups = set(MODEL_OUTPUT_GROUPS) | {g.upper() for g in _strings(_param(params, "POINT", "TYPE_GROUPS"))[::2]}
    model = set()
    for g in groups:
        model |= set(_strings(_param(params, "POINT", g)))
    keep = [i for i, lab in enumerate(labels) if lab not in model]
    if not keep:
        raise InputError(p, "every point is a model output (angles, forces, moments, powers): no markers")

    xyz = np.transpose(pts[:3, keep, :], (2, 1, 0)).astype(float)  # (N, M, 3)
    res = np.transpose(c["data"]["meta_points"]["residuals"][0, keep, :], (1, 0))
    bad = (res < 0) | ~np.all(np.isfinite(xyz), axis=-1) | np.all(xyz == 0.0, axis=-1)
    xyz[bad] = np.nan
    labels = [labels[i] for i in keep]
    seen_labels: dict[str, int] = {}
    unique = []
    for lab in labels:
        if lab in seen_labels:
            seen_labels[lab] += 1
            new = f"{lab}_{seen_labels[lab]}"
            warn.append(f"label {lab!r} is duplicated: the copy is kept as {new!r}")
            unique.append(new)
        else:
            seen_labels[lab] = 1
            unique.append(lab)
    rate = _param(params, "POINT", "RATE")
    rate_hz = float(rate[0]) if rate is not None and len(rate) else float(c["header"]["points"]["frame_rate"])
    if not rate_hz or rate_hz <= 0:
        raise InputError(p, "POINT:RATE is missing or not positive: the frame rate is unknown")
    units_v = _strings(_param(params, "POINT", "UNITS"))
    units = units_v[0].lower() if units_v and units_v[0] else "mm"
    if not units_v or not units_v[0]:
        warn.append("POINT:UNITS is empty: assuming mm")
    n = xyz.shape[0]
    first = int(c["header"]["points"]["first_frame"])
    return RawCapture(
        path=str(p), source_format="c3d", labels=tuple(unique), label_kind="name", positions=xyz,
        time_s=np.arange(n) / rate_hz, frames=np.arange(first, first + n, dtype=np.int64),
        nominal_rate_hz=rate_hz, units=units, up_axis=None, warnings=warn,
    )


def _read_without_parameters(p: Path, *, reason: str) -> RawCapture:
    """A C3D without a usable parameter section: numbered points, header rate, mm assumed."""
    try:
        import c3d as pyc3d

        with warnings.catch_warnings(), open(p, "rb") as fh:
            warnings.simplefilter("ignore")
            reader = pyc3d.Reader(fh)
            rate_hz = float(reader.header.frame_rate)
            first = int(reader.header.first_frame)
            frames = [pts.copy() for _, pts, _ in reader.read_frames()]
    except Exception as exc:  # noqa: BLE001 - the c3d package raises assorted errors on damaged data
        raise InputError(p, f"not a readable C3D file ({reason}; the c3d reader failed too: {exc})") from None
    if not frames:
        raise InputError(p, "the C3D file holds no frames")
    if not rate_hz or rate_hz <= 0:
        raise InputError(p, "the C3D header has no frame rate")
    arr = np.stack(frames).astype(float)  # (N, M, 5): x y z residual camera-mask
    xyz = arr[..., :3]
    bad = (arr[..., 3] < 0) | ~np.all(np.isfinite(xyz), axis=-1) | np.all(xyz == 0.0, axis=-1)
    xyz[bad] = np.nan
    n, m = xyz.shape[:2]
    labels = tuple(f"point_{i + 1:02d}" for i in range(m))
    return RawCapture(
        path=str(p), source_format="c3d", labels=labels, label_kind="name", positions=xyz,
        time_s=np.arange(n) / rate_hz, frames=np.arange(first, first + n, dtype=np.int64),
        nominal_rate_hz=rate_hz, units="mm", up_axis=None,
        warnings=[f"C3D {reason}: read with the c3d package as {m} numbered markers, "
                  f"rate {rate_hz:g} Hz from the header, units assumed mm"],
    )


__all__ = ["MODEL_OUTPUT_GROUPS", "read_c3d"]
