"""Verify benchmark: simulated seconds per wall second per core (and per CPU second), before and after issue 8,
and the solver-iteration trade-off on the library's samples.

Modes (any combination; the default is --speed):

--speed        The same samples (default: the first 10 s of processed/samples/p175_paper and p176_v032, the
               paper's speed and the library's fastest walk) at both frictions, simulated by
               (a) the pre-issue-8 ``simulate`` (pipeline/verify.py at BASELINE_REV, loaded from git) at the
               old settings (1 ms, 50 solver iterations), (b) the current ``simulate`` at 1 ms and 50 iterations
               (the loop's gain alone), (c) at 1 ms and 30 iterations and (d) at the configured ``[verify]``
               settings (step, iterations; the servo's time constant is the same in all). Per setting:
               simulated s / wall s (one process = one core) and simulated s / CPU s, and the ratio to (a);
               plus the bare PyBullet step cost.
--sweep [N..]  Every processed/samples/*.parquet (or --samples-dir), whole, at both frictions, per solver iteration count
               (default 10 15 20 30 50) and physics step (``--steps 0.001 0.0025``; default the configured
               one): max / RMS tracking error [deg], smallest CoP margin [mm], largest slip [mm], verdict,
               speed. The table behind ``[verify] time_step_s`` and ``solver_iterations``.
--determinism  One sample verified twice through the CLI (``walklib verify``): the two JSON files must be
               byte-identical.

    .venv/bin/python bench/bench_verify.py [--speed] [--sweep [10 15 20 30 50] [--steps S ..]] [--determinism]

Writes bench/out/verify.json (keeps the other modes' last figures) and, once it holds speed figures, the
``verify`` section of bench/results.json (bench/run_all.py's format; ``--no-results``: not). The machine's other load changes the speed figures (the load
average is recorded with them); CPU seconds are less sensitive to it than wall seconds.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import pandas as pd  # noqa: E402

from pipeline import verify  # noqa: E402
from pipeline.config import load_section  # noqa: E402
from pipeline.io.artifacts import read_parquet, sha256_file  # noqa: E402
from pipeline.robot.model import RobotModel, load_robot  # noqa: E402

BASELINE_REV = "b31b7bd"  # the last pipeline/verify.py before issue 8's loop changes
OUT = ROOT / "bench" / "out" / "verify.json"
SPEED_SAMPLES = ("p175_paper", "p176_v032")
TARGET_PER_CORE = 10.0


def baseline_module() -> ModuleType:
    """pipeline/verify.py as of BASELINE_REV, imported as a separate module."""
    src = subprocess.run(["git", "show", f"{BASELINE_REV}:pipeline/verify.py"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "verify_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("verify_baseline", path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules["verify_baseline"] = mod
    spec.loader.exec_module(mod)
    return mod


def timed(fn, *args, **kwargs) -> tuple[dict[str, Any], float, float]:  # type: ignore[no-untyped-def]
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0, time.process_time() - c0


def bare_step_us(robot: RobotModel, iterations: int, n: int = 2000) -> float:
    """CPU microseconds per stepSimulation of the standing robot (verify's contact setup), no Python around it."""
    pb = verify._pybullet()  # noqa: SLF001
    with verify._stdout_silenced():  # noqa: SLF001
        cid = pb.connect(pb.DIRECT)
    try:
        kw = {"physicsClientId": cid}
        pb.setTimeStep(0.001, **kw)
        pb.setGravity(0, 0, -verify.GRAVITY_MPS2, **kw)
        cfg = dataclasses.replace(verify.VerifyConfig(), solver_iterations=iterations)
        pb.setPhysicsEngineParameter(**verify.engine_parameters(cfg), **kw)
        pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, **kw), **kw)
        flags = pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        b = pb.loadURDF(str(robot.urdf_path), [0, 0, 0.67], flags=flags, **kw)
        j = [i for i in range(pb.getNumJoints(b, **kw)) if pb.getJointInfo(b, i, **kw)[2] == pb.JOINT_REVOLUTE]
        pb.setJointMotorControlArray(b, j, pb.POSITION_CONTROL, targetPositions=[0.0] * len(j),
                                     forces=[100.0] * len(j), **kw)
        for _ in range(300):
            pb.stepSimulation(**kw)
        c0 = time.process_time()
        for _ in range(n):
            pb.stepSimulation(**kw)
        return (time.process_time() - c0) / n * 1e6
    finally:
        pb.disconnect(cid)


def speed(robot: RobotModel, cfg: verify.VerifyConfig, samples: dict[str, pd.DataFrame], duration_s: float) -> dict[str, Any]:
    old = baseline_module()
    old_cfg = old.VerifyConfig()  # the baseline's defaults: 50 iterations, the same contact model
    one_ms = {"time_step_s": 0.001, "servo_time_constant_s": 0.01}  # the baseline's step and servo (positionGain 0.1)
    settings = [("before: baseline simulate, 1 ms, 50 iterations", old.simulate, old_cfg),
                ("after: new loop, 1 ms, 50 iterations", verify.simulate,
                 dataclasses.replace(cfg, solver_iterations=50, **one_ms)),
                ("after: new loop, 1 ms, 30 iterations", verify.simulate,
                 dataclasses.replace(cfg, solver_iterations=30, **one_ms)),
                (f"after: configured ({cfg.time_step_s * 1000:g} ms, {cfg.solver_iterations} iterations)",
                 verify.simulate, cfg)]
    rows = []
    load0 = os.getloadavg()
    print(f"{'setting':52s} {'sample':12s} {'f':>4s} {'sim s':>6s} {'wall s':>7s} {'cpu s':>6s} {'x wall':>7s} "
          f"{'x cpu':>6s} {'max deg':>8s} {'margin':>7s}  verdict")
    for label, fn, c in settings:
        for name, frame in samples.items():
            for f in c.frictions:
                r, wall, cpu = timed(fn, frame, robot, c, friction=f, duration_s=duration_s)
                sim = r["simulated_s"] + c.settle_s  # the settle steps cost the same as the sample's
                rows.append({"setting": label, "sample": name, "friction": f, "simulated_s": sim, "wall_s": wall,
                             "cpu_s": cpu, "max_tracking_error_deg": r["max_tracking_error_deg"],
                             "min_cop_margin_mm": r["min_cop_margin_mm"]})
                print(f"{label:52s} {name:12s} {f:4.1f} {sim:6.1f} {wall:7.2f} {cpu:6.2f} {sim / wall:7.2f} "
                      f"{sim / cpu:6.2f} {r['max_tracking_error_deg']:8.4f} {r['min_cop_margin_mm']:7.2f}  {r['reason'][:30]}",
                      flush=True)
    per: dict[str, dict[str, float]] = {}
    for label, _, _ in settings:
        sel = [r for r in rows if r["setting"] == label]
        sim = sum(r["simulated_s"] for r in sel)
        per[label] = {"simulated_s": sim, "wall_s": sum(r["wall_s"] for r in sel), "cpu_s": sum(r["cpu_s"] for r in sel),
                      "per_core": sim / sum(r["wall_s"] for r in sel), "per_cpu_s": sim / sum(r["cpu_s"] for r in sel)}
    before, loop, _one_ms_30, after = (per[s[0]] for s in settings)
    step_us = {50: bare_step_us(robot, 50), cfg.solver_iterations: bare_step_us(robot, cfg.solver_iterations)}
    load1 = os.getloadavg()
    summary = {
        "realtime_factor_per_core": after["per_core"], "realtime_factor_per_cpu_s": after["per_cpu_s"],
        "baseline_per_core": before["per_core"], "baseline_per_cpu_s": before["per_cpu_s"],
        "ratio_per_core": after["per_core"] / before["per_core"], "ratio_per_cpu_s": after["per_cpu_s"] / before["per_cpu_s"],
        "loop_only_per_core": loop["per_core"], "loop_only_per_cpu_s": loop["per_cpu_s"],
        "solver_iterations": cfg.solver_iterations, "baseline_solver_iterations": old_cfg.solver_iterations,
        "time_step_s": cfg.time_step_s, "bare_step_cpu_us": {str(k): v for k, v in step_us.items()},
        "samples": list(samples), "duration_s_each": duration_s, "load_average_start": load0, "load_average_end": load1,
        "target_per_core": TARGET_PER_CORE, "met": after["per_core"] >= TARGET_PER_CORE,
    }
    print()
    for label, v in per.items():
        print(f"{label:52s} {v['per_core']:6.2f} simulated s per wall s per core, {v['per_cpu_s']:6.2f} per CPU s "
              f"(x{v['per_core'] / before['per_core']:.2f} / x{v['per_cpu_s'] / before['per_cpu_s']:.2f} the baseline)")
    print("bare stepSimulation, standing robot: " + ", ".join(f"{k} iterations {v:.0f} us CPU" for k, v in step_us.items()))
    print(f"load average {load0[0]:.2f} -> {load1[0]:.2f} (2 cores shared)")
    return {"rows": rows, "per_setting": per, "summary": summary}


def sweep(robot: RobotModel, cfg: verify.VerifyConfig, iterations: list[int], samples_dir: Path,
          previous: dict[str, Any] | None = None, steps: list[float] | None = None) -> dict[str, Any]:
    """The sweep's rows (and the previous run's rows of other (step, iteration count) settings on the same
    samples) and table; ``steps``: physics steps [s] (default the configured one), the servo's time constant
    the configured one at every step."""
    steps = steps or [cfg.time_step_s]
    settings = [(st, it) for st in steps for it in iterations]
    files = sorted(samples_dir.glob("*.parquet"))
    frames = {p.stem: read_parquet(p)[0] for p in files}
    shas = {p.stem: sha256_file(p) for p in files}
    # the previous run's rows count only for the very same sample files
    rows = [r for r in (previous or {}).get("rows", [])
            if (r.get("time_step_s", 0.001), r["iterations"]) not in settings
            and shas.get(r["sample"]) == r.get("sample_sha256")
            and r.get("servo_time_constant_s", 0.01) == cfg.servo_time_constant_s]
    load0 = os.getloadavg()
    print(f"{'ms':>4s} {'iter':>4s} {'sample':12s} {'f':>4s} {'max deg':>8s} {'rms deg':>8s} {'margin mm':>9s} "
          f"{'slip mm':>8s} {'x cpu':>6s}  verdict")
    for st, it in settings:
        c = dataclasses.replace(cfg, solver_iterations=it, time_step_s=st)
        for name, frame in frames.items():
            for f in c.frictions:
                r, wall, cpu = timed(verify.simulate, frame, robot, c, friction=f)
                sim = r["simulated_s"] + c.settle_s
                row = {"time_step_s": st, "servo_time_constant_s": c.servo_time_constant_s, "iterations": it,
                       "sample": name, "sample_sha256": shas[name], "friction": f,
                       "passed": r["passed"], "reason": r["reason"],
                       "simulated_s": sim, "wall_s": wall, "cpu_s": cpu, **{k: r[k] for k in (
                           "max_tracking_error_deg", "rms_tracking_error_deg", "min_cop_margin_mm", "max_foot_slip_mm",
                           "max_trunk_tilt_deg", "final_position_error_mm", "cop_zmp_rms_mm")}}
                rows.append(row)
                print(f"{st * 1000:4g} {it:4d} {name:12s} {f:4.1f} {row['max_tracking_error_deg']:8.4f} {row['rms_tracking_error_deg']:8.4f} "
                      f"{row['min_cop_margin_mm']:9.2f} {row['max_foot_slip_mm']:8.3f} {sim / cpu:6.2f}  {r['reason'][:50]}",
                      flush=True)
    table = []
    for st, it in sorted({(r.get("time_step_s", 0.001), r["iterations"]) for r in rows}):
        sel = [r for r in rows if (r.get("time_step_s", 0.001), r["iterations"]) == (st, it)]
        table.append({
            "time_step_s": st, "iterations": it, "samples": len({r["sample"] for r in sel}),
            "passed_samples": sum(all(r["passed"] for r in sel if r["sample"] == s) for s in {r["sample"] for r in sel}),
            "max_tracking_error_deg": max(r["max_tracking_error_deg"] for r in sel),
            "max_rms_tracking_error_deg": max(r["rms_tracking_error_deg"] for r in sel),
            "paper_speed_max_tracking_error_deg": max(r["max_tracking_error_deg"] for r in sel if "paper" in r["sample"]),
            "min_cop_margin_mm": min(r["min_cop_margin_mm"] for r in sel),
            "max_foot_slip_mm": max(r["max_foot_slip_mm"] for r in sel),
            "per_cpu_s": sum(r["simulated_s"] for r in sel) / sum(r["cpu_s"] for r in sel),
            "per_core": sum(r["simulated_s"] for r in sel) / sum(r["wall_s"] for r in sel),
        })
    print(f"\n{'ms':>4s} {'iter':>4s} {'passed':>7s} {'max deg':>8s} {'paper max':>9s} {'rms deg':>8s} {'margin mm':>9s} "
          f"{'slip mm':>8s} {'x cpu':>6s} {'x wall':>6s}")
    for t in table:
        print(f"{t['time_step_s'] * 1000:4g} {t['iterations']:4d} {t['passed_samples']:>3d}/{t['samples']:<3d} {t['max_tracking_error_deg']:8.4f} "
              f"{t['paper_speed_max_tracking_error_deg']:9.4f} {t['max_rms_tracking_error_deg']:8.4f} "
              f"{t['min_cop_margin_mm']:9.2f} {t['max_foot_slip_mm']:8.3f} {t['per_cpu_s']:6.2f} {t['per_core']:6.2f}")
    return {"rows": rows, "table": table, "samples_dir": str(samples_dir), "sample_sha256": shas,
            "load_average_start": load0, "load_average_end": os.getloadavg()}


def determinism(sample: Path) -> dict[str, Any]:
    """Verify one sample twice through the CLI; the JSON outputs must be byte-identical."""
    outs = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(2):
            out = Path(tmp) / f"run{i}" / f"{sample.stem}.json"
            subprocess.run([str(Path(sys.executable).parent / "walklib"), "verify", str(sample), "-o", str(out)], cwd=ROOT,
                           check=True, capture_output=True)
            outs.append(out.read_bytes())
    same = outs[0] == outs[1]
    print(f"determinism: {sample.name} verified twice: {'byte-identical' if same else 'DIFFERENT'} ({len(outs[0])} bytes)")
    return {"sample": sample.name, "byte_identical": same, "bytes": len(outs[0])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", action="store_true", help="before/after speed (the default mode)")
    ap.add_argument("--sweep", type=int, nargs="*", default=None, help="solver iteration counts (default 10 15 20 30 50)")
    ap.add_argument("--steps", type=float, nargs="+", default=None,
                    help="the sweep's physics steps [s] (default the configured one)")
    ap.add_argument("--determinism", action="store_true")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per speed sample [s]")
    ap.add_argument("--no-results", action="store_true", help="do not write bench/results.json")
    ap.add_argument("--samples-dir", type=Path, default=ROOT / "processed" / "samples",
                    help="the sweep's samples (a copy keeps them fixed while a build rewrites processed/)")
    args = ap.parse_args()
    if not (args.speed or args.sweep is not None or args.determinism):
        args.speed = True
    robot = load_robot("gorobot2")
    cfg = load_section(None, "verify", verify.VerifyConfig)
    data: dict[str, Any] = json.loads(OUT.read_text()) if OUT.exists() else {}
    data = {k: v for k, v in data.items() if k in ("speed", "sweep", "determinism", "summary")}
    if args.speed:
        samples = {s: read_parquet(ROOT / "processed" / "samples" / f"{s}.parquet")[0] for s in SPEED_SAMPLES}
        data["speed"] = speed(robot, cfg, samples, args.duration)
        data["summary"] = data["speed"]["summary"]
    if args.sweep is not None:
        data["sweep"] = sweep(robot, cfg, args.sweep or [10, 15, 20, 30, 50], args.samples_dir, data.get("sweep"),
                              args.steps)
    if args.determinism:
        data["determinism"] = determinism(ROOT / "processed" / "samples" / "p172_v028.parquet")
    if "summary" in data:
        data["summary"]["chosen_solver_iterations"] = cfg.solver_iterations
        if "determinism" in data:
            data["summary"]["byte_identical_runs"] = data["determinism"]["byte_identical"]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")
    if not args.no_results and "speed" in data:
        sys.path.insert(0, str(ROOT / "bench"))
        from bench_retrieval import write_results_section

        write_results_section("verify", data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
