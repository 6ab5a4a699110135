"""Figures of the synth stage: generation cost, raw/ sizes, and the physical consistency of every shipped truth.

For each capture in raw/ (and raw/follow/) it reads the truth Parquet + JSON and reports: the walking
parameters, the largest slip of a stance contact point (heel or toe edge on the floor), the deepest floor
penetration of the sole in swing (negative = above), the largest FK residual of the truth angles against the
truth joint centres, and the largest segment-length error. Then it times one 30 s capture at 480 Hz.

    .venv/bin/python bench/bench_synth.py        # prints a markdown table, writes bench/out/synth.json
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.capture.anthropometry import body_from_height  # noqa: E402
from pipeline.capture.synth import SynthConfig, csv_bytes, leg_fk, mm, mv, rot_x, rot_y, rot_z, synthesize  # noqa: E402
from pipeline.io.artifacts import read_parquet  # noqa: E402


def _pts(df, name):
    return df[[f"{name}_x", f"{name}_y", f"{name}_z"]].to_numpy(float)


def check_truth(parquet: Path) -> dict[str, float]:
    """Consistency figures of one truth file [mm]."""
    df, _ = read_parquet(parquet)
    summ = json.loads(parquet.with_name(parquet.name.replace(".truth.parquet", ".truth.json")).read_text())
    full = summ["synth"]["body_full"]
    body = body_from_height(full["height_m"], step_width_ratio=summ["synth"]["config"]["step_width_ratio"])
    rp = mm(rot_z(df.pelvis_yaw.to_numpy(float)), mm(rot_x(df.pelvis_roll.to_numpy(float)),
                                                     rot_y(df.pelvis_pitch.to_numpy(float))))
    out = {"fk_mm": 0.0, "length_mm": 0.0, "slip_mm": 0.0, "swing_penetration_mm": -1e9, "stance_floor_mm": 0.0}
    for s, sign in (("l", 1.0), ("r", -1.0)):
        hip = _pts(df, "pelvis") + mv(rp, np.array([0.0, sign * body.hip_spacing_m / 2, 0.0]))
        ang = df[[f"{a}_{s}" for a in ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch",
                                       "ankle_roll")]].to_numpy(float)
        fk = leg_fk(rp, hip, ang, body)
        for j in ("knee", "ankle"):
            out["fk_mm"] = max(out["fk_mm"], float(np.abs(fk[j] - _pts(df, f"{j}_centre_{s}")).max() * 1000))
        thigh = np.linalg.norm(_pts(df, f"hip_centre_{s}") - _pts(df, f"knee_centre_{s}"), axis=1)
        out["length_mm"] = max(out["length_mm"], float(np.abs(thigh - body.thigh_length_m).max() * 1000))
        sole = _pts(df, f"sole_{s}")
        heel = sole + mv(fk["r_foot"], np.array([-body.heel_from_ankle_m, 0, 0]))
        toe = sole + mv(fk["r_foot"], np.array([body.toe_from_ankle_m, 0, 0]))
        contact = df[f"contact_{s}"].to_numpy()
        low = np.minimum(heel[:, 2], toe[:, 2])
        out["stance_floor_mm"] = max(out["stance_floor_mm"], float(np.abs(low[contact]).max() * 1000))
        out["swing_penetration_mm"] = max(out["swing_penetration_mm"], float(-low[~contact].min() * 1000))
        edges = np.flatnonzero(np.diff(contact.astype(int))) + 1
        for seg in np.split(np.arange(len(df)), edges):
            if not contact[seg[0]]:
                continue
            for p in (heel, toe):
                on = seg[np.abs(p[seg, 2]) < 1e-5]  # float32 truth: 10 µm
                if len(on) > 1:
                    out["slip_mm"] = max(out["slip_mm"], float(np.ptp(p[on, :2], axis=0).max() * 1000))
    out.update({k: summ[k] for k in ("speed_mps", "step_length_m", "stride_time_s", "step_height_m", "duty_ratio")})
    out["height_m"] = full["height_m"]
    out["rate_hz"] = summ["synth"]["rate_hz"]
    out["duration_s"] = summ["synth"]["duration_s"]
    return out


def main() -> int:
    rows = {}
    for pq in sorted((ROOT / "raw").rglob("*.truth.parquet")):
        if pq.is_symlink():
            continue
        rows[str(pq.relative_to(ROOT / "raw")).replace(".truth.parquet", "")] = check_truth(pq)
    print("| capture | H m | v m/s | stride m | period s | step h m | tS/tD | slip mm | swing pen. mm | FK mm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['height_m']:.2f} | {r['speed_mps']:.4f} | {r['step_length_m']:.3f} | "
              f"{r['stride_time_s']:.2f} | {r['step_height_m']:.3f} | {r['duty_ratio']:.2f} | {r['slip_mm']:.3f} | "
              f"{r['swing_penetration_mm']:.3f} | {r['fk_mm']:.4f} |")
    sizes = {str(p.relative_to(ROOT / "raw")): p.stat().st_size for p in sorted((ROOT / "raw").rglob("*"))
             if p.is_file() and not p.is_symlink()}
    total_mb = sum(sizes.values()) / 1e6
    cfg = SynthConfig(speed_mps=0.2, rate_hz=480.0, duration_s=30.0)
    t0 = time.perf_counter()
    cap = synthesize(cfg)
    t_model = time.perf_counter() - t0
    t0 = time.perf_counter()
    data = csv_bytes(cap.table, gz=True)
    t_csv = time.perf_counter() - t0
    print(f"\nraw/ total {total_mb:.1f} MB in {len(sizes)} files")
    print(f"30 s at 480 Hz: model + LEDs {t_model:.2f} s, CSV + gzip {t_csv:.2f} s, {len(data) / 1e6:.2f} MB")
    out = {"captures": rows, "raw_total_mb": total_mb, "gen_30s_480hz_s": {"model": t_model, "csv_gzip": t_csv},
           "csv_mb_30s_480hz": len(data) / 1e6}
    (ROOT / "bench" / "out").mkdir(exist_ok=True)
    (ROOT / "bench" / "out" / "synth.json").write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
