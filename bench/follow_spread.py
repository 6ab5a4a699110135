"""How much a follow trial's figures depend on chance: the same walker, the capture cut at different lengths.

A follow trial of raw/follow (``--trial``: p180_v020, 1.80 m at 0.2 m/s, the default; p175_paper; p178_paper)
is synthesised again with the same gait and seed but different capture lengths, so the person stops at a
different phase of the robot's gait cycle (the robot decides at its landings: 0.8 s apart at 0.2 m/s, 3-4 s at
the paper's speeds); each capture is followed with the library. Prints
max following error, final error and switches per variant and their spread, writes
bench/out/follow_spread_<trial>.json. Not run by ``make bench`` (about a minute of CPU per variant).

    .venv/bin/python bench/follow_spread.py [--trial p180_v020] [--library processed/library] [--durations 58 59 ...]
        [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from joblib import Parallel, delayed

ROOT = Path(__file__).resolve().parent.parent
WALKLIB = ROOT / ".venv" / "bin" / "walklib"
OUT = ROOT / "bench" / "out"
# raw/make_examples.sh's lines of the follow trials, without the duration; the default durations around the
# shipped capture's length
TRIALS = {
    "p180_v020": (["--height-m", "1.80", "--speed-mps", "0.20", "--rate-hz", "240", "--seed", "2180",
                   "--occlusion", "low"], [58.0, 58.5, 59.0, 59.5, 60.0, 60.5, 61.0, 61.5]),
    "p175_paper": (["--height-m", "1.75", "--speed-mps", "0.027778", "--step-length-m", "0.2", "--rate-hz", "480",
                    "--seed", "175", "--occlusion", "low"], [42.5, 43.5, 44.5, 45.5, 46.5, 47.5]),
    "p178_paper": (["--height-m", "1.78", "--speed-mps", "0.024450", "--step-length-m", "0.2", "--rate-hz", "480",
                    "--seed", "178", "--occlusion", "low"], [47.5, 48.5, 49.5, 50.5, 51.5, 52.5]),
}


def one(synth: list[str], duration_s: float, library: Path, tmp: Path) -> dict[str, object]:
    cap = tmp / f"capture_{duration_s:g}s.csv.gz"
    subprocess.run([str(WALKLIB), "synth", "-o", str(cap), "--duration-s", f"{duration_s:g}", *synth], check=True,
                   capture_output=True, cwd=ROOT)
    out = tmp / f"follow_{duration_s:g}"
    res = subprocess.run([str(WALKLIB), "follow", str(cap), "--library", str(library), "-o", str(out)],
                         capture_output=True, text=True, cwd=ROOT)
    if res.returncode != 0:
        return {"duration_s": duration_s, "error": (res.stderr or res.stdout).strip().splitlines()[-1:]}
    s = json.loads((out / "summary.json").read_text())
    return {"duration_s": duration_s, **{k: s[k] for k in (
        "max_following_error_mm", "final_error_mm", "rms_following_error_mm", "switches", "fell", "saturated")}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trial", choices=sorted(TRIALS), default="p180_v020")
    ap.add_argument("--library", type=Path, default=ROOT / "processed" / "library")
    ap.add_argument("--durations", type=float, nargs="+", default=None, help="capture lengths [s]")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    synth, durations = TRIALS[args.trial]
    with tempfile.TemporaryDirectory() as tmp:
        rows = Parallel(n_jobs=args.jobs)(delayed(one)(synth, d, args.library.resolve(), Path(tmp))
                                          for d in (args.durations or durations))
    print(f"{'duration s':>10s} {'max mm':>7s} {'final mm':>8s} {'rms mm':>7s} {'switches':>8s} fell")
    ok = [r for r in rows if "error" not in r]
    for r in rows:
        if "error" in r:
            print(f"{r['duration_s']:10g}  error: {r['error']}")
            continue
        print(f"{r['duration_s']:10g} {r['max_following_error_mm']:7.1f} {r['final_error_mm']:8.1f} "
              f"{r['rms_following_error_mm']:7.1f} {r['switches']:8d} {r['fell']}")
    summary: dict[str, object] = {"variants": len(rows), "failed": len(rows) - len(ok)}
    if ok:
        pairs = [(float(r["max_following_error_mm"]), float(r["final_error_mm"])) for r in ok]  # type: ignore[arg-type]
        mx = sorted(m for m, _ in pairs)
        fin = sorted(abs(f) for _, f in pairs)
        within = sum(m <= 52.0 and abs(f) <= 10.0 for m, f in pairs)
        summary |= {"max_error_mm_min": mx[0], "max_error_mm_median": mx[len(mx) // 2], "max_error_mm_max": mx[-1],
                    "abs_final_mm_median": fin[len(fin) // 2], "abs_final_mm_max": fin[-1],
                    "within_52mm_and_10mm": within, "fell": sum(bool(r["fell"]) for r in ok)}
        print(f"max error {mx[0]:.1f}-{mx[-1]:.1f} mm (median {mx[len(mx) // 2]:.1f}); |final| median "
              f"{fin[len(fin) // 2]:.1f}, max {fin[-1]:.1f} mm; inside 52 / 10 mm: {within} of {len(ok)}; "
              f"fell: {summary['fell']}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"follow_spread_{args.trial}.json").write_text(
        json.dumps({"trial": args.trial, "rows": rows, "summary": summary, "synth": synth}, indent=2) + "\n")
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
