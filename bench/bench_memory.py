"""Peak memory of building the library at two (or more) sizes: it streams one sample at a time, so the
peak must not grow ~linearly with the number of samples N.

    .venv/bin/python bench/bench_memory.py [--sizes 20 200] [--rows N --synthetic] [--json PATH]

The samples are copies of a real sample Parquet (the first of processed/samples/, else a synthetic
contract-shaped one as tests/test_library.py makes), each with perturbed joint angles and walking
parameters, and a passing verify JSON. Each size is built in a fresh Python process; the figures are its
peak resident set (``ru_maxrss``) above the RSS after the imports, and pyarrow's pool peak. Prints a
table and writes bench/out/memory.json.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
JOINTS = [f"{j}_{s}" for s in "lr" for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch",
                                             "ankle_roll")]


def _template(rows: int | None, synthetic: bool) -> tuple[pd.DataFrame, dict, str]:
    """(sample frame, its metadata, where it came from)."""
    from pipeline.io.artifacts import read_parquet

    real = sorted((ROOT / "processed" / "samples").glob("*.parquet"))
    if real and not synthetic:
        df, meta = read_parquet(real[0])
        if rows:
            df = df.iloc[:rows].reset_index(drop=True)
        return df, dict(meta), f"processed/samples/{real[0].name}"
    n = rows or 17_500
    t = np.arange(n) * 1e-3
    df = pd.DataFrame({"time_s": t})
    for k, j in enumerate(JOINTS):
        df[j] = 0.1 * np.sin(2 * np.pi * t / 1.2 + k)
    df["phase"] = np.where(t < 1.0, "squat", "steady")
    df["support"] = np.where(np.arange(n) % 600 < 200, "double", "left")
    for c in ("com_x_m", "com_y_m", "com_z_m", "zmp_x_m", "zmp_y_m"):
        df[c] = 0.0
    meta = {"robot": {"name": "gorobot2"}, "source_sha256": "ab" * 32, "body": {"height_m": 1.75},
            "params": {"step_length_m": 0.2, "step_height_m": 0.03, "period_s": 1.2, "speed_mps": 0.2 / 1.2,
                       "duty_ratio": 1.0}}
    return df, meta, f"synthetic ({n} rows)"


def make_samples(work: Path, n: int, df: pd.DataFrame, meta: dict) -> Path:
    """work/samples/s<i>.parquet and work/verified_all/s<i>.json for i < n."""
    from pipeline.io.artifacts import sha256_file, write_json, write_parquet

    rng = np.random.default_rng(0)
    joints = [c for c in JOINTS if c in df.columns]
    for i in range(n):
        sid = f"s{i:06d}"
        d = df.copy()
        d[joints] = d[joints].to_numpy() + rng.normal(0.0, 1e-4, size=(1, len(joints)))
        m = json.loads(json.dumps(meta, default=str))
        k = 1.0 + 0.3 * rng.uniform(-1, 1)
        p = m["params"]
        p["step_length_m"] *= k
        p["speed_mps"] = p["step_length_m"] / p["period_s"]
        m["source_trial"] = sid
        sp = work / "samples" / f"{sid}.parquet"
        write_parquet(d, sp, m)
        write_json({"passed": True, "fell": False, "reason": "ok", "by_friction": {"0.8": {"passed": True}},
                    "sample": {"file": f"../samples/{sid}.parquet", "sha256": sha256_file(sp)}},
                   work / "verified_all" / f"{sid}.json")
    return work / "verified_all"


def child(verified: Path, output: Path) -> None:
    """Build one library in this process and print its memory figures as JSON."""
    import pyarrow as pa

    from pipeline import library

    base_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    res = library.build_library(library.collect_entries(verified), output, cfg=library.LibraryConfig(),
                                config_sha256=None)
    wall = time.perf_counter() - t0
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"n_samples": len(res.accepted), "n_rejected": len(res.rejected), "wall_s": wall,
                      "rss_after_imports_bytes": base_kib * 1024, "peak_rss_bytes": peak_kib * 1024,
                      "peak_growth_bytes": (peak_kib - base_kib) * 1024,
                      "arrow_pool_peak_bytes": pa.default_memory_pool().max_memory()}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 200])
    ap.add_argument("--rows", type=int, default=None, help="rows per sample (default: the template's)")
    ap.add_argument("--synthetic", action="store_true", help="a synthetic template, not processed/samples")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "memory.json")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp dir, removed)")
    ap.add_argument("--child", nargs=2, type=Path, metavar=("VERIFIED", "OUTPUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return 0
    work = args.work or Path(tempfile.mkdtemp(prefix="walklib-mem-"))
    try:
        df, meta, source = _template(args.rows, args.synthetic)
        per_sample = int(df.memory_usage(deep=True).sum())
        sizes = sorted(args.sizes)
        allv = make_samples(work, sizes[-1], df, meta)
        runs = []
        for n in sizes:
            vd = work / f"verified_{n}"
            vd.mkdir(parents=True, exist_ok=True)
            for f in sorted(allv.glob("*.json"))[:n]:
                shutil.copy(f, vd / f.name)
            out = subprocess.run([sys.executable, __file__, "--child", str(vd), str(work / f"library_{n}")],
                                 check=True, capture_output=True, text=True, cwd=ROOT).stdout
            runs.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    a, b = runs[0], runs[-1]
    linear = (b["n_samples"] - a["n_samples"]) * per_sample
    growth = b["peak_growth_bytes"] - a["peak_growth_bytes"]
    res = {"template": source, "rows_per_sample": len(df), "sample_in_memory_bytes": per_sample, "runs": runs,
           "growth_bytes": growth, "linear_growth_bytes": linear,
           "growth_share_of_linear": growth / linear if linear else None}
    print(f"library build, template {source}: {len(df)} rows = {per_sample / 1e6:.1f} MB per sample in memory")
    print(f"{'N':>6} {'build s':>8} {'peak RSS MB':>12} {'above imports MB':>17} {'arrow pool MB':>14}")
    for r in runs:
        print(f"{r['n_samples']:>6} {r['wall_s']:>8.1f} {r['peak_rss_bytes'] / 1e6:>12.1f} "
              f"{r['peak_growth_bytes'] / 1e6:>17.1f} {r['arrow_pool_peak_bytes'] / 1e6:>14.1f}")
    print(f"peak growth {a['n_samples']} -> {b['n_samples']}: {growth / 1e6:.1f} MB; holding every sample would add "
          f"{linear / 1e6:.0f} MB (ratio {res['growth_share_of_linear']:.3f})")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
