"""Fit families compared on the synthetic set (PAPER.md 3.4): SSE, R^2 and RMSE per family, 8 terms each.

For every synthetic capture's ground truth in raw/ (``*.truth.parquet`` + ``.json``) the retarget stage
runs with all three families; two comparisons are printed:

1. as the stage fits (one segment per support phase, blended), from each sample's ``fit.table``;
2. the paper's setting: each joint over each whole steady gait cycle of the smoothed robot trajectory.

and whether each agrees with the paper's ranking (sum of sines > Fourier > Gaussian at equal terms).
Writes bench/out/fit.json. Usage: ``.venv/bin/python bench/bench_fit.py [--limit N] [TRUTH ...]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.io.artifacts import read_json, read_parquet  # noqa: E402
from pipeline.retarget import fit  # noqa: E402
from pipeline.retarget.plan import RetargetConfig, retarget  # noqa: E402
from pipeline.retarget.stage import load_config  # noqa: E402
from pipeline.robot.model import load_robot  # noqa: E402

PAPER_ORDER = ["sines", "fourier", "gaussian"]


def cycle_fits(t: np.ndarray, q: np.ndarray, steps: list[dict], n_terms: int, rate_hz: float,
               max_hz: float) -> dict[str, list[tuple[float, float, float]]]:
    """(SSE, R^2, RMSE) of every family, every joint, every steady gait cycle (lift-off to the same
    foot's next lift-off)."""
    out: dict[str, list[tuple[float, float, float]]] = {f: [] for f in fit.FAMILIES}
    for i, a in enumerate(steps):
        if a["phase"] != "steady":
            continue
        nxt = next((b for b in steps[i + 1:] if b["side"] == a["side"]), None)
        if nxt is None:
            continue
        sel = (t >= a["lift_s"]) & (t <= nxt["lift_s"])
        idx = np.flatnonzero(sel)
        step = max(1, int(round((t[1] - t[0]) ** -1 / rate_hz)))
        idx = idx[::step]
        for fam in fit.FAMILIES:
            fits = fit.fit_batch(fam, t[idx], q[idx].T, n_terms=n_terms, max_omega=2 * np.pi * max_hz)
            out[fam] += [(f.sse, f.r2, f.rmse) for f in fits]
    return out


def summarise(rows: dict[str, list[tuple[float, float, float]]]) -> dict[str, dict[str, float]]:
    res = {}
    for fam, vals in rows.items():
        a = np.array(vals)
        res[fam] = {"sse": float(a[:, 0].mean()), "r2": float(a[:, 1].mean()),
                    "rmse_deg": float(np.degrees(np.sqrt((a[:, 2] ** 2).mean()))), "n_fits": int(len(a))}
    return res


def table(title: str, summary: dict[str, dict[str, float]]) -> str:
    ranking = sorted(summary, key=lambda f: summary[f]["rmse_deg"])
    lines = [title, f"{'family':10s} {'mean SSE [rad^2]':>17s} {'mean R^2':>10s} {'RMSE [deg]':>11s} {'fits':>6s}"]
    for fam in PAPER_ORDER:
        s = summary[fam]
        lines.append(f"{fam:10s} {s['sse']:17.3e} {s['r2']:10.6f} {s['rmse_deg']:11.4f} {s['n_fits']:6d}")
    agree = ranking == PAPER_ORDER
    lines.append(f"ranking (best first): {' > '.join(ranking)}; paper: sines > fourier > gaussian -> "
                 f"{'AGREES' if agree else 'DOES NOT AGREE'}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth", nargs="*", type=Path)
    ap.add_argument("--limit", type=int, default=0, help="only the first N truth files")
    args = ap.parse_args()
    files = args.truth or sorted((ROOT / "raw").glob("*.truth.parquet"))
    if args.limit:
        files = files[: args.limit]
    cfg = dataclasses.replace(load_config(None), fit_compare=True)
    model = load_robot(cfg.robot)
    stage_rows: dict[str, list[tuple[float, float, float]]] = {f: [] for f in fit.FAMILIES}
    cycle_rows: dict[str, list[tuple[float, float, float]]] = {f: [] for f in fit.FAMILIES}
    per_trial = {}
    for f in files:
        t0 = time.time()
        df, _ = read_parquet(f)
        info = read_json(f.with_name(f.name.replace(".parquet", ".json")))
        tid = f.name.split(".")[0]
        try:
            sample = retarget(df, info, model, cfg, trial=tid)
        except Exception as exc:  # noqa: BLE001 - a bench reports and goes on
            print(f"{tid}: skipped ({exc})")
            continue
        for joint in sample.meta["fit"]["table"].values():
            for fam, v in joint.items():
                stage_rows[fam].append((v["sse"], v["r2"], v["rmse"]))
        t = sample.frame["time_s"].to_numpy()
        cyc = cycle_fits(t, sample.smoothed, sample.meta["steps"], cfg.fit_terms, cfg.fit_rate_hz,
                         cfg.fit_max_frequency_hz)
        for fam in fit.FAMILIES:
            cycle_rows[fam] += cyc[fam]
        per_trial[tid] = {"stage": sample.meta["fit"]["summary"], "stored": sample.meta["fit"]["stored"],
                          "cycles": summarise(cyc)}
        print(f"{tid}: {time.time() - t0:.1f} s, stored {sample.meta['fit']['stored']}", flush=True)
    s1, s2 = summarise(stage_rows), summarise(cycle_rows)
    print()
    print(table(f"1. as the stage fits (segments per support phase), {len(per_trial)} synthetic trials, "
                f"{cfg.fit_terms} terms; per joint over the whole sample:", s1))
    print()
    print(table(f"2. per steady gait cycle (the paper's setting), {cfg.fit_terms} terms, each joint:", s2))
    (ROOT / "bench" / "out").mkdir(exist_ok=True)
    (ROOT / "bench" / "out" / "fit.json").write_text(json.dumps(
        {"stage_segments": s1, "gait_cycles": s2, "per_trial": per_trial, "n_terms": cfg.fit_terms},
        indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
