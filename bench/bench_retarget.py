"""The retarget stage's done-when figures on every synthetic truth file (and any kinematics files given).

For each input: joint angle / velocity violations, largest sole pitch or roll in contact, planned and
multi-body ZMP margins, lowest foot corner, the stored trajectory (fit family or the smoothed fallback),
the robot's speed and period, the time stretch, and the wall time; or the TrialUnusable reason. All figures
are recomputed from the stored trajectory by ``checks.check_sample`` (robot FK). Writes
bench/out/retarget.json. Usage: ``.venv/bin/python bench/bench_retarget.py [KINEMATICS.parquet ...]``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.errors import WalklibError  # noqa: E402
from pipeline.io.artifacts import read_json, read_parquet  # noqa: E402
from pipeline.retarget.plan import retarget  # noqa: E402
from pipeline.retarget.stage import kinematics_json_path, load_config  # noqa: E402
from pipeline.robot.model import load_robot  # noqa: E402


def main() -> None:
    files = [Path(a) for a in sys.argv[1:]] or sorted((ROOT / "raw").glob("*.truth.parquet"))
    cfg = load_config(None)
    model = load_robot(cfg.robot)
    rows = {}
    head = (f"{'trial':36s} {'ok':>3s} {'ang':>4s} {'vel':>4s} {'tilt deg':>8s} {'ZMP mm':>7s} {'MB mm':>6s} "
            f"{'floor mm':>8s} {'stored':>8s} {'v m/s':>6s} {'T s':>5s} {'stretch':>7s} {'wall s':>6s}")
    print(head)
    for f in files:
        tid = f.name.split(".")[0]
        t0 = time.time()
        try:
            df, _ = read_parquet(f)
            info = read_json(kinematics_json_path(f))
            s = retarget(df, info, model, cfg, trial=tid)
        except WalklibError as exc:
            rows[tid] = {"unusable": str(exc)}
            print(f"{tid:36s} unusable: {exc}")
            continue
        c, p = s.meta["checks"], s.meta["params"]
        rows[tid] = {"checks": c, "params": p, "stored": s.meta["fit"]["stored"],
                     "stretch": s.meta["scaling"]["time"]["stretch"], "wall_s": time.time() - t0}
        print(f"{tid:36s} {'yes' if c['passed'] else 'NO':>3s} {c['joint_angle_violations_total']:4d} "
              f"{c['joint_velocity_violations_total']:4d} {c['max_sole_tilt_deg']:8.3f} "
              f"{c['min_zmp_margin_m'] * 1e3:7.1f} {c['min_multibody_zmp_margin_m'] * 1e3:6.1f} "
              f"{c['min_foot_height_m'] * 1e3:8.2f} {s.meta['fit']['stored']:>8s} {p['speed_mps']:6.3f} "
              f"{p['period_s']:5.2f} {rows[tid]['stretch']:7.2f} {time.time() - t0:6.1f}", flush=True)
    out = ROOT / "bench" / "out" / "retarget.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(rows, indent=2, sort_keys=True, default=str) + "\n")


if __name__ == "__main__":
    main()
