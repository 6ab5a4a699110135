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

import faulthandler
import math
import os
import pickle
import select
import signal
import struct
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.ingest import IngestConfig, RawCapture

MODEL_OUTPUT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


BLOCK_BYTES = 512  # a C3D file is made of 512-byte blocks
MAX_DIMENSIONS = 7  # the C3D standard allows parameters of at most 7 dimensions
PROCESSORS = {84: "<", 85: "<", 86: ">"}  # Intel, DEC (little-endian words), MIPS (big-endian)


@dataclass(frozen=True)
class C3DLayout:
    """What the header and parameter section say, after :func:`check_c3d_structure` checked it.

    Attributes:
        param_block: 1-based block of the parameter section.
        n_param_blocks: blocks in the parameter section (0: no parameters, PhaseSpace's sample).
        n_points: 3-D points per frame (header word 2).
        n_analog: analog samples per frame, all channels (header word 3).
        first_frame, n_frames: 1-based first frame and frame count from the header.
        data_start_block: 1-based block where the frames start.
        frame_bytes: bytes of one frame (points and analog samples).
    """

    param_block: int
    n_param_blocks: int
    n_points: int
    n_analog: int
    first_frame: int
    n_frames: int
    data_start_block: int
    frame_bytes: int


def check_c3d_structure(path: str | Path, data: bytes) -> C3DLayout:
    """Check a C3D file's header and parameter section against its size, before a C reader sees it.

    The C3D readers trust the file's own counts: ezc3d loops over the product of a parameter's
    dimensions (a damaged dimension count made it loop for hours), resizes its frame arrays to the
    header's frame count, and follows each record's offset to the next. This walks the same structure
    in Python and bounds every count by the bytes that are there.

    Args:
        path: the file (for messages).
        data: its bytes.

    Returns:
        The layout (see :class:`C3DLayout`).

    Raises:
        InputError: naming the byte offset of the first field that is impossible.
    """
    size = len(data)
    if size == 0:
        raise InputError(path, "file is empty")
    if size < BLOCK_BYTES:
        raise InputError(path, f"not a C3D file: {size} bytes, shorter than the {BLOCK_BYTES}-byte header "
                         f"(it ends at byte offset {size})")
    if data[1] != 0x50:
        raise InputError(path, f"not a C3D file: header byte offset 1 is 0x{data[1]:02x}, not 0x50")
    param_block = data[0]
    if param_block < 2:
        raise InputError(path, f"header byte offset 0: parameter section pointer {param_block} "
                         "(must be block 2 or later)")
    p0 = (param_block - 1) * BLOCK_BYTES
    if p0 + 4 > size:
        raise InputError(path, f"header byte offset 0: the parameter section starts at byte {p0}, "
                         f"past the end of the file ({size} bytes)")
    n_blocks, processor = data[p0 + 2], data[p0 + 3]
    if n_blocks and processor not in PROCESSORS:
        raise InputError(path, f"byte offset {p0 + 3}: processor type {processor} (must be 84 Intel, "
                         "85 DEC or 86 MIPS)")
    end = p0 + n_blocks * BLOCK_BYTES
    if end > size:
        raise InputError(path, f"byte offset {p0 + 2}: the parameter section has {n_blocks} blocks "
                         f"(to byte {end}) but the file ends at byte {size}: truncated")
    e = PROCESSORS.get(processor, "<")
    n_points, n_analog, first, last = struct.unpack(e + "HHHH", data[2:10])
    # the scale factor's sign (bytes 12-15) says whether frames are floats (< 0) or integers: the sign
    # bit is in the float's last byte on Intel, its first on MIPS, byte 2 of the word-swapped DEC float
    sign_byte = data[13] if processor == 85 else data[12] if e == ">" else data[15]
    float_frames = bool(sign_byte & 0x80)
    scale = _header_float(data, 12, processor)
    if not math.isfinite(scale):
        raise InputError(path, f"header byte offset 12: scale factor {scale} is not a finite number")
    rate_hz = _header_float(data, 20, processor)
    if not n_blocks and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(path, f"header byte offset 20: frame rate {rate_hz:g} Hz is not a positive number "
                         "(and there is no parameter section to give POINT:RATE)")
    (data_start,) = struct.unpack(e + "H", data[16:18])
    (analog_per_frame,) = struct.unpack(e + "H", data[18:20])
    if n_analog and not analog_per_frame:
        raise InputError(path, f"header byte offset 18: {n_analog} analog samples per frame, but 0 per "
                         "channel (the channel count is undefined)")
    # ezc3d reads a first frame of 0 as "0-based"; either way the count is last - first + 1
    if last < first:
        raise InputError(path, f"header byte offset 6: last frame {last} is before first frame {first}")
    n_frames = last - max(first, 1) + 1 if first else last + 1
    if n_blocks:
        _check_parameters(path, data, p0, end, e)
    if data_start < param_block + max(n_blocks, 1):
        raise InputError(path, f"header byte offset 16: the frames start at block {data_start}, inside the "
                         f"parameter section (blocks {param_block}-{param_block + max(n_blocks, 1) - 1})")
    elt = 4 if float_frames else 2
    frame_bytes = (4 * n_points + n_analog) * elt
    d0 = (data_start - 1) * BLOCK_BYTES
    if d0 > size:
        raise InputError(path, f"header byte offset 16: the frames start at byte {d0}, past the end of "
                         f"the file ({size} bytes)")
    # (a header count of 65535 may mean more frames, in POINT:FRAMES: the file holds at least these)
    if frame_bytes:
        whole = (size - d0) // frame_bytes
        if whole < n_frames:
            raise InputError(path, f"the file ends at byte {size}, inside the frame "
                             f"data (the header declares {n_frames} frames of {frame_bytes} bytes from "
                             f"byte {d0}: {d0 + n_frames * frame_bytes} bytes): truncated", frame=whole + 1)
    return C3DLayout(param_block=param_block, n_param_blocks=n_blocks, n_points=n_points, n_analog=n_analog,
                     first_frame=first, n_frames=n_frames, data_start_block=data_start, frame_bytes=frame_bytes)


def _header_float(data: bytes, offset: int, processor: int) -> float:
    """The 32-bit float at ``offset`` in the file's float format (DEC: word-swapped, exponent bias 2 more)."""
    raw = data[offset: offset + 4]
    if processor == 85:
        return struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
    return struct.unpack(PROCESSORS.get(processor, "<") + "f", raw)[0]


def _check_parameters(path: str | Path, data: bytes, p0: int, end: int, e: str) -> None:
    """Walk the parameter records as ezc3d does; every record must lie inside the section."""
    pos = p0 + 3 + data[p0]  # byte 1 of the section header: 1-based offset to the first record
    while True:
        if pos >= end:
            raise InputError(path, f"byte offset {pos}: the parameter records run to the end of the "
                             f"section (byte {end}) without an end mark")
        name_len = abs(struct.unpack_from("b", data, pos)[0])
        if name_len == 0:
            return  # end of the parameters
        (group,) = struct.unpack_from("b", data, pos + 1)
        off_pos = pos + 2 + name_len
        name = data[pos + 2: off_pos].decode("latin-1")
        where = f"byte offset {pos}: parameter record {name!r}"
        if group == 0:
            raise InputError(path, f"{where}: group id 0 (records name a group, negative, or a "
                             "parameter of one, positive)")
        if off_pos + 3 > end:
            raise InputError(path, f"{where} runs past the end of the parameter section (byte {end})")
        (offset,) = struct.unpack_from(e + "H", data, off_pos)
        if group < 0:
            body = off_pos + 2
        else:
            (kind,) = struct.unpack_from("b", data, off_pos + 2)
            if kind not in (-1, 1, 2, 4):
                raise InputError(path, f"{where}: data type {kind} (must be -1 char, 1 byte, 2 int, 4 float)")
            n_dims = data[off_pos + 3] if off_pos + 3 < end else 0
            if n_dims > MAX_DIMENSIONS:
                raise InputError(path, f"{where}: {n_dims} dimensions (the C3D standard allows at most "
                                 f"{MAX_DIMENSIONS})")
            dims = list(data[off_pos + 4: off_pos + 4 + n_dims])
            # a reader loops over every dimension before a zero one: bound that product too
            loops = math.prod(d for d in dims if d) if dims else 1
            count = math.prod(dims) if dims else (1 if kind != -1 else 0)
            body = off_pos + 4 + n_dims + count * abs(kind)
            if loops * abs(kind) > end - p0 or body > end:
                raise InputError(path, f"{where}: dimensions {dims} of {abs(kind)}-byte values run past "
                                 f"the end of the parameter section (byte {end})")
        if body >= end:
            raise InputError(path, f"{where} runs past the end of the parameter section (byte {end})")
        (desc_len,) = struct.unpack_from("b", data, body)
        if desc_len < 0 or body + 1 + desc_len > end:
            raise InputError(path, f"{where}: description length {desc_len} at byte {body} does not fit "
                             f"in the parameter section (to byte {end})")
        rec_end = body + 1 + desc_len
        if offset == 0:
            return  # the last record
        nxt = off_pos + offset
        if nxt < rec_end or nxt > end:
            raise InputError(path, f"{where}: the offset to the next record at byte {off_pos} points to byte "
                             f"{nxt}, outside the record's end ({rec_end}) and the section's (byte {end})")
        pos = nxt


def _param(params: dict[str, Any], group: str, name: str) -> Any:
    g = params.get(group, {})
    v = g.get(name)
    return None if v is None else v.get("value")


def _strings(v: Any) -> list[str]:
    if v is None:
        return []
    return [str(s).strip() for s in list(v)]


class ChildFailed(Exception):
    """The reader raised in the child process (its type and message, as text)."""


def run_isolated(func: Callable[..., Any], args: tuple[Any, ...], *, timeout_s: float, path: str | Path,
                 what: str) -> Any:
    """``func(*args)`` in a forked child process, killed after ``timeout_s``; returns its (pickled) result.

    A C library reading a damaged file can loop for hours or segfault, which no ``try`` catches: the
    child takes the hang or the crash, the caller gets an InputError. ``timeout_s <= 0`` (or no
    ``os.fork``) calls ``func`` in this process.

    Raises:
        InputError: the child timed out, died from a signal, or ended without a result.
        ChildFailed: ``func`` raised in the child (type and message).
    """
    if timeout_s <= 0 or not hasattr(os, "fork"):
        return func(*args)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: run, send the pickled outcome, leave without cleanup handlers
        code = 0
        try:
            os.close(r)
            faulthandler.disable()  # a crash is reported by the parent in one line, not as a C stack dump
            try:
                outcome: tuple[str, Any] = ("ok", func(*args))
            except BaseException as exc:  # noqa: BLE001 - sent to the parent as text
                outcome = ("raised", f"{type(exc).__name__}: {exc}")
            view = memoryview(pickle.dumps(outcome, protocol=pickle.HIGHEST_PROTOCOL))
            while view:
                view = view[os.write(w, view):]
        except BaseException:  # noqa: BLE001 - any failure here is an exit code, never a second parent
            code = 70
        finally:
            os._exit(code)
    os.close(w)
    chunks: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    reaped = False
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([r], [], [], left)[0]:
                raise InputError(path, f"{what} did not finish within {timeout_s:g} s "
                                 "(ingest.c3d_read_timeout_s): the file is damaged (or far larger than "
                                 "expected); reading was stopped")
            chunk = os.read(r, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
        _, status = os.waitpid(pid, 0)
        reaped = True
    finally:
        os.close(r)
        if not reaped:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        name = signal.Signals(sig).name if sig in signal.valid_signals() else str(sig)
        raise InputError(path, f"{what} crashed ({name}): the file is damaged")
    if not chunks or os.WEXITSTATUS(status) != 0:
        raise InputError(path, f"{what} ended without a result (exit status {os.WEXITSTATUS(status)}): "
                         "the file is damaged")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "raised":
        raise ChildFailed(value)
    return value


def _ezc3d_extract(path: str) -> dict[str, Any]:
    """What read_c3d needs from ezc3d, as plain arrays (runs in the child process)."""
    import ezc3d

    c = ezc3d.c3d(path, extract_forceplat_data=False)
    point = {name: {"value": v.get("value")} for name, v in c["parameters"]["POINT"].items()
             if isinstance(v, dict) and "value" in v}
    return {
        "points": np.asarray(c["data"]["points"]),
        "residuals": np.asarray(c["data"]["meta_points"]["residuals"]),
        "params": {"POINT": point},
        "frame_rate": float(c["header"]["points"]["frame_rate"]),
        "first_frame": int(c["header"]["points"]["first_frame"]),
    }


def _pyc3d_extract(path: str) -> tuple[float, int, np.ndarray]:
    """The pure-Python ``c3d`` reader: (header rate [Hz], first frame, (N, M, 5) frames); in the child."""
    import c3d as pyc3d

    with warnings.catch_warnings(), open(path, "rb") as fh:
        warnings.simplefilter("ignore")
        reader = pyc3d.Reader(fh)
        rate_hz = float(reader.header.frame_rate)
        first = int(reader.header.first_frame)
        frames = [pts.copy() for _, pts, _ in reader.read_frames()]
    arr = np.stack(frames).astype(float) if frames else np.zeros((0, 0, 5))
    return rate_hz, first, arr


def read_c3d(path: str | Path, *, timeout_s: float | None = None) -> RawCapture:
    """Read a C3D file into a RawCapture (source units and axes).

    The header and parameter section are checked first (:func:`check_c3d_structure`); ezc3d then reads
    the file in a child process that is stopped after ``timeout_s``.

    Args:
        path: the .c3d file.
        timeout_s: longest a reader may take [s] (``[ingest] c3d_read_timeout_s`` by default); 0 = read
            in this process, no time limit.

    Raises:
        InputError: not a C3D file, damaged (naming the byte offset or frame), unreadable, a reader that
            hung or crashed on it, or no point data.
    """
    p = Path(path)
    if timeout_s is None:
        timeout_s = IngestConfig().c3d_read_timeout_s
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(p, "file not found") from None
    except OSError as exc:
        raise InputError(p, f"cannot read the file: {exc.strerror or exc}") from None
    layout = check_c3d_structure(p, data)
    del data
    if layout.n_param_blocks == 0:
        if layout.n_points == 0:
            raise InputError(p, "header byte offset 2: 0 points and no parameter section: the C3D file holds "
                             "no 3-D point data")
        return _read_without_parameters(p, reason="no parameter section", timeout_s=timeout_s)
    try:
        c = run_isolated(_ezc3d_extract, (str(p),), timeout_s=timeout_s, path=p, what="ezc3d")
    except InputError:
        raise  # it hung or crashed: no second reader on it
    except Exception as exc:  # noqa: BLE001 - ezc3d raises plain RuntimeError/IOError on bad files
        if layout.n_points > 0:
            return _read_without_parameters(p, reason=f"ezc3d failed ({exc})", timeout_s=timeout_s)
        raise InputError(p, f"not a readable C3D file: {exc}") from None
    pts = c["points"]
    if pts.ndim != 3 or (pts.shape[1] == 0 and layout.n_points > 0):
        return _read_without_parameters(p, reason="no parameter section", timeout_s=timeout_s)
    if pts.shape[1] == 0 or pts.shape[2] == 0:
        raise InputError(p, "the C3D file holds no 3-D point data")
    params = c["params"]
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
    res = np.transpose(c["residuals"][0, keep, :], (1, 0))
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
    rate_hz = float(rate[0]) if rate is not None and len(rate) else c["frame_rate"]
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise InputError(p, "POINT:RATE is missing or not positive: the frame rate is unknown")
    units_v = _strings(_param(params, "POINT", "UNITS"))
    units = units_v[0].lower() if units_v and units_v[0] else "mm"
    if not units_v or not units_v[0]:
        warn.append("POINT:UNITS is empty: assuming mm")
    n = xyz.shape[0]
    first = c["first_frame"]
    return RawCapture(
        path=str(p), source_format="c3d", labels=tuple(unique), label_kind="name", positions=xyz,
        time_s=np.arange(n) / rate_hz, frames=np.arange(first, first + n, dtype=np.int64),
        nominal_rate_hz=rate_hz, units=units, up_axis=None, warnings=warn,
    )


def _read_without_parameters(p: Path, *, reason: str, timeout_s: float) -> RawCapture:
    """A C3D without a usable parameter section: numbered points, header rate, mm assumed."""
    try:
        rate_hz, first, arr = run_isolated(_pyc3d_extract, (str(p),), timeout_s=timeout_s, path=p,
                                           what="the c3d package")
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - the c3d package raises assorted errors on damaged data
        raise InputError(p, f"not a readable C3D file ({reason}; the c3d reader failed too: {exc})") from None
    if arr.shape[0] == 0:
        raise InputError(p, "the C3D file holds no frames")
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise InputError(p, "the C3D header has no frame rate")
    xyz = arr[..., :3]  # (N, M, 5): x y z residual camera-mask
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


__all__ = ["MODEL_OUTPUT_GROUPS", "C3DLayout", "check_c3d_structure", "read_c3d", "run_isolated"]
