"""Run every benchmark in bench/ and gather their figures into bench/results.json.

Each `bench/bench_*.py` prints its own table and writes `bench/out/<name>.json`; this runner runs them
one after another (the machine has 2 cores: never in parallel), then merges the JSON files, one section
per benchmark, with the machine they ran on.

    .venv/bin/python bench/run_all.py [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="benchmark names (bench_<name>.py)")
    ap.add_argument("--merge-only", action="store_true", help="run nothing: merge bench/out/*.json as they are")
    args = ap.parse_args()
    scripts = sorted(HERE.glob("bench_*.py"))
    if args.only:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in args.only]
    if args.merge_only:
        scripts = []
    OUT.mkdir(exist_ok=True)
    failed = []
    timings = {}
    for script in scripts:
        print(f"\n=== {script.name} ===", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(script)], cwd=HERE.parent)
        timings[script.stem] = round(time.perf_counter() - t0, 1)
        if rc != 0:
            failed.append(script.name)
    results: dict[str, object] = {
        "machine": {"cpu_count": os.cpu_count(), "cpu_model": cpu_model(), "platform": platform.platform(),
                    "python": platform.python_version(), "processor": platform.processor(),
                    "load_average": list(os.getloadavg())},
        "wall_s": timings,
    }
    outputs: dict[str, object] = {}
    for f in sorted(OUT.glob("*.json")):
        try:
            outputs[f.stem] = json.loads(f.read_text())
        except json.JSONDecodeError:
            outputs[f.stem] = {"error": "unreadable"}
    results.update(merge_sections(outputs))
    (HERE / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True, default=str) + "\n")
    print_table(results)
    print(f"\nwrote {HERE / 'results.json'}; failed: {failed or 'none'}")
    return 1 if failed else 0


# issue 8's sections: name -> the bench/out/<stem>.json files that feed it (first found wins)
SECTIONS = {
    "stages": ("stages",),
    "retrieval": ("retrieval",),
    "follower": ("follower", "bench_follower"),
    "verify": ("verify",),
    "ik": ("ik",),
    "memory": ("memory",),
    "fuzz": ("fuzz",),
}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _get(d: object, *keys: str) -> object:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def summarise(name: str, data: dict) -> dict[str, object] | None:  # noqa: PLR0911 - one branch per section
    """The headline figure of a section, its baseline (measured in the same run) and the ratio."""
    if name == "stages":
        st = data.get("stages") or {}
        rows = {k: {"frames_per_s": v.get("frames_per_s"), "x_real_time": v.get("x_real_time")} for k, v in st.items()}
        full = data.get("full") or {}
        slow = min(rows, key=lambda k: rows[k]["frames_per_s"] or float("inf")) if rows else None
        return {"figure": f"capture frames/s of the slowest stage ({slow})", "per_stage": rows,
                "value": rows[slow]["frames_per_s"] if slow else None,
                "baseline": "the capture's rate (frames per second of real time)", "baseline_value": data.get("rate_hz"),
                "ratio": rows[slow]["x_real_time"] if slow else None, "build_library_wall_s": full.get("wall_s"),
                "build_library_target_s": full.get("target_s", 900), "build_library_met": full.get("met")}
    if name == "retrieval":
        sm = data.get("summary") or {}
        at = next((r for r in data.get("rows", []) if r.get("rows") == 100_000), {})
        return {"figure": "query() median latency at 1e5 rows [us]", "value": at.get("query_median_us"),
                "p99_us": at.get("query_p99_us"), "baseline": "pandas S_ret column arithmetic + sort_values",
                "baseline_value": at.get("pandas_median_us"), "ratio": at.get("ratio_pandas_over_query"),
                "target": f"< {sm.get('target_us_at_1e5', 100)} us", "met": sm.get("met")}
    if name == "follower":
        mean = data.get("online_per_frame_mean_ms")
        budget = data.get("frame_budget_ms")
        share = mean / budget if isinstance(mean, (int, float)) and budget else None
        return {"figure": "online cost per capture frame, mean [ms]", "value": mean,
                "baseline": "the frame budget at the capture rate [ms]", "baseline_value": budget,
                "ratio": share, "target": "< 5 % of the budget", "met": share is not None and share < 0.05,
                "decision_median_ms": data.get("decision_median_ms")}
    if name == "verify":
        sm = data.get("summary") or {}
        v = sm.get("realtime_factor_per_core")
        return {"figure": "simulated seconds per wall second per core", "value": v,
                "baseline": "real time (1 simulated s per wall s)", "baseline_value": 1.0, "ratio": v,
                "per_cpu_s": sm.get("realtime_factor_per_cpu_s"), "target": ">= 10x",
                "met": isinstance(v, (int, float)) and v >= 10}
    if name == "ik":
        return {"figure": "analytic leg IK solves/s (both legs of a pose; one per call / batched)",
                "value": data.get("analytic_single_solves_per_s"), "batched": data.get("analytic_batched_solves_per_s"),
                "baseline": "scipy least_squares on the FK, same targets", "baseline_value": data.get("numerical_solves_per_s"),
                "ratio": data.get("ratio_single"), "ratio_batched": data.get("ratio_batched"),
                "agreement": data.get("agreement_share_within_1e-4_rad")}
    if name == "memory":
        runs = data.get("runs") or []
        return {"figure": "peak RSS growth building the library [MB]",
                "value": {r["n_samples"]: r["peak_growth_bytes"] / 1e6 for r in runs},
                "baseline": "holding every sample in memory (linear growth)",
                "baseline_value": (data.get("linear_growth_bytes") or 0) / 1e6, "ratio": data.get("growth_share_of_linear")}
    if name == "fuzz":
        return {"figure": "mutated reader inputs tried (bench/fuzz_readers.py)", "value": data.get("cases"),
                "unhandled": data.get("unhandled"), "target": ">= 10,000 cases, 0 unhandled",
                "met": (data.get("cases") or 0) >= 10_000 and data.get("unhandled") == 0}
    return None


def merge_sections(outputs: dict[str, object]) -> dict[str, object]:
    """``{section: {"summary": ..., "figures": <its bench JSON>}}`` for each issue-8 section; the other
    benchmark outputs under ``other``. A section with no output says so."""
    merged: dict[str, object] = {}
    used = set()
    for name, stems in SECTIONS.items():
        stem = next((s for s in stems if s in outputs), None)
        if stem is None:
            merged[name] = {"missing": f"no bench/out/{stems[0]}.json (run bench/bench_{stems[0]}.py)"}
            continue
        used.add(stem)
        data = outputs[stem]
        summary = summarise(name, data) if isinstance(data, dict) else None
        merged[name] = {"source": f"bench/out/{stem}.json", "summary": summary, "figures": data}
    merged["other"] = {k: v for k, v in outputs.items() if k not in used}
    return merged


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return "-" if v is None else str(v)


def print_table(results: dict[str, object]) -> None:
    print(f"\n{'section':<10} {'figure':<58} {'value':>12} {'baseline':>12} {'ratio':>10}  met")
    for name in SECTIONS:
        sec = results.get(name) or {}
        sm = sec.get("summary") if isinstance(sec, dict) else None
        if not sm:
            print(f"{name:<10} {'(missing)':<58}")
            continue
        value = sm.get("value")
        if isinstance(value, dict):
            value = " / ".join(f"{k}:{_fmt(v)}" for k, v in value.items())
        print(f"{name:<10} {str(sm.get('figure'))[:58]:<58} {_fmt(value):>12} {_fmt(sm.get('baseline_value')):>12} "
              f"{_fmt(sm.get('ratio')):>10}  {_fmt(sm.get('met'))}")


if __name__ == "__main__":
    sys.exit(main())
