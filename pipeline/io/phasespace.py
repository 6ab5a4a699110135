"""PhaseSpace captures as a lab's own OWL client logs them: wide CSV, long CSV, Berkeley-MHAD text.

The layouts (documented with examples in the README's ingest section):

- **wide** (``phasespace_csv_wide``): one row per frame. Header ``frame``, then ``time_s`` (seconds) or
  ``timestamp`` (Unix time), then per LED id ``<id>_x,<id>_y,<id>_z,<id>_cond`` (``_cond`` optional).
- **long** (``phasespace_csv_long``): one row per LED per frame, header ``frame,time,id,x,y,z,cond``
  (``time`` may be named ``time_s`` or ``timestamp``; ``cond`` optional), rows of a frame together.
- **MHAD** (``phasespace_mhad``): whitespace-separated, no header, per line ``3 x n_leds`` coordinates
  (``x y z`` of LED 0, 1, ...), then the frame index, then a Unix timestamp.

Millimetres, Y up. A sample is *not seen* when ``cond <= 0``, its position is exactly ``0 0 0``, or any
coordinate is NaN/Inf. Lines starting with ``#`` before the header are comments; ``# rate_hz = 480`` there
gives the nominal rate. Files may be gzip-compressed (``.gz``).
"""

from __future__ import annotations

import csv
import gzip
import io
import re
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import InputError
from pipeline.ingest import RawCapture

_WIDE_COL = re.compile(r"^(\d+)_(x|y|z|cond)$", re.IGNORECASE)
_TIME_NAMES = ("time_s", "time", "timestamp")
MAX_INDEX = 2**31 - 1  # largest LED id / frame number read (they become int64 keys and array indices)


def read_text(path: str | Path) -> str:
    """The text of a (possibly gzip-compressed) capture file.

    Raises:
        InputError: missing, empty, not gzip although named so, or binary (not UTF-8 / NUL bytes).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(p, "file not found") from None
    except OSError as exc:
        raise InputError(p, f"cannot read the file: {exc.strerror}") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            # deflate may decode damaged bytes as other data: the offset is where it fails, at or after the damage
            raise InputError(p, f"damaged gzip data: decompression fails at compressed byte offset "
                             f"{_gzip_failure_offset(raw)} (of {len(raw)}): {exc}") from None
    elif p.name.lower().endswith(".gz"):
        raise InputError(p, "named .gz but is not gzip-compressed")
    if not raw.strip():
        raise InputError(p, "file is empty")
    nul = raw.find(b"\x00")
    if nul >= 0:
        raise InputError(p, f"binary content (NUL byte at offset {nul}): not a text capture")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(p, f"binary content (not UTF-8 text at offset {exc.start}): not a text capture") from None


def _gzip_failure_offset(raw: bytes, step: int = 64) -> int:
    """Compressed byte offset (to ``step`` bytes) where gzip decompression of ``raw`` fails or stops short."""
    pos = 0
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)  # gzip wrapper: header, deflate, CRC32 + size trailer
    try:
        while pos < len(raw):
            chunk = raw[pos: pos + step]
            d.decompress(chunk)
            if d.eof:  # end of a member: the rest is another member (or trailing garbage)
                pos += len(chunk) - len(d.unused_data)
                if not raw[pos:].startswith(b"\x1f\x8b"):
                    return pos
                d = zlib.decompressobj(16 + zlib.MAX_WBITS)
                continue
            pos += len(chunk)
    except zlib.error:
        return pos
    return len(raw)  # ended before the end of the stream: truncated


def _header(lines: list[str]) -> tuple[int, dict[str, str]]:
    """Index of the first non-comment, non-blank line and the ``key = value`` pairs of the comments
    (each key's 1-based line number under ``<key>@line``)."""
    meta: dict[str, str] = {}
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            m = re.match(r"#\s*([A-Za-z_][\w]*)\s*[=:]\s*(\S+)", s)
            if m:
                meta[m.group(1).lower()] = m.group(2)
                meta[f"{m.group(1).lower()}@line"] = str(i + 1)
            continue
        return i, meta
    return len(lines), meta


def sniff_layout(text: str) -> str:
    """``phasespace_csv_wide``, ``phasespace_csv_long`` or ``phasespace_mhad`` from the first lines, or ``unknown``."""
    lines = text.splitlines()
    i, _ = _header(lines)
    if i >= len(lines):
        return "unknown"
    first = lines[i].strip()
    if "," in first:
        cols = [c.strip().lower() for c in first.split(",")]
        if "id" in cols and "x" in cols:
            return "phasespace_csv_long"
        if cols and cols[0] == "frame":
            return "phasespace_csv_wide"
        return "unknown"
    fields = first.split()
    if len(fields) >= 5 and (len(fields) - 2) % 3 == 0 and all(_is_number(f) for f in fields):
        return "phasespace_mhad"
    return "unknown"


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _nominal_rate(path: Path, meta: dict[str, str]) -> float | None:
    if "rate_hz" not in meta:
        return None
    line = int(meta["rate_hz@line"]) if "rate_hz@line" in meta else None
    try:
        rate = float(meta["rate_hz"])
    except ValueError:
        raise InputError(path, f"comment rate_hz = {meta['rate_hz']!r} is not a number", line=line) from None
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(path, f"comment rate_hz = {meta['rate_hz']!r} must be a positive number", line=line)
    return rate


def _parse_table(path: Path, lines: list[str], start: int, names: list[str], sep: str | None) -> np.ndarray:
    """Float matrix of the data lines from ``start`` (1-based line numbers in errors).

    Every line must have exactly ``len(names)`` fields; empty cells and ``nan``/``inf`` become NaN/Inf
    (the caller decides what they mean); any other non-number is an error naming line and column.
    """
    body = [(k, ln) for k, ln in enumerate(lines[start:], start=start + 1) if ln.strip()]
    if not body:
        raise InputError(path, "no data rows (header only)", line=start or None)
    n = len(names)
    for lineno, ln in body:
        nf = len(ln.split(sep)) if sep is not None else len(ln.split())
        if nf != n:
            what = "truncated row?" if nf < n else "extra fields"
            raise InputError(path, f"expected {n} fields, found {nf} ({what})", line=lineno)
    text = "\n".join(ln for _, ln in body)
    # fast path: the C parser straight to floats (empty cells and nan/inf spellings included); only when
    # it fails are the cells parsed as strings to name the offending line and column
    try:
        kw = {"sep": r"\s+"} if sep is None else {"sep": sep, "skipinitialspace": True}
        fast = pd.read_csv(io.StringIO(text), header=None, names=names, dtype=float, engine="c",
                           quoting=csv.QUOTE_NONE, **kw)
        return fast.to_numpy(dtype=float)
    except (ValueError, pd.errors.ParserError):
        pass
    try:
        if sep is None:
            df = pd.read_csv(io.StringIO(text), sep=r"\s+", header=None, names=names, dtype=str,
                             engine="c", keep_default_na=False, quoting=csv.QUOTE_NONE)
        else:  # (no quoting: a quote in a numeric capture is a bad cell, not the start of a string)
            df = pd.read_csv(io.StringIO(text), sep=sep, header=None, names=names, dtype=str,
                             engine="c", keep_default_na=False, skipinitialspace=True, quoting=csv.QUOTE_NONE)
    except (pd.errors.ParserError, ValueError) as exc:
        raise InputError(path, f"cannot parse the rows: {exc}") from None
    out = np.empty((len(df), n), dtype=float)
    for j, col in enumerate(names):
        s = df[col].str.strip()
        vals = pd.to_numeric(s.where(s != "", "nan"), errors="coerce")
        bad = vals.isna() & ~s.str.lower().isin(("", "nan", "-nan", "+nan", "na", "nan(ind)"))
        if bad.any():
            r = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputError(path, f"column {col!r}: {s.iloc[r]!r} is not a number", line=body[r][0])
        out[:, j] = vals.to_numpy(dtype=float)
    return out


def _check_frames(path: Path, frames: np.ndarray, lines: np.ndarray, what: str = "frame") -> None:
    """Frames must be finite integers that strictly increase (duplicates and backward steps are errors)."""
    if not np.all(np.isfinite(frames)):
        i = int(np.flatnonzero(~np.isfinite(frames))[0])
        raise InputError(path, f"{what} number is {float(frames[i])} (not a finite number)", line=int(lines[i]))
    if np.any(frames != np.round(frames)):
        i = int(np.flatnonzero(frames != np.round(frames))[0])
        raise InputError(path, f"{what} number {float(frames[i])} is not an integer", line=int(lines[i]))
    if np.any(np.abs(frames) > MAX_INDEX):  # they become int64 frame numbers: larger ones are damage
        i = int(np.flatnonzero(np.abs(frames) > MAX_INDEX)[0])
        raise InputError(path, f"{what} number {float(frames[i]):g} is beyond +-{MAX_INDEX}", line=int(lines[i]))
    d = np.diff(frames)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        kind = ("repeats the previous row's frame number" if d[i - 1] == 0
                else f"frame number goes backwards (after frame {int(frames[i - 1])})")
        raise InputError(path, kind, line=int(lines[i]), frame=int(frames[i]))


def _times(path: Path, t: np.ndarray, frames: np.ndarray, lines: np.ndarray, unix: bool) -> np.ndarray:
    """Seconds from the first sample; Unix timestamps in s, ms or us are told apart by magnitude."""
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise InputError(path, f"time is {float(t[i])} (not a finite number)", line=int(lines[i]), frame=int(frames[i]))
    if unix:
        mag = float(np.nanmedian(np.abs(t)))
        scale = 1e-6 if mag > 1e14 else 1e-3 if mag > 1e11 else 1.0
        t = (t - t[0]) * scale  # subtract first: keeps sub-ms precision of large epoch numbers
    else:
        t = t - t[0]
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        kind = "repeats the previous frame's time" if d[i - 1] == 0 else "is earlier than the previous frame's"
        raise InputError(path, f"time {kind}", line=int(lines[i]), frame=int(frames[i]))
    return t


def _not_seen(pos: np.ndarray, cond: np.ndarray | None) -> tuple[np.ndarray, int]:
    """Positions with not-seen samples set to NaN, and the count of NaN/Inf samples among them."""
    nonfinite = ~np.all(np.isfinite(pos), axis=-1)
    unseen = nonfinite | np.all(pos == 0.0, axis=-1)
    if cond is not None:
        unseen |= ~(cond > 0)  # cond <= 0 or NaN
    out = pos.copy()
    out[unseen] = np.nan
    return out, int(nonfinite.sum())


def _nonfinite_warning(n: int, total: int) -> list[str]:
    if n == 0:
        return []
    return [f"{n} of {total} LED samples have NaN/Inf coordinates: treated as not seen"]


def read_wide(path: Path, text: str) -> RawCapture:
    """A wide PhaseSpace CSV (a row per frame) as a RawCapture (mm, LED ids as labels)."""
    lines = text.splitlines()
    h, meta = _header(lines)
    cols = [c.strip() for c in lines[h].split(",")]
    low = [c.lower() for c in cols]
    if low[0] != "frame":
        raise InputError(path, f"first column must be 'frame', found {cols[0]!r}", line=h + 1)
    if len(cols) < 2 or low[1] not in _TIME_NAMES:
        raise InputError(path, "second column must be 'time_s' or 'timestamp'", line=h + 1)
    leds: dict[int, dict[str, int]] = {}
    for j, c in enumerate(cols[2:], start=2):
        m = _WIDE_COL.match(c)
        if not m:
            raise InputError(path, f"column {c!r} is not <led>_x, <led>_y, <led>_z or <led>_cond", line=h + 1)
        if int(m.group(1)) > MAX_INDEX:
            raise InputError(path, f"column {c!r}: LED id above {MAX_INDEX}", line=h + 1)
        d = leds.setdefault(int(m.group(1)), {})
        axis = m.group(2).lower()
        if axis in d:
            raise InputError(path, f"column {c!r} appears twice", line=h + 1)
        d[axis] = j
    if not leds:
        raise InputError(path, "no LED columns (<led>_x, <led>_y, <led>_z)", line=h + 1)
    for led, d in leds.items():
        missing = [a for a in ("x", "y", "z") if a not in d]
        if missing:
            raise InputError(path, f"LED {led} has no {'/'.join(missing)} column", line=h + 1)
    data = _parse_table(path, lines, h + 1, cols, ",")
    body_lines = np.array([k + 1 for k in range(h + 1, len(lines)) if lines[k].strip()])
    frames = data[:, 0]
    _check_frames(path, frames, body_lines)
    t = _times(path, data[:, 1], frames, body_lines, unix=low[1] == "timestamp")
    ids = sorted(leds)
    pos = np.stack([data[:, [leds[i]["x"], leds[i]["y"], leds[i]["z"]]] for i in ids], axis=1)
    cond = None
    if all("cond" in leds[i] for i in ids):
        cond = np.stack([data[:, leds[i]["cond"]] for i in ids], axis=1)
    elif any("cond" in leds[i] for i in ids):
        cond = np.stack([data[:, leds[i]["cond"]] if "cond" in leds[i] else np.ones(len(data)) for i in ids], axis=1)
    pos, n_bad = _not_seen(pos, cond)
    return RawCapture(
        path=str(path), source_format="phasespace_csv_wide", labels=tuple(str(i) for i in ids),
        label_kind="led_id", positions=pos, time_s=t, frames=frames.astype(np.int64),
        nominal_rate_hz=_nominal_rate(path, meta), units="mm", up_axis="+y",
        warnings=_nonfinite_warning(n_bad, pos.shape[0] * pos.shape[1]),
    )


def read_long(path: Path, text: str) -> RawCapture:
    """A long PhaseSpace CSV (a row per LED per frame) as a RawCapture (mm, LED ids as labels)."""
    lines = text.splitlines()
    h, meta = _header(lines)
    cols = [c.strip().lower() for c in lines[h].split(",")]
    tcol = next((c for c in _TIME_NAMES if c in cols), None)
    need = ["frame", "id", "x", "y", "z"]
    missing = [c for c in need if c not in cols] + ([] if tcol else ["time"])
    if missing:
        raise InputError(path, f"header lacks column(s) {', '.join(missing)} (long layout: frame,time,id,x,y,z,cond)",
                         line=h + 1)
    unknown = [c for c in cols if c not in need + ["cond", tcol]]
    if unknown:
        raise InputError(path, f"unknown column {unknown[0]!r} (long layout: frame,time,id,x,y,z,cond)", line=h + 1)
    data = _parse_table(path, lines, h + 1, cols, ",")
    body_lines = np.array([k + 1 for k in range(h + 1, len(lines)) if lines[k].strip()])
    c = {name: j for j, name in enumerate(cols)}
    fr, ids = data[:, c["frame"]], data[:, c["id"]]
    for arr, what in ((fr, "frame"), (ids, "LED id")):
        # ids and frame numbers become int64 keys below: larger ones are damage, not data
        bad = ~np.isfinite(arr) | (arr != np.round(arr)) | (arr < 0) | (arr > MAX_INDEX)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(path, f"{what} {float(arr[i]):g} is not an integer in 0..{MAX_INDEX}",
                             line=int(body_lines[i]))
    d = np.diff(fr)
    if np.any(d < 0):
        i = int(np.flatnonzero(d < 0)[0]) + 1
        raise InputError(path, f"frame number goes backwards (after frame {int(fr[i - 1])}); "
                         "rows of a frame must be together, frames in order", line=int(body_lines[i]), frame=int(fr[i]))
    starts = np.flatnonzero(np.r_[True, d > 0])
    frames = fr[starts]
    frame_idx = np.cumsum(np.r_[False, d > 0])
    key = frame_idx.astype(np.int64) * (int(ids.max()) + 1) + ids.astype(np.int64)
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(np.diff(key[order]) == 0)
    if dup.size:
        i = int(order[dup[0] + 1])
        raise InputError(path, f"LED {int(ids[i])} appears twice in frame {int(fr[i])}",
                         line=int(body_lines[i]), frame=int(fr[i]))
    tt = data[:, c[tcol]]
    t_first = tt[starts]
    # every row of a frame must carry the frame's time
    off = np.flatnonzero(tt != t_first[frame_idx])
    if off.size and np.all(np.isfinite(tt)):
        i = int(off[0])
        raise InputError(path, f"time differs from the other rows of frame {int(fr[i])}",
                         line=int(body_lines[i]), frame=int(fr[i]))
    t = _times(path, t_first, frames, body_lines[starts], unix=tcol == "timestamp")
    led_ids = np.unique(ids).astype(np.int64)
    col = np.searchsorted(led_ids, ids.astype(np.int64))
    pos = np.full((len(frames), len(led_ids), 3), np.nan)
    pos[frame_idx, col] = data[:, [c["x"], c["y"], c["z"]]]
    cond = None
    if "cond" in c:
        cond = np.full((len(frames), len(led_ids)), np.nan)  # an LED absent from a frame is not seen
        cond[frame_idx, col] = data[:, c["cond"]]
    else:
        cond = np.where(np.isnan(pos).all(axis=-1), np.nan, 1.0)
    pos, n_bad = _not_seen(pos, cond)
    return RawCapture(
        path=str(path), source_format="phasespace_csv_long", labels=tuple(str(i) for i in led_ids),
        label_kind="led_id", positions=pos, time_s=t, frames=frames.astype(np.int64),
        nominal_rate_hz=_nominal_rate(path, meta), units="mm", up_axis="+y",
        warnings=_nonfinite_warning(n_bad, int(np.isfinite(cond).sum())),
    )


def read_mhad(path: Path, text: str, *, nominal_rate_hz: float | None = 480.0) -> RawCapture:
    """A Berkeley-MHAD style PhaseSpace text file (per line: LEDs x ``x y z``, frame, Unix timestamp)."""
    lines = text.splitlines()
    h, meta = _header(lines)
    nf = len(lines[h].split())
    if nf < 5 or (nf - 2) % 3:
        raise InputError(path, f"a line has {nf} fields; MHAD lines have 3 x n_leds + 2 (frame, timestamp)", line=h + 1)
    n_leds = (nf - 2) // 3
    names = [f"{i}_{a}" for i in range(n_leds) for a in "xyz"] + ["frame", "timestamp"]
    data = _parse_table(path, lines, h, names, None)
    body_lines = np.array([k + 1 for k in range(h, len(lines)) if lines[k].strip()])
    frames = data[:, -2]
    _check_frames(path, frames, body_lines)
    t = _times(path, data[:, -1], frames, body_lines, unix=True)
    pos = data[:, :-2].reshape(len(data), n_leds, 3)
    pos, n_bad = _not_seen(pos, None)
    rate = _nominal_rate(path, meta) or nominal_rate_hz
    return RawCapture(
        path=str(path), source_format="phasespace_mhad", labels=tuple(str(i) for i in range(n_leds)),
        label_kind="led_id", positions=pos, time_s=t, frames=frames.astype(np.int64),
        nominal_rate_hz=rate, units="mm", up_axis="+y",
        warnings=_nonfinite_warning(n_bad, pos.shape[0] * pos.shape[1]),
    )


def read_phasespace(path: str | Path, *, mhad_nominal_rate_hz: float | None = 480.0) -> RawCapture:
    """Read any PhaseSpace text layout (wide CSV, long CSV, MHAD text; gzip or not).

    Raises:
        InputError: unreadable, unknown layout, or a malformed line (named by number).
    """
    p = Path(path)
    text = read_text(p)
    layout = sniff_layout(text)
    if layout == "phasespace_csv_wide":
        return read_wide(p, text)
    if layout == "phasespace_csv_long":
        return read_long(p, text)
    if layout == "phasespace_mhad":
        return read_mhad(p, text, nominal_rate_hz=mhad_nominal_rate_hz)
    lines = text.splitlines()
    h, _ = _header(lines)
    if h >= len(lines):
        raise InputError(p, "file has only comments, no header or data")
    raise InputError(p, "not a PhaseSpace capture: expected a wide CSV header 'frame,time_s,<led>_x,...', "
                     f"a long CSV header 'frame,time,id,x,y,z,cond' or MHAD lines; found {lines[h][:60]!r}",
                     line=h + 1)
