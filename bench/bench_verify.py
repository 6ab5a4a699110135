"""Verify benchmark: simulated seconds per wall-clock second per core, and what the solver settings cost.

For a standing sample, a squat and a preview-control walk (the generators of tests/test_verify.py, or the
sample Parquet files given on the command line), it runs ``pipeline.verify.simulate`` at friction 0.3 with
each setting and prints: real-time factor (simulated s / wall s, one core), max / RMS joint tracking error
[deg], largest slip per stance [mm], smallest CoP margin [mm], CoP - planned ZMP RMS [mm] and the verdict.
Then the whole ``verify_sample`` (both frictions) of the walk, per sample, and the bare PyBullet step cost.

Run: ``.venv/bin/python bench/bench_verify.py [processed/samples/x.parquet ...] [--quick]``
(prints the table, writes bench/out/verify.json). The machine's other load changes the speed figures:
run it alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import pandas as pd  # noqa: E402

from pipeline import verify  # noqa: E402
from pipeline.config import load_section  # noqa: E402
from pipeline.io.artifacts import read_parquet  # noqa: E402
from pipeline.robot.model import load_robot  # noqa: E402


def bare_step_us(robot, n: int = 2000) -> float:  # type: ignore[no-untyped-def]
    """Microseconds per stepSimulation + setJointMotorControlArray of the standing robot, 50 iterations."""
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

    with verify._stdout_silenced():  # noqa: SLF001
        c = BulletClient(pybullet.DIRECT)
    c.setTimeStep(0.001)
    c.setGravity(0, 0, -9.81)
    c.setPhysicsEngineParameter(numSolverIterations=50)
    c.createMultiBody(0, c.createCollisionShape(pybullet.GEOM_PLANE))
    b = c.loadURDF(str(robot.urdf_path), [0, 0, 0.67], flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    j = list(range(c.getNumJoints(b)))
    t0 = time.perf_counter()
    for _ in range(n):
        c.setJointMotorControlArray(b, j, pybullet.POSITION_CONTROL, targetPositions=[0.0] * len(j),
                                    targetVelocities=[0.0] * len(j), forces=[100.0] * len(j))
        c.stepSimulation()
    us = (time.perf_counter() - t0) / n * 1e6
    c.disconnect()
    return us


def bench_query(n: int = 100_000, repeats: int = 20) -> float:
    """Milliseconds per ``pipeline.library.query`` (top 10, with a body feature) over an n-row index."""
    import numpy as np

    from pipeline import library

    rng = np.random.default_rng(0)
    index = pd.DataFrame({"sample_id": [f"s{i:06d}" for i in range(n)],
                          "step_length_m": rng.uniform(0.05, 0.2, n), "period_s": rng.uniform(0.7, 8.0, n),
                          "height_m": rng.uniform(1.5, 1.9, n)})
    index["speed_mps"] = index["step_length_m"] / index["period_s"]
    cfg = library.LibraryConfig()
    target = library.Target(0.2, 7.2, 0.2 / 7.2, {"height_m": 1.75})
    t0 = time.perf_counter()
    for _ in range(repeats):
        library.query(index, target, weights=cfg.weights, tie_tolerance=cfg.tie_tolerance, top_k=10)
    return (time.perf_counter() - t0) / repeats * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("samples", nargs="*", type=Path)
    ap.add_argument("--quick", action="store_true", help="fewer settings")
    args = ap.parse_args()
    robot = load_robot("gorobot2")
    base = load_section(None, "verify", verify.VerifyConfig)
    import test_verify as tv

    samples: dict[str, pd.DataFrame] = {}
    for p in args.samples:
        samples[p.stem] = read_parquet(p)[0]
    if not samples:
        samples = {"stand_3s": tv.standing(robot, 3.0), "squat_2s": tv.squat(robot),
                   "walk_0.15m_1.1s": tv.walking(robot),
                   "walk_0.2m_0.9s": tv.walking(robot, step_m=0.2, single_s=0.6, double_s=0.3)}
    settings = [("config", {})]
    its = (50, 20) if args.quick else (50, 20, 10, 5)
    settings += [(f"iterations={i}", {"solver_iterations": i}) for i in its if i != base.solver_iterations]
    if not args.quick:
        settings += [("record_rate=1000Hz", {"record_rate_hz": 1000.0}), ("self_collision=off", {"self_collision": False}),
                     ("friction_anchor=on", {"friction_anchor": True}),
                     ("contact=secant", {"contact_mapping": "secant"}),
                     ("contact=pybullet", {"contact_mapping": "pybullet_default"})]
    rows = []
    print(f"{'sample':18s} {'setting':20s} {'x real time':>11s} {'x rt (cpu)':>10s} {'max deg':>8s} {'rms deg':>8s} {'slip mm':>8s} "
          f"{'margin mm':>9s} {'cop-zmp mm':>10s}  verdict")
    for name, frame in samples.items():
        for label, change in settings:
            cfg = dataclasses.replace(base, **change)
            t0, c0 = time.perf_counter(), time.process_time()
            r = verify.simulate(frame, robot, cfg, friction=0.3)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            row = {"sample": name, "setting": label, "simulated_s": r["simulated_s"], "wall_s": wall,
                   "realtime_factor": r["simulated_s"] / wall, "cpu_s": cpu,
                   "realtime_factor_cpu": r["simulated_s"] / cpu, **{k: r[k] for k in (
                       "max_tracking_error_deg", "rms_tracking_error_deg", "max_foot_slip_mm", "min_cop_margin_mm",
                       "cop_zmp_rms_mm", "passed", "reason")}}
            rows.append(row)
            print(f"{name:18s} {label:20s} {row['realtime_factor']:11.2f} {row['realtime_factor_cpu']:10.2f} {r['max_tracking_error_deg']:8.3f} "
                  f"{r['rms_tracking_error_deg']:8.3f} {r['max_foot_slip_mm']:8.2f} {r['min_cop_margin_mm']:9.1f} "
                  f"{r['cop_zmp_rms_mm']:10.1f}  {r['reason']}")
    walk = samples.get("walk_0.15m_1.1s", next(iter(samples.values())))
    t0, c0 = time.perf_counter(), time.process_time()
    full = verify.verify_sample(walk, robot, base)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim = sum(r["simulated_s"] for r in full["by_friction"].values())
    dur = next(iter(full["by_friction"].values()))["sample_duration_s"]
    us = bare_step_us(robot)
    summary = {"verify_sample_wall_s": wall, "sample_duration_s": dur, "simulated_s_all_frictions": sim,
               "realtime_factor_per_core": sim / wall, "realtime_factor_per_cpu_s": sim / cpu, "sample_seconds_per_wall_second": dur / wall,
               "bare_step_us_50_iterations": us, "bare_realtime_factor": 1000.0 / us,
               "load_average": os.getloadavg()}
    print(f"\nverify_sample (frictions {list(base.frictions)}): {dur:.1f} s sample in {wall:.2f} s wall: "
          f"{sim / wall:.2f} simulated s per wall s per core ({sim / cpu:.2f} per CPU s), "
          f"{dur / wall:.2f} sample s per wall s")
    print(f"bare PyBullet step + servo call (standing, 50 iterations): {us:.0f} us = {1000.0 / us:.1f}x real time; "
          f"load average {os.getloadavg()[0]:.2f}")
    summary["query_1e5_ms"] = bench_query()
    print(f"library query (S_ret + body tie-break, top 10) over 100000 index rows: {summary['query_1e5_ms']:.1f} ms")
    out = ROOT / "bench" / "out" / "verify.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "summary": summary}, indent=2, sort_keys=True, default=str) + "\n")


if __name__ == "__main__":
    main()
