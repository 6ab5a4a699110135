"""Gap-filling benchmark on real gap-free marker data: RMS error [mm] per method and gap length.

Artificial gaps of 50, 100, 200 and 500 ms are cut into each lower-body marker (several seeded
positions per marker, one gap at a time, every other marker intact) of

- ``../shared/data/opensim-core/markers_walk.trc`` (no gaps; 100 Hz), and
- the complete stretches (every selected marker seen) of
  ``../shared/data/nimblephysics/camargo_levelground_ccw_fast_01_01.trc`` (200 Hz),

then filled with each method of ``pipeline.clean.fill_gaps`` (``linear``, ``pchip`` and ``spline``
(the two kinds of cubic behind fill code 2), ``rigid``, and ``auto``, the stage's policy as configured) and compared with the measured samples that were cut out. ``rigid``
is scored only where the segment has enough partners; the other methods are scored on the same cases in
that row group so the comparison is like with like. A third group holds the markers with exactly two
segment partners, where ``auto`` uses the two-partner fill (``pipeline.clean.fill_pair``) for long gaps.

Run: ``.venv/bin/python bench/bench_gapfill.py`` (prints the table, writes bench/out/gapfill.json and
bench/out/gapfill.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.clean import CleanConfig, fill_gaps, partners_of  # noqa: E402
from pipeline.config import load_section  # noqa: E402
from pipeline.io.markersets import load_marker_set, output_names  # noqa: E402
from pipeline.io.trc import read_trc  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
GAPS_MS = (50, 100, 200, 500)
#: label -> (method of fill_gaps, cubic_kind): "pchip" and "spline" are the two kinds behind fill code 2
METHODS = {"linear": ("linear", None), "pchip": ("pchip", "pchip"), "spline": ("pchip", "spline"),
           "rigid": ("rigid", None), "auto": ("auto", None)}

#: the lower-body segments the benchmark scores (marker sets also assign trunk, arm and virtual points)
LOWER_BODY = ("pelvis", "thigh_l", "thigh_r", "shank_l", "shank_r", "foot_l", "foot_r")
_UNIT_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
#: case groups: every marker; markers the Kabsch filler can take; markers with exactly two partners
GROUPS = {"all": "all", "rigid": "with >= 3 segment partners", "pair": "with 2 segment partners"}


def load_lower_body(path: Path, marker_set: str) -> tuple[float, list[str], np.ndarray, dict[str, list[str]]]:
    """A TRC file's lower-body markers through ingest's reader and marker set.

    Returns:
        rate [Hz], output marker names, (N, M, 3) positions [m] (source axes: the fillers do not care),
        segment -> markers from the marker set.
    """
    raw = read_trc(path)
    mset = load_marker_set(marker_set)
    names, _ = output_names(list(raw.labels), mset, label_kind="name")
    seg_of = mset.segments
    keep = [j for j, n in enumerate(names) if n is not None and seg_of.get(n) in LOWER_BODY]
    kept = [str(names[j]) for j in keep]
    segments: dict[str, list[str]] = {}
    for n in kept:
        segments.setdefault(seg_of[n], []).append(n)
    assert raw.nominal_rate_hz is not None
    return float(raw.nominal_rate_hz), kept, raw.positions[:, keep] * _UNIT_M[raw.units], segments


def complete_stretches(pos: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    """Stretches where every marker is seen, at least ``min_frames`` long."""
    ok = np.isfinite(pos).all(axis=(1, 2))
    edges = np.flatnonzero(np.diff(np.concatenate(([0], ok.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= min_frames]


def bench_dataset(
    name: str, rate: float, labels: list[str], pos: np.ndarray, segments: dict[str, list[str]],
    stretches: list[tuple[int, int]], cfg: CleanConfig, *, per_marker: int, seed: int,
) -> dict[str, dict[str, list[float]]]:
    """Squared errors [m^2] of every filled frame, by method and gap length, plus case bookkeeping."""
    rng = np.random.default_rng(seed)
    margin = int(round(0.3 * rate))  # room for the pchip knots and the rigid fit window
    # errs[group][method][gap_ms] -> list of squared errors; group "all" or "rigid-capable"
    errs: dict[str, dict[str, dict[int, list[float]]]] = {
        g: {m: {L: [] for L in GAPS_MS} for m in METHODS} for g in GROUPS}
    cases = {g: {L: 0 for L in GAPS_MS} for g in GROUPS}
    n_partners = {m: len(v) for m, v in partners_of(segments, labels).items()}
    for gap_ms in GAPS_MS:
        n_gap = int(round(gap_ms * 1e-3 * rate))
        for j, marker in enumerate(labels):
            for _ in range(per_marker):
                usable = [(a, b) for a, b in stretches if b - a >= n_gap + 2 * margin]
                a, b = usable[rng.integers(len(usable))]
                start = int(rng.integers(a + margin, b - margin - n_gap + 1))
                stop = start + n_gap
                seg = pos[a:b].copy()
                truth = seg[start - a:stop - a, j].copy()
                seg[start - a:stop - a, j] = np.nan
                got = {}
                for label, (method, kind) in METHODS.items():
                    c = dataclasses.replace(cfg, cubic_kind=kind) if kind else cfg
                    filled, _, _, _ = fill_gaps(seg, rate, labels, segments, c, method=method)
                    got[label] = filled[start - a:stop - a, j]
                rigid_ok = bool(np.isfinite(got["rigid"]).all())
                groups = ["all"] + (["rigid"] if rigid_ok else []) + (["pair"] if n_partners[marker] == 2 else [])
                for g in groups:
                    cases[g][gap_ms] += 1
                    for method in METHODS:
                        if g != "rigid" and method == "rigid":
                            continue
                        e2 = np.sum((got[method] - truth) ** 2, axis=1)
                        errs[g][method][gap_ms].extend(e2.tolist())
    out: dict[str, object] = {"dataset": name, "rate_hz": rate, "n_markers": len(labels), "cases": cases,
                              "rms_mm": {}}
    rms: dict[str, dict[str, dict[str, float | None]]] = {}
    for g, by_m in errs.items():
        rms[g] = {}
        for method, by_l in by_m.items():
            vals = {str(L): (float(np.sqrt(np.mean(v))) * 1e3 if v else None) for L, v in by_l.items()}
            if any(x is not None for x in vals.values()):
                rms[g][method] = vals
    out["rms_mm"] = rms
    return out  # type: ignore[return-value]


def markdown(results: list[dict]) -> str:
    """The README table: one row per dataset, case group and method; one column per gap length."""
    head = "| data | markers (cases per gap) | method | " + " | ".join(f"{L} ms" for L in GAPS_MS) + " |"
    lines = [head, "|" + "---|" * (3 + len(GAPS_MS))]
    for r in results:
        for g, label in GROUPS.items():
            if not r["cases"][g][str(GAPS_MS[0])]:
                continue
            n = r["cases"][g][str(GAPS_MS[0])]
            for method, vals in r["rms_mm"][g].items():
                cells = " | ".join("-" if vals[str(L)] is None else f"{vals[str(L)]:.1f}" for L in GAPS_MS)
                lines.append(f"| {r['dataset']} | {label} ({n}) | {method} | {cells} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-marker", type=int, default=6, help="gap positions per marker and gap length")
    ap.add_argument("--seed", type=int, default=20260101)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out")
    args = ap.parse_args()
    base = load_section(None, "clean", CleanConfig)
    # the benchmark scores the fillers themselves: no length limit
    cfg = dataclasses.replace(base, max_gap_s=10.0, rigid_max_gap_s=10.0)
    results = []

    rate, names, p, segments = load_lower_body(DATA / "opensim-core" / "markers_walk.trc", "opensim_rajagopal")
    results.append(bench_dataset("markers_walk.trc", rate, names, p, segments,
                                 complete_stretches(p, p.shape[0] // 2), cfg,
                                 per_marker=args.per_marker, seed=args.seed))
    rate, names, p, segments = load_lower_body(
        DATA / "nimblephysics" / "camargo_levelground_ccw_fast_01_01.trc", "camargo")
    results.append(bench_dataset("camargo_levelground_ccw_fast_01_01.trc", rate, names, p, segments,
                                 complete_stretches(p, int(2 * rate)), cfg,
                                 per_marker=args.per_marker, seed=args.seed + 1))

    results = json.loads(json.dumps(results))  # int keys -> str, as written
    table = markdown(results)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    payload = {"gaps_ms": list(GAPS_MS), "per_marker": args.per_marker, "seed": args.seed,
               "config": dataclasses.asdict(cfg), "results": results}
    (args.out / "gapfill.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    (args.out / "gapfill.md").write_text(table)


if __name__ == "__main__":
    main()
