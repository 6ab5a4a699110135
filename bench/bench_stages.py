"""Per-stage throughput on a raw/ capture (capture frames processed per second, each stage as its own
``walklib`` command), and with ``--full`` the whole ``make build-library`` on raw/ in a temp copy.

    .venv/bin/python bench/bench_stages.py [--capture raw/p175_paper.csv.gz] [--full] [--jobs 2]

Baseline: the capture's own rate (frames per second of real time), so each stage's ratio is how many
times faster than real time it processes the capture; the CLI's start-up (``walklib config hash``) is
measured in the same run and reported beside. ``--full`` copies Makefile, pyproject.toml, configs/ and
raw/ to a temp folder and runs ``make -jJOBS build-library`` there with this venv's walklib (through a
shim that times every stage command); target under 15 minutes on 2 cores (issue 8). Prints a table and
writes bench/out/stages.json (``--full`` adds its figures under ``full``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WALKLIB = ROOT / ".venv" / "bin" / "walklib"
FULL_TARGET_S = 15 * 60

SHIM = '''#!{python}
"""Times one walklib command for bench_stages --full: appends "<stage> <seconds> <rc>" to the log."""
import subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.call([{walklib!r}, *sys.argv[1:]])
with open({log!r}, "a") as fh:
    fh.write(f"{{sys.argv[1]}} {{time.perf_counter() - t0:.3f}} {{rc}}\\n")
sys.exit(rc)
'''


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(*args: str | Path) -> tuple[float, float, int]:
    """(wall s, CPU s, exit code) of one walklib command."""
    c0, t0 = _child_cpu(), time.perf_counter()
    rc = subprocess.run([str(WALKLIB), *map(str, args)], capture_output=True, text=True, cwd=ROOT).returncode
    return time.perf_counter() - t0, _child_cpu() - c0, rc


def per_stage(capture: Path, work: Path) -> dict[str, object]:
    from pipeline.io.artifacts import read_parquet, trial_id

    t = trial_id(capture)
    paths = {
        "ingest": (capture, work / "ingested" / f"{t}.parquet"),
        "clean": (work / "ingested" / f"{t}.parquet", work / "tracks" / f"{t}.parquet"),
        "kinematics": (work / "tracks" / f"{t}.parquet", work / "kinematics" / f"{t}.parquet"),
        "retarget": (work / "kinematics" / f"{t}.parquet", work / "samples" / f"{t}.parquet"),
        "verify": (work / "samples" / f"{t}.parquet", work / "verified" / f"{t}.json"),
    }
    startup_wall, startup_cpu, _ = run("config", "hash", "ingest")
    stages = {}
    frames = rate = None
    for stage, (src, dst) in paths.items():
        wall, cpu, rc = run(stage, src, "-o", dst)
        if stage == "ingest" and rc == 0:
            _, meta = read_parquet(dst)
            frames, rate = int(meta["n_frames"]), float(meta["rate_hz"])
        rec: dict[str, object] = {"wall_s": wall, "cpu_s": cpu, "exit_code": rc}
        if frames and rate:
            rec.update(frames_per_s=frames / wall, frames_per_cpu_s=frames / cpu if cpu else None,
                       x_real_time=(frames / wall) / rate)
        stages[stage] = rec
        print(f"  {stage:<11} {wall:>7.1f} s wall {cpu:>7.1f} s CPU  "
              + (f"{rec['frames_per_s']:>9,.0f} frames/s  {rec['x_real_time']:>7.2f}x real time" if frames else "")
              + ("" if rc == 0 else f"  (exit {rc})"), flush=True)
        if rc != 0:
            break
    return {"capture": str(capture.relative_to(ROOT) if capture.is_relative_to(ROOT) else capture), "frames": frames,
            "rate_hz": rate, "capture_s": frames / rate if frames and rate else None,
            "startup_wall_s": startup_wall, "startup_cpu_s": startup_cpu, "stages": stages}


def full_build(jobs: int) -> dict[str, object]:
    """make -jJOBS build-library on a temp copy of the project's inputs; per-stage sums from the shim."""
    tmp = Path(tempfile.mkdtemp(prefix="walklib-full-"))
    try:
        for f in ("Makefile", "pyproject.toml"):
            shutil.copy(ROOT / f, tmp / f)
        shutil.copytree(ROOT / "configs", tmp / "configs")
        shutil.copytree(ROOT / "raw", tmp / "raw", ignore=shutil.ignore_patterns("follow"))
        (tmp / "installed").write_text("")
        log = tmp / "times.log"
        shim = tmp / "walklib_timed"
        shim.write_text(SHIM.format(python=sys.executable, walklib=str(WALKLIB), log=str(log)))
        shim.chmod(0o755)
        env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
        t0 = time.perf_counter()
        proc = subprocess.run(["make", "-C", str(tmp), f"-j{jobs}", "build-library", f"WALKLIB={shim}",
                               f"INSTALLED={tmp / 'installed'}"], capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        sums: dict[str, float] = defaultdict(float)
        counts: dict[str, int] = defaultdict(int)
        failed: dict[str, int] = defaultdict(int)
        for ln in log.read_text().splitlines() if log.exists() else []:
            stage, secs, rc = ln.split()
            sums[stage] += float(secs)
            counts[stage] += 1
            failed[stage] += int(rc != "0")
        n_captures = len(list((tmp / "raw").glob("*.csv.gz")))
        return {"jobs": jobs, "captures": n_captures, "wall_s": wall, "exit_code": proc.returncode,
                "target_s": FULL_TARGET_S, "met": proc.returncode == 0 and wall < FULL_TARGET_S,
                "ratio_target_over_wall": FULL_TARGET_S / wall,
                "stage_command_s": dict(sums), "stage_commands": dict(counts), "stage_failures": dict(failed),
                "make_tail": (proc.stdout + proc.stderr)[-2000:]}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, default=ROOT / "raw" / "p175_paper.csv.gz")
    ap.add_argument("--full", action="store_true", help="also time make build-library on raw/ (long)")
    ap.add_argument("--jobs", type=int, default=2, help="make -j for --full")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "stages.json")
    args = ap.parse_args()
    print(f"per-stage throughput on {args.capture.name} (each stage one walklib command)", flush=True)
    with tempfile.TemporaryDirectory(prefix="walklib-stages-") as d:
        res = per_stage(args.capture.resolve(), Path(d))
    print(f"  (walklib start-up alone: {res['startup_wall_s']:.1f} s wall; capture {res['frames']} frames at "
          f"{res['rate_hz']} Hz = {res['capture_s']:.1f} s of real time)")
    if args.full:
        print(f"make -j{args.jobs} build-library on a copy of raw/ ...", flush=True)
        full = full_build(args.jobs)
        res["full"] = full
        print(f"  {full['captures']} captures: {full['wall_s'] / 60:.1f} min (target {FULL_TARGET_S / 60:.0f} min; "
              f"exit {full['exit_code']})")
        for stage, s in full["stage_command_s"].items():
            print(f"  {stage:<11} {s:>8.1f} s over {full['stage_commands'][stage]} command(s), "
                  f"{full['stage_failures'][stage]} failed")
    elif args.json.exists():  # keep the last --full figures
        old = json.loads(args.json.read_text())
        if "full" in old:
            res["full"] = old["full"]
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
