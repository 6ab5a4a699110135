"""TRC (OpenSim / Motion Analysis track row column) captures.

Layout: line 1 ``PathFileType``; line 2 header keys (``DataRate CameraRate NumFrames NumMarkers Units
...``); line 3 their values (tab separated, often space-padded or with doubled tabs: split on blanks);
line 4 ``Frame#  Time  <marker>  <tab><tab><marker> ...``; line 5 ``X1 Y1 Z1 ...``; then (after an optional
blank line) one tab-separated row per frame. Blank cells (and ``NaN``) are missing samples. A NumFrames
that disagrees with the rows is a warning (the rows are trusted); fields past the named markers
(Motion Analysis writes its unnamed trajectories there, counted in NumMarkers) are ignored with a warning.
A non-zero start time is shifted to 0. Units ``mm``, ``cm`` or ``m``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.ingest import UNIT_TO_M, RawCapture
from pipeline.io.phasespace import _check_frames, _times, read_text


def _cells_to_float(path: Path, rows: list[list[str]], line_nos: list[int], names: list[str]) -> np.ndarray:
    flat = [c.strip() or "nan" for r in rows for c in r]
    try:
        return np.array(flat, dtype=float).reshape(len(rows), -1)
    except ValueError:
        pass
    for r, (row, ln) in enumerate(zip(rows, line_nos, strict=True)):
        for j, cell in enumerate(row):
            s = cell.strip()
            if not s:
                continue
            try:
                float(s)
            except ValueError:
                raise InputError(path, f"column {names[j]!r}: {s!r} is not a number", line=ln) from None
    raise InputError(path, "cannot parse the data rows")  # pragma: no cover - the loop finds the cell


def read_trc(path: str | Path) -> RawCapture:
    """Read a TRC file into a RawCapture (source units and axes).

    Raises:
        InputError: malformed header, truncated or non-numeric rows, frames or times out of order.
    """
    p = Path(path)
    text = read_text(p)
    lines = text.splitlines()
    if not lines[0].startswith("PathFileType"):
        raise InputError(p, f"not a TRC file: line 1 should start with 'PathFileType', found {lines[0][:40]!r}", line=1)
    if len(lines) < 5:
        raise InputError(p, "TRC header is incomplete (needs 5 lines: PathFileType, keys, values, names, "
                         f"X1 Y1 Z1; the file ends after line {len(lines)})", line=len(lines) + 1)
    keys = lines[1].split()
    values = lines[2].split()
    warn: list[str] = []
    if len(values) != len(keys):
        warn.append(f"header has {len(keys)} keys but {len(values)} values: paired in order")
    hdr = dict(zip(keys, values, strict=False))
    try:
        rate = float(hdr.get("DataRate", "nan"))
    except ValueError:
        raise InputError(p, f"DataRate {hdr.get('DataRate')!r} is not a number", line=3) from None
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(p, "DataRate is missing or not positive", line=3)
    units = hdr.get("Units", "").strip().lower()
    if units not in UNIT_TO_M:
        raise InputError(p, f"Units {hdr.get('Units')!r} is not mm, cm or m", line=3)
    head4 = lines[3].split("\t")
    if len(head4) < 2 or head4[0].strip() != "Frame#":
        raise InputError(p, "line 4 should start with 'Frame#<tab>Time'", line=4)
    names = [c.strip() for c in head4[2:] if c.strip()]
    if not names:
        raise InputError(p, "no marker names on line 4", line=4)
    n_fields = 2 + 3 * len(names)
    cols = ["Frame#", "Time"] + [f"{n}_{a}" for n in names for a in "XYZ"]

    rows: list[list[str]] = []
    line_nos: list[int] = []
    n_extra_rows = 0
    for k in range(5, len(lines)):
        ln = lines[k]
        if not ln.strip():
            continue
        f = ln.split("\t")
        if len(f) < n_fields:
            raise InputError(p, f"expected {n_fields} tab-separated fields (Frame#, Time, {len(names)} markers x 3), "
                             f"found {len(f)} (truncated row?)", line=k + 1)
        if any(c.strip() for c in f[n_fields:]):
            n_extra_rows += 1
        rows.append(f[:n_fields])
        line_nos.append(k + 1)
    if not rows:
        raise InputError(p, "no data rows (header only)", line=len(lines))
    data = _cells_to_float(p, rows, line_nos, cols)
    ln_arr = np.asarray(line_nos)
    frames = data[:, 0]
    _check_frames(p, frames, ln_arr)
    t = _times(p, data[:, 1], frames, ln_arr, unix=False)
    t0 = float(data[0, 1])
    if n_extra_rows:
        warn.append(f"{n_extra_rows} rows carry values past the {len(names)} named markers "
                    f"(NumMarkers = {hdr.get('NumMarkers', '?')}): unnamed trajectories ignored")
    nm = hdr.get("NumMarkers")
    if nm is not None and nm.isdigit() and int(nm) != len(names) and not n_extra_rows:
        warn.append(f"NumMarkers says {nm} but line 4 names {len(names)} markers: using the names")
    nfr = hdr.get("NumFrames")
    if nfr is not None and nfr.isdigit() and int(nfr) != len(rows):
        warn.append(f"NumFrames says {nfr} but the file has {len(rows)} rows: using the rows")
    pos = data[:, 2:].reshape(len(rows), len(names), 3)
    bad = ~np.all(np.isfinite(pos), axis=-1) | np.all(pos == 0.0, axis=-1)
    pos[bad] = np.nan
    return RawCapture(
        path=str(p), source_format="trc", labels=tuple(names), label_kind="name", positions=pos,
        time_s=t, frames=frames.astype(np.int64), nominal_rate_hz=rate, units=units, up_axis=None,
        warnings=warn, source_start_s=t0,
    )
