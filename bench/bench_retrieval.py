"""Retrieval latency: ``pipeline.retrieval.RetrievalIndex.query`` (exact bounded S_ret top k with the paper's
body tie-break) against generated index tables of 10^2..10^6 rows, beside the pre-issue-8 whole-table ranking
and a straightforward pandas implementation, all in the same run.

    .venv/bin/python bench/bench_retrieval.py [--sizes 100 1000 10000 100000 1000000] [--top 10]

Per size, median and p99 latency [us] of
  query    RetrievalIndex.query(target, k)            (built once per table: build_ms)
  wrapper  pipeline.library.query(frame, target, ...)  (the cached index + the result DataFrame)
  old      s_ret + body_distance + rank_with_ties over every row (library.query before issue 8, without
           its DataFrame)
  pandas   S_ret as pandas column arithmetic, sort_values, head (no tie-break)
ratio = pandas / query. Every size also checks that query's ranking equals old's (rows, order, S_ret and
body distances exactly) for 200 targets, and its best S_ret equals pandas' best. Target: query under 100 us
median at 10^5 rows (issue 8). Prints a table, writes bench/out/retrieval.json and the ``retrieval``
section of bench/results.json (the format of bench/run_all.py).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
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


def old_ranking(cols: dict[str, np.ndarray], target, w, tol: float, k: int):  # type: ignore[no-untyped-def]
    """pipeline.library.query's ranking before issue 8 (s_ret, body_distance, rank_with_ties on every row)."""
    from pipeline import similarity

    score = similarity.s_ret(cols["step_length_m"], cols["period_s"], cols["speed_mps"],
                             target_step_length_m=target.step_length_m, target_period_s=target.period_s,
                             target_speed_mps=target.speed_mps, weights=w)
    dist = similarity.body_distance({k_: v for k_, v in cols.items() if k_ in similarity.BODY_FEATURES}, dict(target.body))
    order = similarity.rank_with_ties(score, dist, tie_tolerance=tol, top_k=k)
    return order, score[order], dist[order]


def _time(fn, reps: int) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """(wall, CPU) microseconds of each of ``reps`` calls fn(i). On a shared machine the wall time includes
    waiting for a core (the p99 is then a scheduler time slice); the thread's CPU time does not."""
    fn(0)
    wall, cpu = np.empty(reps), np.empty(reps)
    for i in range(reps):
        c = time.thread_time()
        a = time.perf_counter()
        fn(i)
        wall[i] = time.perf_counter() - a
        cpu[i] = time.thread_time() - c
    return wall * 1e6, cpu * 1e6


def _stats(us: np.ndarray) -> tuple[float, float]:
    return float(np.median(us)), float(np.percentile(us, 99))


def write_results_section(name: str, data: dict[str, object]) -> None:
    """Put ``data`` as section ``name`` of bench/results.json, in bench/run_all.py's format (atomic replace)."""
    sys.path.insert(0, str(ROOT / "bench"))
    import run_all

    results = ROOT / "bench" / "results.json"
    merged = run_all.merge_sections({name: data})[name]
    merged["source"] = f"bench/out/{name}.json (bench/bench_{name}.py)"
    merged["load_average"] = list(os.getloadavg())
    doc = json.loads(results.read_text()) if results.exists() else {}
    doc[name] = merged
    tmp = results.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, results)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "retrieval.json")
    ap.add_argument("--no-results", action="store_true", help="do not write bench/results.json")
    args = ap.parse_args()

    from pipeline import library, retrieval, similarity

    cfg = library.LibraryConfig()
    w, tol, k = cfg.weights, cfg.tie_tolerance, args.top
    rng = np.random.default_rng(1)
    load0 = os.getloadavg()
    rows = []
    print("wall-clock median / p99 [us] (CPU median in brackets)")
    print(f"{'rows':>9s} {'build ms':>9s} {'query':>22s} {'wrapper':>24s} {'old':>26s} {'pandas':>30s} "
          f"{'pandas/query':>12s}  exact")
    for n in args.sizes:
        df = generated_index(n)
        reps = 2000
        slow_reps = int(np.clip(2e7 / n, 10, 2000))
        tg = list(zip(rng.uniform(0.08, 0.25, reps + 1), rng.uniform(0.8, 7.0, reps + 1), strict=True))
        targets = [library.Target(step_length_m=float(l), period_s=float(t), speed_mps=float(l / t),
                                  body={"height_m": 1.75}) for l, t in tg]
        b0 = time.perf_counter()
        ri = retrieval.RetrievalIndex(df, weights=w, tie_tolerance=tol)
        build_ms = (time.perf_counter() - b0) * 1e3
        cols = {c: df[c].to_numpy() for c in ("step_length_m", "period_s", "speed_mps", *similarity.BODY_FEATURES)
                if c in df.columns}
        # exactness: the same rows, order, S_ret and distances as the old whole-table ranking; best = pandas' best
        exact = 0
        n_check = 200 if n <= 100_000 else 40
        for i in range(n_check):
            got = ri.query(targets[i], k)
            order, score, dist = old_ranking(cols, targets[i], w, tol, k)
            exact += int(np.array_equal(got.positions, order) and np.array_equal(got.s_ret, score)
                         and np.array_equal(got.body_distance, dist))
        # pandas' best S_ret (w_i / (1 + d_i): the same value to rounding) is the table's best; query's first row
        # is the tie-break's pick among the rows within the tolerance of it
        best_agree = all(
            abs(ri.scores(targets[i]).max() - pandas_ranking(df, targets[i].step_length_m, targets[i].period_s,
                                                             targets[i].speed_mps, w, 1)["s_ret"].iloc[0]) < 1e-12
            and ri.scores(targets[i]).max() - ri.query(targets[i], 1).s_ret[0] <= tol
            for i in range(10))
        q_us = _time(lambda i: ri.query(targets[i], k), reps)
        library.query(df, targets[0], weights=w, tie_tolerance=tol, top_k=k)  # builds the cached index
        wr_us = _time(lambda i: library.query(df, targets[i], weights=w, tie_tolerance=tol, top_k=k), min(reps, 500))
        o_us = _time(lambda i: old_ranking(cols, targets[i], w, tol, k), slow_reps)
        p_us = _time(lambda i: pandas_ranking(df, targets[i].step_length_m, targets[i].period_s,
                                              targets[i].speed_mps, w, k), max(slow_reps // 4, 10))
        r = {"rows": n, "reps": reps, "build_ms": build_ms, "top_k": k,
             "exact_share": exact / n_check, "exact_checked": n_check, "best_equals_pandas": best_agree}
        for name, (wall, cpu) in (("query", q_us), ("wrapper", wr_us), ("old", o_us), ("pandas", p_us)):
            r[f"{name}_median_us"], r[f"{name}_p99_us"] = _stats(wall)
            r[f"{name}_cpu_median_us"], r[f"{name}_cpu_p99_us"] = _stats(cpu)
        r["ratio_pandas_over_query"] = r["pandas_median_us"] / r["query_median_us"]
        r["ratio_old_over_query"] = r["old_median_us"] / r["query_median_us"]
        r["ratio_pandas_over_query_cpu"] = r["pandas_cpu_median_us"] / r["query_cpu_median_us"]
        rows.append(r)
        def cell(name: str) -> str:
            return (f"{r[name + '_median_us']:.0f} / {r[name + '_p99_us']:.0f} ({r[name + '_cpu_median_us']:.0f})")

        print(f"{n:>9d} {build_ms:9.1f} {cell('query'):>22s} {cell('wrapper'):>24s} {cell('old'):>26s} "
              f"{cell('pandas'):>30s} {r['ratio_pandas_over_query']:12.0f}  {exact}/{n_check}"
              f"{'' if best_agree else ' (best != pandas!)'}", flush=True)
    load1 = os.getloadavg()
    summary: dict[str, object] = {"target_us_at_1e5": TARGET_US_AT_1E5, "top_k": k, "load_average_start": list(load0),
                                  "load_average_end": list(load1),
                                  "all_exact": all(r["exact_share"] == 1.0 and r["best_equals_pandas"] for r in rows)}
    at = next((r for r in rows if r["rows"] == 100_000), None)
    if at:
        summary.update(query_median_us_at_1e5=at["query_median_us"], query_p99_us_at_1e5=at["query_p99_us"],
                       query_cpu_median_us_at_1e5=at["query_cpu_median_us"],
                       met=at["query_median_us"] < TARGET_US_AT_1E5,
                       met_cpu=at["query_cpu_median_us"] < TARGET_US_AT_1E5,
                       ratio_pandas_over_query_at_1e5=at["ratio_pandas_over_query"])
        print(f"target < {TARGET_US_AT_1E5:.0f} us median at 1e5: query {at['query_median_us']:.0f} us wall "
              f"({'met' if summary['met'] else 'NOT met'}), {at['query_cpu_median_us']:.0f} us CPU; pandas {at['pandas_median_us']:.0f} us "
              f"= {at['ratio_pandas_over_query']:.0f}x; load average {load0[0]:.2f} -> {load1[0]:.2f} (2 cores)")
    data = {"rows": rows, "summary": summary}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    if not args.no_results:
        write_results_section("retrieval", data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
