"""Fuzz every capture reader: mutated real and synthetic files must read, or fail with an InputError.

Seeds: short synthetic captures (``walklib synth`` at a low rate) written as PhaseSpace wide CSV (plain and
gzip), long CSV, MHAD text and TRC; and the real captures of ../shared/data (TRC files cut to their first
rows, C3D files cut to their first frames with ezc3d, PhaseSpace's parameterless C3D sample as is). Each
case applies 1-3 mutations (truncate, flip or overwrite bytes, insert bytes, delete/duplicate/swap lines,
replace a cell with garbage/NaN/Inf/huge numbers/empty, change a header count, shuffle frames; for C3D
also set a header word or a parameter-section byte to an edge value) and runs
the whole ingest job (``pipeline.commands.ingest.ingest_file``: read, marker set, ingest, write) on it.

Outcomes: ``passed`` (an output was written), ``input_error`` (an InputError whose message starts with the
file name), ``unhandled`` (anything else: a bug; the case is printed). Every ``mutate`` decision comes from
a ``choose(n) -> int in [0, n)`` callable, so hypothesis (tests/test_fuzz_readers.py) can draw and shrink
the same mutations this script draws at random.

Outcomes also count ``reader_timeout`` / ``reader_crash`` (the C3D reader's child process was stopped
after ``--c3d-timeout-s`` or died: an InputError, but a gap in the checks before ezc3d) and ``hang`` (the
per-case watchdog, ``--case-timeout-s``); every finding's file is kept in the temp folder and printed. The
process runs under an address-space limit (``--max-memory-gb``) so a runaway allocation is a MemoryError
(unhandled), not the kernel's OOM killer.

Run: ``nice .venv/bin/python bench/fuzz_readers.py --cases 10000 [--seed 0] [--out FILE]`` (prints tried /
InputError / passed / findings, by reader and mutation kind; writes bench/out/fuzz_readers.json). On a
busy machine split the cases over processes with different ``--seed`` and ``--out`` (each seed draws
different mutations), then ``bench/fuzz_readers.py --merge bench/out/fuzz_readers_*.json --out
bench/out/fuzz.json`` adds them up and writes the ``fuzz`` section of bench/results.json.
"""

from __future__ import annotations

import argparse
import gzip
import io
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

Choose = Callable[[int], int]

GARBAGE = ("", "nan", "NaN", "inf", "-inf", "1e309", "-1e309", "1e300", "-1e300", "9" * 40, "abc", "1,2",
           "0x1F", "1e", "--1", "\t", " ", "nul\x01", "∞", "0", "-0", "1.5.2", "'", '"', "#", "1e-320", "nan(ind)")


# --- seeds ----------------------------------------------------------------------------------------------
def _wide_rows(path: Path, n_rows: int) -> list[str]:
    lines = gzip.decompress(path.read_bytes()).decode().splitlines()
    return lines[: n_rows + 1]


def _to_long(wide: list[str]) -> str:
    head = wide[0].split(",")
    leds = sorted({int(c.split("_")[0]) for c in head[2:]})
    out = ["frame,time,id,x,y,z,cond"]
    for ln in wide[1:]:
        v = dict(zip(head, ln.split(","), strict=True))
        for led in leds:
            out.append(",".join([v["frame"], v["time_s"], str(led)] + [v[f"{led}_{a}"] for a in ("x", "y", "z", "cond")]))
    return "\n".join(out) + "\n"


def _to_mhad(wide: list[str]) -> str:
    head = wide[0].split(",")
    leds = sorted({int(c.split("_")[0]) for c in head[2:]})
    out = []
    for ln in wide[1:]:
        v = dict(zip(head, ln.split(","), strict=True))
        xyz = [v[f"{led}_{a}"] if float(v[f"{led}_cond"]) > 0 else "0" for led in leds for a in "xyz"]
        ts = 1_300_000_000.0 + float(v["time_s"])
        out.append(" ".join([*xyz, v["frame"], f"{ts:.6f}"]))
    return "\n".join(out) + "\n"


def _to_trc(wide: list[str], rate_hz: float) -> str:
    head = wide[0].split(",")
    leds = sorted({int(c.split("_")[0]) for c in head[2:]})
    n = len(wide) - 1
    lines = ["PathFileType\t4\t(X/Y/Z)\tsynth.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate_hz:g}\t{rate_hz:g}\t{n}\t{len(leds)}\tmm\t{rate_hz:g}\t1\t{n}",
             "Frame#\tTime\t" + "\t\t\t".join(f"LED{led}" for led in leds),
             "\t\t" + "\t".join(f"{a}{k + 1}" for k in range(len(leds)) for a in "XYZ"), ""]
    for ln in wide[1:]:
        v = dict(zip(head, ln.split(","), strict=True))
        xyz = [v[f"{led}_{a}"] if float(v[f"{led}_cond"]) > 0 else "" for led in leds for a in "xyz"]
        lines.append("\t".join([str(int(v["frame"]) + 1), v["time_s"], *xyz]))
    return "\n".join(lines) + "\n"


def _cut_trc(path: Path, n_rows: int) -> bytes:
    """The header and ``n_rows`` rows from the middle of the file (some start with every marker unseen)."""
    lines = path.read_bytes().splitlines(keepends=True)
    head = 6 if not lines[5].strip() else 5
    mid = head + max(0, (len(lines) - head - n_rows) // 2)
    return b"".join(lines[:head] + lines[mid: mid + n_rows])


def _cut_c3d(src: Path, dst: Path, n_frames: int) -> bytes:
    import ezc3d
    import numpy as np

    c = ezc3d.c3d(str(src), extract_forceplat_data=False)
    n_all = c["data"]["points"].shape[2]
    sl = slice(max(0, (n_all - n_frames) // 2), max(0, (n_all - n_frames) // 2) + n_frames)  # middle frames
    pts = c["data"]["points"][:, :, sl]
    labels = list(c["parameters"]["POINT"]["LABELS"]["value"])[: pts.shape[1]]
    out = ezc3d.c3d()
    out["parameters"]["POINT"]["RATE"]["value"] = [float(c["parameters"]["POINT"]["RATE"]["value"][0])]
    out["parameters"]["POINT"]["LABELS"]["value"] = labels
    out["parameters"]["POINT"]["UNITS"]["value"] = list(c["parameters"]["POINT"]["UNITS"]["value"])
    if "ANGLES" in c["parameters"]["POINT"]:
        out.add_parameter("POINT", "ANGLES", list(c["parameters"]["POINT"]["ANGLES"]["value"]))
    out["data"]["points"] = np.ascontiguousarray(pts)
    m, n = pts.shape[1], pts.shape[2]
    out["data"]["meta_points"] = {"residuals": np.ascontiguousarray(c["data"]["meta_points"]["residuals"][:, :, sl]),
                                  "camera_masks": np.zeros((7, m, n), dtype=bool)}
    out.write(str(dst))
    return dst.read_bytes()


def build_seeds(folder: Path, shared_data: Path | None, *, n_rows: int = 60, rate_hz: float = 30.0) -> dict[str, bytes]:
    """File name -> bytes of every seed capture (the name's suffix chooses the reader)."""
    folder.mkdir(parents=True, exist_ok=True)
    synth = folder / "synth.csv.gz"
    if not synth.exists():
        subprocess.run([str(ROOT / ".venv" / "bin" / "walklib"), "synth", "-o", str(synth), "--rate-hz", str(rate_hz),
                        "--seed", "3", "--occlusion", "medium"], check=True, capture_output=True)
    wide = _wide_rows(synth, n_rows)
    seeds: dict[str, bytes] = {
        "wide.csv": ("# rate_hz = 30\n" + "\n".join(wide) + "\n").encode(),
        "long.csv": _to_long(wide).encode(),
        "mhad.txt": _to_mhad(wide).encode(),
        "synth.trc": _to_trc(wide, rate_hz).encode(),
    }
    seeds["wide.csv.gz"] = gzip.compress(seeds["wide.csv"], mtime=0)
    if shared_data is not None and shared_data.is_dir():
        for rel in ("opensim-core/markers_walk.trc", "opensim-core/dataWithBlanksForMissingMarkers.trc",
                    "btkdata/Gait.trc", "nimblephysics/opencap_subject4_walking1.trc"):
            p = shared_data / rel
            if p.is_file():
                seeds[f"real_{p.stem}.trc"] = _cut_trc(p, n_rows)
        for rel in ("opensim-core/walking2.c3d", "btkdata/PiG_Motion-FlatFoot-Full.c3d"):
            p = shared_data / rel
            if p.is_file():
                seeds[f"real_{p.stem}.c3d"] = _cut_c3d(p, folder / f"cut_{p.name}", n_rows)
        p = shared_data / "btkdata" / "phasespace_sample.c3d"
        if p.is_file():
            seeds["real_phasespace_sample.c3d"] = p.read_bytes()
    return seeds


# --- mutations ------------------------------------------------------------------------------------------
def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _join(lines: list[bytes]) -> bytes:
    return b"\n".join(lines)


def _m_truncate(d: bytes, c: Choose) -> bytes:
    return d[: c(len(d) + 1)]


def _m_flip(d: bytes, c: Choose) -> bytes:
    if not d:
        return d
    b = bytearray(d)
    # half the flips land in the first 2 kB (headers, C3D parameters), where they do the most damage
    i = c(min(len(b), 2048)) if c(2) else c(len(b))
    b[i] ^= 1 << c(8)
    return bytes(b)


def _m_overwrite(d: bytes, c: Choose) -> bytes:
    if not d:
        return d
    b = bytearray(d)
    i = c(min(len(b), 2048)) if c(2) else c(len(b))
    for k in range(1 + c(4)):
        if i + k < len(b):
            b[i + k] = (0x00, 0xFF, 0x7F, 0x80, 0x20, 0x2C, 0x0A, 0x09, c(256))[c(9)]
    return bytes(b)


def _m_insert(d: bytes, c: Choose) -> bytes:
    i = c(len(d) + 1)
    chunk = (b",", b"\n", b"\t", b"\x00", b"#", b" ", b"-", b"\r\n", b"\xff\xfe", b"e9")[c(10)]
    return d[:i] + chunk + d[i:]


def _m_delete_line(d: bytes, c: Choose) -> bytes:
    ls = _lines(d)
    del ls[c(len(ls))]
    return _join(ls)


def _m_duplicate_line(d: bytes, c: Choose) -> bytes:
    ls = _lines(d)
    i = c(len(ls))
    ls.insert(i, ls[i])
    return _join(ls)


def _m_swap_lines(d: bytes, c: Choose) -> bytes:
    ls = _lines(d)
    i, j = c(len(ls)), c(len(ls))
    ls[i], ls[j] = ls[j], ls[i]
    return _join(ls)


def _m_shuffle_frames(d: bytes, c: Choose) -> bytes:
    ls = _lines(d)
    if len(ls) < 4:
        return d
    i = 1 + c(len(ls) - 2)
    k = min(len(ls) - i, 2 + c(6))
    block = ls[i:i + k]
    block = block[c(len(block)):] + block[: c(len(block))]  # a rotation (a reorder, maybe drop/dup)
    return _join(ls[:i] + block + ls[i + k:])


def _split_cells(line: bytes) -> tuple[list[bytes], bytes]:
    for sep in (b",", b"\t", b" "):
        if sep in line:
            return line.split(sep), sep
    return [line], b","


def _m_cell(d: bytes, c: Choose) -> bytes:
    ls = _lines(d)
    i = c(len(ls))
    cells, sep = _split_cells(ls[i])
    j = c(len(cells))
    cells[j] = GARBAGE[c(len(GARBAGE))].encode()
    ls[i] = sep.join(cells)
    return _join(ls)


def _m_cells_column(d: bytes, c: Choose) -> bytes:
    """The same column of many rows becomes NaN/Inf/huge (a marker gone wild)."""
    ls = _lines(d)
    val = (b"nan", b"inf", b"1e300", b"-1e300", b"0", b"1e18")[c(6)]
    j = c(60)
    start = c(len(ls))
    for i in range(start, min(len(ls), start + 1 + c(200))):
        cells, sep = _split_cells(ls[i])
        if j < len(cells):
            cells[j] = val
            ls[i] = sep.join(cells)
    return _join(ls)


def _m_header_count(d: bytes, c: Choose) -> bytes:
    """Change a number in the first lines (TRC NumFrames/NumMarkers/DataRate, a comment's rate, a frame)."""
    ls = _lines(d)
    i = c(min(len(ls), 6))
    cells, sep = _split_cells(ls[i])
    j = c(len(cells))
    cells[j] = (b"0", b"-1", b"1", b"99999999", b"3.5", b"nan", b"", b"1e400")[c(8)]
    ls[i] = sep.join(cells)
    return _join(ls)


def _m_drop_header_field(d: bytes, c: Choose) -> bytes:
    ls = _lines(d)
    i = c(min(len(ls), 5))
    cells, sep = _split_cells(ls[i])
    if len(cells) > 1:
        del cells[c(len(cells))]
    ls[i] = sep.join(cells)
    return _join(ls)


def _m_c3d_header_word(d: bytes, c: Choose) -> bytes:
    """A 16-bit word of the C3D header's counts (parameter block, points, analog, first/last frame, scale,
    data start, analog per frame, rate) set to an edge value."""
    if len(d) < 24:
        return d
    i = 2 * c(12)
    v = (0, 1, 2, 0x7FFF, 0x8000, 0xFFFF, c(65536))[c(7)]
    return d[:i] + v.to_bytes(2, "little") + d[i + 2:]


def _m_c3d_param_byte(d: bytes, c: Choose) -> bytes:
    """A byte of the parameter section (name lengths, group ids, offsets, types, dimensions) set to an
    edge value."""
    if len(d) < 516:
        return d
    start = 512 * max(d[0] - 1, 1)
    end = min(len(d), start + 512 * max(d[start + 2] if start + 2 < len(d) else 1, 1))
    if end <= start:
        return d
    i = start + c(end - start)
    return d[:i] + bytes([(0, 1, 7, 8, 0x7F, 0x80, 0xFF, c(256))[c(8)]]) + d[i + 1:]


TEXT_MUTATIONS = (_m_truncate, _m_flip, _m_overwrite, _m_insert, _m_delete_line, _m_duplicate_line, _m_swap_lines,
                  _m_shuffle_frames, _m_cell, _m_cells_column, _m_header_count, _m_drop_header_field)
BINARY_MUTATIONS = (_m_truncate, _m_flip, _m_overwrite, _m_insert)
C3D_MUTATIONS = (*BINARY_MUTATIONS, _m_c3d_header_word, _m_c3d_param_byte)


def mutate(name: str, data: bytes, choose: Choose) -> tuple[bytes, list[str]]:
    """Apply 1-3 mutations to a seed; gzip seeds are mutated either compressed or decompressed."""
    applied: list[str] = []
    gz = name.endswith(".gz")
    inner = gz and choose(4) > 0
    if inner:
        data = gzip.decompress(data)
    binary = name.endswith(".c3d") or (gz and not inner)
    ops = C3D_MUTATIONS if name.endswith(".c3d") else BINARY_MUTATIONS if binary else TEXT_MUTATIONS
    for _ in range(1 + choose(3)):
        op = ops[choose(len(ops))]
        data = op(data, choose)
        applied.append(op.__name__[3:])
    if inner:
        data = gzip.compress(data, mtime=0)
        applied.append("regzip")
    return data, applied


# --- running a case -------------------------------------------------------------------------------------
OUTCOMES = ("passed", "input_error", "reader_timeout", "reader_crash", "bad_message", "unhandled", "hang")
FINDINGS = ("reader_timeout", "reader_crash", "bad_message", "unhandled", "hang")  # each one is kept and printed


class CaseHang(BaseException):
    """The per-case watchdog fired (SIGALRM): the ingest job ran longer than --case-timeout-s."""


def reader_of(name: str) -> str:
    """The reader (and layout) a seed file exercises, from its name."""
    if name.endswith(".c3d"):
        return "c3d"
    if name.endswith(".trc"):
        return "trc"
    return {"wide.csv": "phasespace_csv_wide", "wide.csv.gz": "phasespace_csv_wide_gzip",
            "long.csv": "phasespace_csv_long", "mhad.txt": "phasespace_mhad"}[name]


def run_case(path: Path, out_dir: Path, config_path: Path) -> tuple[str, str | None]:
    """(outcome, detail) of the whole ingest job on one file; outcome in OUTCOMES.

    ``input_error``: an InputError whose message starts with the file name (detail ``positioned`` when it
    names a line, frame, marker or byte offset, else the message); ``reader_timeout`` / ``reader_crash``:
    the C3D reader's child process was stopped or died (an InputError, but a gap in the checks before
    it); ``hang``: the watchdog stopped the case.
    """
    from pipeline.commands.ingest import ingest_file
    from pipeline.errors import InputError

    dst = out_dir / "out.parquet"
    try:
        ingest_file(path, dst, config_path=config_path, marker_set=None)
    except InputError as exc:
        msg = str(exc)
        if not msg.startswith(str(path)):
            return "bad_message", msg
        if "did not finish within" in msg:
            return "reader_timeout", msg
        if " crashed (" in msg or "ended without a result" in msg:
            return "reader_crash", msg
        positioned = (exc.line is not None or exc.frame is not None or exc.marker is not None
                      or "offset" in msg or " byte " in msg)
        return "input_error", "positioned" if positioned else msg
    except CaseHang:
        return "hang", "the ingest job did not finish (watchdog)"
    except Exception as exc:  # noqa: BLE001 - this is what the fuzzer looks for
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        return "unhandled", f"{type(exc).__name__}: {exc} (at {Path(tb.filename).name}:{tb.lineno})"
    finally:
        if dst.exists():
            dst.unlink()
    return "passed", None


class Tally:
    """Outcome counts by seed file, by reader, by mutation kind and by reader x mutation kind."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.per_seed: dict[str, Counter[str]] = defaultdict(Counter)
        self.per_reader: dict[str, Counter[str]] = defaultdict(Counter)
        self.per_mutation: dict[str, Counter[str]] = defaultdict(Counter)
        self.reader_mutation: dict[str, Counter[str]] = defaultdict(Counter)
        self.positioned: Counter[str] = Counter()  # per reader: InputErrors naming a position
        self.unplaced: Counter[str] = Counter()
        self.findings: list[dict[str, object]] = []

    def add(self, name: str, ops: list[str], outcome: str, detail: str | None) -> None:
        reader = reader_of(name)
        self.counts[outcome] += 1
        self.per_seed[name][outcome] += 1
        self.per_reader[reader][outcome] += 1
        for op in set(ops):
            self.per_mutation[op][outcome] += 1
            self.reader_mutation[reader][op] += 1
        if outcome == "input_error":
            if detail == "positioned":
                self.positioned[reader] += 1
            else:
                self.unplaced[str(detail).split(": ", 1)[-1][:60]] += 1

    def as_json(self) -> dict[str, object]:
        def plain(d: dict[str, Counter[str]]) -> dict[str, dict[str, int]]:
            return {k: dict(sorted(v.items())) for k, v in sorted(d.items())}
        return {"counts": dict(self.counts), "per_seed": plain(self.per_seed), "per_reader": plain(self.per_reader),
                "per_mutation": plain(self.per_mutation), "reader_mutation_cases": plain(self.reader_mutation),
                "input_error_positioned_per_reader": dict(self.positioned),
                "whole_file_errors": dict(self.unplaced.most_common(20)), "findings": self.findings}


def _one(k: int, names: list[str], seeds: dict[str, bytes], rng: random.Random, tmp: Path, config_path: Path,
         tally: Tally, seed: int, case_timeout_s: float) -> int:
    """Run case ``k``: mutate a seed, ingest it under the watchdog, count the outcome. Returns 1."""
    name = names[k % len(names)]
    data, ops = mutate(name, seeds[name], rng.randrange)
    case = tmp / "case" / name
    case.parent.mkdir(exist_ok=True)
    case.write_bytes(data)
    t0 = time.monotonic()
    signal.setitimer(signal.ITIMER_REAL, case_timeout_s)
    try:
        outcome, detail = run_case(case, tmp, config_path)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    tally.add(name, ops, outcome, detail)
    if outcome in FINDINGS:
        keep = tmp.parent / f"walklib-fuzz-case-{seed}-{k}-{name}"
        keep.write_bytes(data)
        tally.findings.append({"case": k, "seed_file": name, "reader": reader_of(name), "mutations": ops,
                               "outcome": outcome, "error": detail, "kept": str(keep),
                               "wall_s": round(time.monotonic() - t0, 2)})
        print(f"case {k} ({name}, {'+'.join(ops)}): {outcome}: {detail} [kept {keep}]", flush=True)
    return 1


def _alarm(signum: int, frame: object) -> None:
    raise CaseHang


def merge(files: list[Path]) -> dict[str, object]:
    """One summary of several runs' JSON files (counts added; findings concatenated)."""
    total: dict[str, object] = {"runs": [], "cases": 0, "wall_s": 0.0}
    sums: dict[str, dict[str, Counter[str]]] = defaultdict(lambda: defaultdict(Counter))
    counts: Counter[str] = Counter()
    positioned: Counter[str] = Counter()
    unplaced: Counter[str] = Counter()
    findings: list[object] = []
    for f in files:
        d = json.loads(f.read_text())
        total["runs"].append({"file": f.name, "seed": d.get("seed"), "cases": d["cases"], "asked": d.get("asked"),
                              "wall_s": round(d.get("wall_s", 0.0), 1), "counts": d["counts"]})
        total["cases"] += d["cases"]
        total["wall_s"] += d.get("wall_s", 0.0)
        counts.update(d["counts"])
        for key in ("per_seed", "per_reader", "per_mutation", "reader_mutation_cases"):
            for k, v in d.get(key, {}).items():
                sums[key][k].update(v)
        positioned.update(d.get("input_error_positioned_per_reader", {}))
        unplaced.update(d.get("whole_file_errors", {}))
        findings += d.get("findings", d.get("unhandled", []))
    total["counts"] = dict(counts)
    for key, v in sums.items():
        total[key] = {k: dict(sorted(c.items())) for k, c in sorted(v.items())}
    total["input_error_positioned_per_reader"] = dict(positioned)
    total["whole_file_errors_most_common"] = dict(unplaced.most_common(12))
    total["findings"] = findings
    total["unhandled"] = sum(counts[o] for o in ("unhandled", "bad_message", "hang"))
    total["wall_s"] = round(total["wall_s"], 1)
    return total


def _print_summary(d: dict[str, object], n_seeds: int | None = None) -> None:
    counts = Counter(d["counts"])
    n_err = counts["input_error"]
    placed = sum(d.get("input_error_positioned_per_reader", {}).values())
    over = f" over {n_seeds} seed files" if n_seeds else ""
    print(f"\ncases tried: {d['cases']}{over} ({d['wall_s']:.0f} s)")
    print(f"  raised InputError: {n_err} ({placed} naming a line/frame/marker/byte offset; "
          "the rest are whole-file problems)")
    print(f"  passed (output written): {counts['passed']}")
    print(f"  C3D reader stopped by its timeout / crashed in its child: {counts['reader_timeout']} / "
          f"{counts['reader_crash']}")
    print(f"  InputError not naming the file: {counts['bad_message']}")
    print(f"  unhandled exceptions: {counts['unhandled']}; hangs (watchdog): {counts['hang']}")
    print("  by reader: " + "; ".join(f"{r} {sum(c.values())} ({', '.join(f'{k} {v}' for k, v in c.items())})"
                                     for r, c in d["per_reader"].items()))
    print("  by mutation kind (cases using it): " + ", ".join(f"{m} {sum(c.values())}"
                                                          for m, c in d["per_mutation"].items()))


def write_results_section(summary: dict[str, object], results: Path) -> None:
    """Put ``summary`` (without the long per-seed tables) as the ``fuzz`` section of bench/results.json."""
    data = json.loads(results.read_text()) if results.exists() else {}
    sec = {k: v for k, v in summary.items() if k not in ("per_seed",)}
    sec["source"] = "bench/out/fuzz.json (bench/fuzz_readers.py --merge)"
    sec["load_average"] = list(os.getloadavg())
    data["fuzz"] = sec
    results.write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "fuzz_readers.json")
    ap.add_argument("--shared-data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--c3d-timeout-s", type=float, default=20.0,
                    help="[ingest] c3d_read_timeout_s for the cases (the C3D reader's child process) [s]")
    ap.add_argument("--case-timeout-s", type=float, default=300.0, help="watchdog per case [s]")
    ap.add_argument("--max-memory-gb", type=float, default=4.0,
                    help="address-space limit of the process [GB] (a runaway allocation is a MemoryError, "
                         "not the OOM killer); 0 = none")
    ap.add_argument("--merge", nargs="+", type=Path, default=None,
                    help="merge these runs' JSON files into --out and the 'fuzz' section of --results; run nothing")
    ap.add_argument("--results", type=Path, default=ROOT / "bench" / "results.json")
    ap.add_argument("--note", action="append", default=[], help="with --merge: a line kept in the summary "
                    "(e.g. how a finding was fixed); repeatable")
    args = ap.parse_args()
    if args.merge:
        summary = merge(args.merge)
        summary["notes"] = args.note
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        write_results_section(summary, args.results)
        _print_summary(summary)
        print(f"\nwrote {args.out} and the 'fuzz' section of {args.results}")
        return 1 if summary["unhandled"] else 0
    import warnings

    warnings.simplefilter("ignore")
    if args.max_memory_gb > 0:
        import resource

        lim = int(args.max_memory_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    # the fuzzer tests reading, not durability: skip the fsyncs of the atomic writes, and parse each
    # (unchanging) config / marker-set TOML once instead of on every case; the stage code is unchanged
    os.fsync = lambda fd: None  # type: ignore[assignment]
    import copy
    import functools
    import tomllib

    cached = functools.lru_cache(maxsize=64)(tomllib.loads)
    tomllib.loads = lambda text, **kw: copy.deepcopy(cached(text))  # type: ignore[assignment]
    tomllib.load = lambda fh, **kw: tomllib.loads(fh.read().decode())  # type: ignore[assignment]

    def _stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, _stop)  # a stopped run still prints and writes what it tried
    signal.signal(signal.SIGALRM, _alarm)
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="walklib-fuzz-") as td:
        tmp = Path(td)
        # the pipeline config with the fuzzer's C3D timeout; marker sets stay those of configs/
        src_cfg = ROOT / "configs" / "pipeline.toml"
        text = src_cfg.read_text()
        key = "c3d_read_timeout_s = "
        i = text.index(key) + len(key)
        j = text.index(" ", i)
        (tmp / "configs").mkdir()
        config_path = tmp / "configs" / "pipeline.toml"
        config_path.write_text(text[:i] + f"{args.c3d_timeout_s:g}" + text[j:])
        (tmp / "configs" / "markers").symlink_to(ROOT / "configs" / "markers")
        seeds = build_seeds(tmp / "seeds", args.shared_data)
        names = sorted(seeds)
        tally = Tally()
        t0 = time.monotonic()
        tried = 0
        try:
            for k in range(args.cases):
                tried += _one(k, names, seeds, rng, tmp, config_path, tally, args.seed, args.case_timeout_s)
                if tried % 250 == 0:
                    print(f"{tried} cases: {dict(tally.counts)} ({time.monotonic() - t0:.0f} s)", flush=True)
        except KeyboardInterrupt:
            print(f"stopped after {tried} cases", flush=True)
        wall = time.monotonic() - t0
    out = {"cases": tried, "asked": args.cases, "seed": args.seed, "wall_s": wall, "seed_files": names,
           "readers": {n: reader_of(n) for n in names}, "c3d_timeout_s": args.c3d_timeout_s, **tally.as_json()}
    _print_summary({**out, "per_reader": out["per_reader"], "per_mutation": out["per_mutation"]}, len(names))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    bad = sum(tally.counts[o] for o in ("unhandled", "bad_message", "hang"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
