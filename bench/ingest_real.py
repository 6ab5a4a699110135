"""Ingest every real capture in ../shared/data and print pelvis height, walking direction and speed.

    .venv/bin/python bench/ingest_real.py [DATA_DIR]

Per file: marker set detected, rate, frames, up axis found, heading applied, pelvis height above the
floor (Z = 0; median of the pelvis markers), the direction of the pelvis' horizontal velocity in the
world frame (0 deg = +X), the fraction of moving frames going +X, the median speed, turning.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.commands.ingest import choose_marker_set, markers_dir_for, read_capture  # noqa: E402
from pipeline.config import DEFAULT_CONFIG, load_section  # noqa: E402
from pipeline.ingest import IngestConfig, ingest_capture  # noqa: E402
from pipeline.io.markersets import PELVIS_MARKERS  # noqa: E402

CAPTURE_SUFFIXES = (".c3d", ".trc", ".csv", ".csv.gz")


def pelvis_figures(frame, meta) -> dict[str, float]:
    """Pelvis height [m], velocity direction [deg], fraction forward, median speed [m/s] from an ingested frame."""
    rate = meta["rate_hz"]
    names = [m for m in meta["markers"] if m in PELVIS_MARKERS] or list(meta["markers"])
    lag = max(1, int(round(0.1 * rate)))  # velocity over 0.1 s: noise matters little
    vx, vy, z = [], [], []
    for m in names:
        x, y, zz = (frame[f"{m}_{a}"].to_numpy() for a in "xyz")
        z.append(zz)
        vx.append((x[lag:] - x[:-lag]) * rate / lag)
        vy.append((y[lag:] - y[:-lag]) * rate / lag)
    vx_a, vy_a = np.concatenate(vx), np.concatenate(vy)
    ok = np.isfinite(vx_a) & np.isfinite(vy_a)
    sp = np.hypot(vx_a[ok], vy_a[ok])
    moving = sp > 0.2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {
            "pelvis_z_m": float(np.nanmedian(np.concatenate(z))),
            "direction_deg": float(math.degrees(math.atan2(np.median(vy_a[ok]), np.median(vx_a[ok])))),
            "forward_frac": float(np.mean(vx_a[ok][moving] > 0)) if moving.any() else float("nan"),
            "speed_mps": float(np.median(sp)),
        }


def main() -> None:
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(os.environ.get("WALKLIB_SHARED_DATA", ROOT.parent / "shared" / "data"))
    cfg = load_section(DEFAULT_CONFIG, "ingest", IngestConfig)
    files = sorted(f for f in data.rglob("*") if f.name.lower().endswith(CAPTURE_SUFFIXES))
    hdr = (f"{'file':52s} {'set':18s} {'Hz':>6s} {'frames':>6s} {'up':>3s} {'rot':>7s} "
           f"{'pelvis_z':>8s} {'dir':>6s} {'fwd%':>5s} {'speed':>6s} {'turn':>5s} {'s':>5s}")
    print(hdr)
    print("-" * len(hdr))
    for f in files:
        t0 = time.perf_counter()
        raw = read_capture(f, cfg)
        mset, choice, notes = choose_marker_set(raw, None, cfg, markers_dir_for(DEFAULT_CONFIG))
        res = ingest_capture(raw, mset, cfg, set_choice=choice)
        dt = time.perf_counter() - t0
        m = res.meta
        fig = pelvis_figures(res.frame, m)
        turn = f"{m['turning_deg']:.0f}{'*' if m['turning'] else ''}"
        print(f"{str(f.relative_to(data)):52s} {str(m['marker_set']):18s} {m['rate_hz']:6.1f} {m['n_frames']:6d} "
              f"{m['axes']['up_source_axis']:>3s} {m['heading_deg']:7.1f} {fig['pelvis_z_m']:8.3f} "
              f"{fig['direction_deg']:6.1f} {100 * fig['forward_frac']:5.0f} {fig['speed_mps']:6.2f} {turn:>5s} {dt:5.2f}")
    print("\npelvis_z: median height of the pelvis markers above Z = 0 [m]; dir: direction of the median pelvis "
          "velocity (0 = +X) [deg]; fwd%: moving samples with vx > 0; speed: median horizontal pelvis-marker "
          "speed [m/s]; turn: heading span [deg], * = flagged turning; rot: rotation applied about Z [deg]")


if __name__ == "__main__":
    main()
