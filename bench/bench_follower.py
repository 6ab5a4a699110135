"""Benchmark of the follower against the capture rate: per-frame cost of the online parameter extraction
(the 480 Hz budget is 2.08 ms a frame) and per-cycle decision time (PD law + retrieval + splice search +
transition + limit and balance checks), plus the closed loop's cost per simulated second.

    .venv/bin/python bench/bench_follower.py [--capture raw/follow/p175_paper.csv.gz] [--library processed/library]

Prints a table and writes bench/out/bench_follower.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, default=ROOT / "raw/follow/p175_paper.csv.gz")
    ap.add_argument("--library", type=Path, default=ROOT / "processed/library")
    ap.add_argument("--config", type=Path, default=ROOT / "configs/pipeline.toml")
    ap.add_argument("--decisions", type=int, default=20, help="per-cycle decisions timed")
    args = ap.parse_args()

    from pipeline.commands.follow import ingest_in_memory, load_tracks
    from pipeline.config import load_section
    from pipeline.follow import splice
    from pipeline.follow.controller import FollowConfig, FollowController
    from pipeline.follow.online import OnlineGait
    from pipeline.follow.trial import person_stream
    from pipeline.human.gait import GaitConfig
    from pipeline.library import LibraryConfig
    from pipeline.errors import UnreachableError
    from pipeline.similarity import SimilarityConfig

    frame, meta = ingest_in_memory(args.capture, args.config)
    markers = list(meta["markers"])
    t, rows = person_stream(frame, markers)
    rate = float(meta["rate_hz"])
    gait = OnlineGait(markers, rate, load_section(args.config, "kinematics.gait", GaitConfig))
    per = np.empty(len(t))
    for i in range(len(t)):
        a = time.perf_counter()
        gait.push(float(t[i]), rows[i])
        per[i] = time.perf_counter() - a
    budget = 1.0 / rate
    out: dict[str, object] = {
        "capture": args.capture.name, "rate_hz": rate, "frames": len(t), "frame_budget_ms": budget * 1000,
        "online_per_frame_mean_ms": float(per.mean() * 1000), "online_per_frame_p99_ms": float(np.percentile(per, 99) * 1000),
        "online_per_frame_max_ms": float(per.max() * 1000), "steps_measured": len(gait.steps),
    }
    if (args.library / "index.parquet").exists() or args.library.is_symlink():
        cfg = load_section(args.config, "follow", FollowConfig)
        scfg = load_section(args.config, "similarity", SimilarityConfig)
        lcfg = load_section(args.config, "library", LibraryConfig)
        index, tracks, robot, _ = load_tracks(args.library)
        ctrl = FollowController(index[index.sample_id.isin(list(tracks))], cfg, weights=lcfg.weights,
                                tie_tolerance=lcfg.tie_tolerance)
        w = splice.qc_weights(scfg.qc_weights)
        rng_j = robot.upper - robot.lower
        ids = sorted(tracks)
        times = []
        rng = np.random.default_rng(0)
        for k in range(args.decisions):
            cur = tracks[ids[k % len(ids)]]
            a = time.perf_counter()
            d = ctrl.decide(0.0, person_step_length_m=0.1, person_speed_mps=float(rng.uniform(0.01, 0.1)),
                            error_m=float(rng.normal(0, 0.03)), error_rate_mps=0.0, current_id=cur.sample_id)
            new = tracks[d.best_id]
            a0, a1 = cur.cycle_ds[0]
            b0, b1 = new.cycle_ds[0]
            step = max(1, round(cfg.splice_step_s * new.rate_hz))
            i, j, _ = splice.find_splice(cur.cycle_q[a0:a1], new.cycle_q[b0:b1], weights=w, joint_range=rng_j,
                                         step=step)[0]
            sup = new.support[new.cycle_start + b0 + j:new.cycle_start + new.cycle_half]
            try:
                tq, tqd = splice.transition(robot, cur.cycle_q[a0 + i - 1], cur.cycle_q[a0 + i],
                                            new.cycle_q[b0 + j:new.cycle_half], new.rate_hz, support=sup, stance="r")
            except UnreachableError:  # a refused transition costs its search too; the follower tries the next
                times.append(time.perf_counter() - a)
                continue
            # the follower predicts the travel of the rows it may play (FK odometry), stop_tries of them
            for _ in range(cfg.stop_tries):
                splice.odometry(robot, tq, sup)
            splice.check_transition(robot, tq, tqd, new.support[new.cycle_start + b0 + j:new.cycle_start + new.cycle_half],
                                    cur.cycle_q[a0 + i] - new.cycle_q[b0 + j], rate_hz=new.rate_hz,
                                    velocity_safety=cfg.velocity_safety, min_zmp_margin_m=cfg.min_zmp_margin_m,
                                    stance="r")
            times.append(time.perf_counter() - a)
        cycle_s = statistics.median(tr.cycle_len / tr.rate_hz for tr in tracks.values())
        out.update(library_samples=len(tracks), decision_median_ms=statistics.median(times) * 1000,
                   decision_max_ms=max(times) * 1000, median_cycle_s=cycle_s,
                   decision_share_of_cycle=statistics.median(times) / cycle_s)
    else:
        out["library"] = f"{args.library} not found: decision time not measured"
    (ROOT / "bench/out").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench/out/bench_follower.json").write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    width = max(len(k) for k in out)
    for k, v in out.items():
        print(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    print(f"online extraction: {out['online_per_frame_mean_ms']:.3f} ms/frame = "
          f"{float(out['online_per_frame_mean_ms']) / (budget * 1000):.1%} of the {budget * 1000:.2f} ms budget")


if __name__ == "__main__":
    main()
