"""Retrieval latency: ``pipeline.library.query`` (S_ret ranking, body tie-break, top k) against generated
index tables of 10^2..10^6 rows, beside a straightforward pandas implementation of the same ranking.

    .venv/bin/python bench/bench_retrieval.py [--sizes 100 1000 10000 100000 1000000] [--top 10]

Figures per size: median and p99 latency [us] of query(), of its numpy core (s_ret + rank_with_ties on
columns already extracted) and of the pandas baseline; ratio = pandas / query. Target: query under
100 us at 10^5 rows (issue 8). Prints a table and writes bench/out/retrieval.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
TARGET_US_AT_1E5 = 100.0


def generated_index(n: int, seed: int = 0) -> pd.DataFrame:
    """An index table of n rows with the library's columns and plausible walking parameters."""
    from pipeline import library

    rng = np.random.default_rng(seed)
    cols: dict[str, object] = {}
    for c, typ in library.INDEX_TYPES.items():
        if str(typ) == "string":
            cols[c] = np.char.add(c[:3] + "_", np.arange(n).astype(str)).astype(object) if c == "sample_id" else "x"
        elif str(typ) == "int64":
            cols[c] = rng.integers(1000, 40000, n)
        else:
            cols[c] = rng.uniform(0.5, 1.5, n)
    df = pd.DataFrame(cols)
    df["step_length_m"] = rng.uniform(0.05, 0.30, n)
    df["period_s"] = rng.uniform(0.6, 8.0, n)
    df["speed_mps"] = df["step_length_m"] / df["period_s"]
    df["height_m"] = rng.uniform(1.5, 1.95, n)
    return df


def pandas_ranking(df: pd.DataFrame, l: float, t: float, v: float, w: tuple[float, float, float], k: int) -> pd.DataFrame:
    """The baseline: S_ret as pandas column arithmetic, then sort_values and head."""
    s = (w[0] / (1 + (df["step_length_m"] - l).abs() / df["step_length_m"])
         + w[1] / (1 + (df["period_s"] - t).abs() / df["period_s"])
         + w[2] / (1 + (df["speed_mps"] - v).abs() / df["speed_mps"]))
    return df.assign(s_ret=s).sort_values("s_ret", ascending=False, kind="stable").head(k)


def _time(fn, reps: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    fn(0)
    out = np.empty(reps)
    for i in range(reps):
        a = time.perf_counter()
        fn(i)
        out[i] = time.perf_counter() - a
    return out * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "retrieval.json")
    args = ap.parse_args()

    from pipeline import library, similarity

    cfg = library.LibraryConfig()
    w = cfg.weights
    rng = np.random.default_rng(1)
    rows = []
    for n in args.sizes:
        df = generated_index(n)
        reps = int(np.clip(2e7 / n, 20, 2000)) if n >= 1000 else 2000
        tg = [(float(l), float(t)) for l, t in zip(rng.uniform(0.08, 0.25, reps + 1), rng.uniform(0.8, 7.0, reps + 1), strict=True)]
        targets = [library.Target(step_length_m=l, period_s=t, speed_mps=l / t, body={"height_m": 1.75}) for l, t in tg]
        agree = 0
        for i in range(min(reps, 20)):
            q = library.query(df, targets[i], weights=w, tie_tolerance=0.0, top_k=1)
            b = pandas_ranking(df, targets[i].step_length_m, targets[i].period_s, targets[i].speed_mps, w, 1)
            agree += int(q["sample_id"].iloc[0] == b["sample_id"].iloc[0])
        q_us = _time(lambda i: library.query(df, targets[i], weights=w, tie_tolerance=cfg.tie_tolerance,
                                             top_k=args.top), reps)
        lj, tj, vj = (df[c].to_numpy() for c in ("step_length_m", "period_s", "speed_mps"))
        hj = df["height_m"].to_numpy()

        def core(i: int) -> None:
            tt = targets[i]
            s = similarity.s_ret(lj, tj, vj, target_step_length_m=tt.step_length_m, target_period_s=tt.period_s,
                                 target_speed_mps=tt.speed_mps, weights=w)
            d = similarity.body_distance({"height_m": hj}, {"height_m": 1.75})
            similarity.rank_with_ties(s, d, tie_tolerance=cfg.tie_tolerance, top_k=args.top)

        c_us = _time(core, reps)
        p_us = _time(lambda i: pandas_ranking(df, targets[i].step_length_m, targets[i].period_s,
                                              targets[i].speed_mps, w, args.top), max(reps // 4, 10))
        rows.append({
            "rows": n, "reps": reps,
            "query_median_us": float(np.median(q_us)), "query_p99_us": float(np.percentile(q_us, 99)),
            "core_median_us": float(np.median(c_us)), "core_p99_us": float(np.percentile(c_us, 99)),
            "pandas_median_us": float(np.median(p_us)), "pandas_p99_us": float(np.percentile(p_us, 99)),
            "ratio_pandas_over_query": float(np.median(p_us) / np.median(q_us)),
            "top1_agreement": agree / min(reps, 20),
        })
        r = rows[-1]
        print(f"{n:>9} rows: query {r['query_median_us']:>10.1f} us (p99 {r['query_p99_us']:>10.1f})  core "
              f"{r['core_median_us']:>9.1f} us  pandas {r['pandas_median_us']:>10.1f} us (p99 {r['pandas_p99_us']:>10.1f})"
              f"  pandas/query {r['ratio_pandas_over_query']:>5.1f}x  top-1 agree {r['top1_agreement']:.0%}", flush=True)
    at = next((r for r in rows if r["rows"] == 100_000), None)
    summary = {"target_us_at_1e5": TARGET_US_AT_1E5, "top_k": args.top}
    if at:
        summary.update(query_median_us_at_1e5=at["query_median_us"], core_median_us_at_1e5=at["core_median_us"],
                       met=at["query_median_us"] < TARGET_US_AT_1E5,
                       over_target_factor=at["query_median_us"] / TARGET_US_AT_1E5)
        print(f"target < {TARGET_US_AT_1E5:.0f} us at 1e5: query {at['query_median_us']:.0f} us "
              f"({summary['over_target_factor']:.1f}x the target); numpy core {at['core_median_us']:.0f} us")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"rows": rows, "summary": summary}, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
