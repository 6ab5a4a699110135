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
    args = ap.parse_args()
    scripts = sorted(HERE.glob("bench_*.py"))
    if args.only:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in args.only]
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
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "processor": platform.processor()},
        "wall_s": timings,
    }
    for f in sorted(OUT.glob("*.json")):
        try:
            results[f.stem] = json.loads(f.read_text())
        except json.JSONDecodeError:
            results[f.stem] = {"error": "unreadable"}
    (HERE / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print(f"\nwrote {HERE / 'results.json'}; failed: {failed or 'none'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
