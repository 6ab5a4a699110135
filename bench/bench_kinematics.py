"""Accuracy of the kinematics stage: joint centres per method and noise, joint angles, gait events.

Synthetic captures (``pipeline.capture.synth``) are written to a temporary folder, run through ingest ->
clean -> kinematics with the library functions and compared with their ground truth; real events come from
``../shared/data`` (C3D EVENT parameters and force-plate contacts, read with ezc3d).

    .venv/bin/python bench/bench_kinematics.py            # prints markdown tables, writes bench/out/kinematics.json
    .venv/bin/python bench/bench_kinematics.py --quick    # fewer cases (a minute)
    .venv/bin/python bench/bench_kinematics.py --raw      # also every shipped capture in raw/ (a few minutes)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.kinematics import align_to_truth
from pipeline.capture.synth import SynthConfig  # noqa: E402
from pipeline.commands.clean import clean_file  # noqa: E402
from pipeline.commands.ingest import ingest_file  # noqa: E402
from pipeline.commands.synth import write_capture  # noqa: E402
from pipeline.config import DEFAULT_CONFIG, load_section  # noqa: E402
from pipeline.errors import ConfigError  # noqa: E402
from pipeline.human.body import markers_from_frame  # noqa: E402
from pipeline.human.gait import standing_start  # noqa: E402
from pipeline.human.joint_centres import (  # noqa: E402
    ANKLE_METHODS,
    HIP_METHODS,
    KNEE_METHODS,
    locate_joint_centres,
)
from pipeline.io.artifacts import read_parquet, write_json  # noqa: E402
from pipeline.kinematics import KinematicsConfig, compute_kinematics, marker_segments  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
OUT = ROOT / "bench" / "out" / "kinematics.json"
ANGLES = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")

# (name, synth overrides); the paper's slow walk: 200 mm per swing in 7.20 s
CASES: dict[str, dict[str, Any]] = {
    "normal_0.5mm": {"noise_mm": 0.5},
    "normal_1mm": {"noise_mm": 1.0},
    "normal_2mm": {"noise_mm": 2.0},
    "slow_1mm": {"noise_mm": 1.0, "speed_mps": 0.0278, "step_length_m": 0.2},
}
QUICK = ("normal_1mm", "slow_1mm")
RATE_HZ = 120.0


def synth_trial(folder: Path, name: str, overrides: Mapping[str, Any]) -> tuple[pd.DataFrame, dict, pd.DataFrame, dict]:
    """Write a synthetic capture, ingest and clean it; return (tracks, meta, truth frame, truth JSON)."""
    try:
        base = load_section(DEFAULT_CONFIG, "synth", SynthConfig)
    except ConfigError:  # the [synth] table mid-edit by its owner: the model's own defaults
        base = SynthConfig()
    cfg = dataclasses.replace(base, rate_hz=RATE_HZ, occlusion="low", **overrides)
    raw = folder / f"{name}.csv.gz"
    write_capture(cfg, [], raw, "bench")
    ingest_file(raw, folder / f"{name}.ingested.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
    clean_file(folder / f"{name}.ingested.parquet", folder / f"{name}.parquet", config_path=DEFAULT_CONFIG)
    df, meta = read_parquet(folder / f"{name}.parquet")
    truth, _ = read_parquet(folder / f"{name}.truth.parquet")
    truth_json = json.loads((folder / f"{name}.truth.json").read_text())
    return df, meta, truth.astype({c: float for c in truth.columns if truth[c].dtype.kind == "f"}), truth_json


def centre_rms_mm(est: np.ndarray, truth: pd.DataFrame, joint: str, side: str) -> float:
    ref = truth[[f"{joint}_centre_{side}_{a}" for a in "xyz"]].to_numpy(float)
    err = np.linalg.norm(est - ref, axis=1)
    return float(1000 * np.sqrt(np.nanmean(err**2)))


def apply_heading(p: np.ndarray, frame: pd.DataFrame, truth: pd.DataFrame) -> np.ndarray:
    """Points ``(N, 3)`` of ``frame``'s world moved into the truth's (see :func:`align_to_truth`)."""
    probe = pd.DataFrame({"pelvis_x": frame["pelvis_x"], "pelvis_y": frame["pelvis_y"], "pelvis_yaw": 0.0,
                          "p_x": p[:, 0], "p_y": p[:, 1]})
    moved, _ = align_to_truth(probe, truth)
    return np.column_stack([moved["p_x"], moved["p_y"], p[:, 2]])


def centres_by_method(df: pd.DataFrame, meta: Mapping[str, Any], truth: pd.DataFrame,
                      kcfg: KinematicsConfig, frame: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """RMS error [mm] of every joint-centre method (other joints at their defaults), both sides averaged."""
    markers = markers_from_frame(df)
    rate = float(meta["rate_hz"])
    shoes = [markers[k] for k in ("heel_l", "heel_r", "toe_l", "toe_r")]
    standing = standing_start([0.5 * (markers["asis_l"] + markers["asis_r"]), *shoes], rate, kcfg.gait)
    segments = marker_segments(list(markers), meta)
    out: dict[str, dict[str, Any]] = {}
    # each method on its own: no fallback to the predictive or marker centre
    raw = dataclasses.replace(kcfg.centres, min_spread_m=0.0, min_hinge_spread_m=0.0, max_fit_error_m=0.5)
    for joint, methods in (("hip", HIP_METHODS), ("knee", KNEE_METHODS), ("ankle", ANKLE_METHODS)):
        for method in methods:
            cfg = dataclasses.replace(raw, **{f"{joint}_method": method})
            jc = locate_joint_centres(markers, cfg, standing=standing if standing.any() else None, segments=segments)
            errs = [centre_rms_mm(apply_heading(jc.centres[f"{joint}_{s}"], frame, truth), truth, joint, s)
                    for s in "lr"]
            out[f"{joint}:{method}"] = {"rms_mm": float(np.mean(errs)),
                                        "used": sorted({jc.methods[f"{joint}_{s}"] for s in "lr"})}
    return out


def angle_rms_deg(frame: pd.DataFrame, truth: pd.DataFrame) -> dict[str, float]:
    """RMS angle error [deg] per joint (both sides pooled) and for the pelvis."""
    out = {}
    for a in ANGLES:
        e = np.concatenate([frame[f"{a}_{s}"].to_numpy() - truth[f"{a}_{s}"].to_numpy() for s in "lr"])
        out[a] = float(np.degrees(np.sqrt(np.nanmean(e**2))))
    for a in ("pelvis_yaw", "pelvis_roll", "pelvis_pitch"):
        out[a] = float(np.degrees(np.sqrt(np.nanmean((frame[a].to_numpy() - truth[a].to_numpy()) ** 2))))
    return out


def event_errors_ms(found: Sequence[Mapping[str, Any]], reference: Sequence[Mapping[str, Any]],
                    *, window_s: float = 0.3) -> dict[str, dict[str, Any]]:
    """Per kind: mean absolute error [ms] of the nearest found event of the same side and kind
    (within ``window_s``), the signed mean, and how many reference events found none."""
    out: dict[str, dict[str, Any]] = {}
    for kind in ("heel_strike", "toe_off"):
        errs, missed = [], 0
        for ref in reference:
            if ref["kind"] != kind:
                continue
            cand = [e["time_s"] for e in found if e["kind"] == kind and e["side"] == ref["side"]]
            d = min((c - ref["time_s"] for c in cand), key=abs, default=None)
            if d is None or abs(d) > window_s:
                missed += 1
            else:
                errs.append(d)
        arr = np.array(errs)
        out[kind] = {"mae_ms": float(1000 * np.mean(np.abs(arr))) if arr.size else None,
                     "bias_ms": float(1000 * np.mean(arr)) if arr.size else None,
                     "n": int(arr.size), "missed": missed}
    return out


# --------------------------------------------------------------------------------------------------
# real events


HEEL_LABELS = {"l": ("LHEE", "LCAL"), "r": ("RHEE", "RCAL")}
TOE_LABELS = {"l": ("LTOE", "LMT2", "LMT1"), "r": ("RTOE", "RMT2", "RMT1")}


def c3d_reference_events(path: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(annotated EVENT-parameter events, force-plate events) of a C3D file in trial time [s] (0 = the
    first frame, as ingest's ``time_s``).

    Plate contacts: vertical force above 20 N. The foot on a plate is the one whose heel or toe marker is
    over the plate (lab coordinates) in the middle of the contact; the contact's start is a heel strike
    only if that heel is over the plate then, its end a toe off only if the toe is (a foot landing half
    off the plate starts loading it at foot flat, not at heel strike).
    """
    import ezc3d

    c = ezc3d.c3d(str(path))
    p = c["parameters"]
    rate = float(c["header"]["points"]["frame_rate"])
    first = int(c["header"]["points"]["first_frame"])  # ezc3d: 0-based, so frame k is at k / rate
    t0 = first / rate
    events: list[dict[str, Any]] = []
    if "EVENT" in p and int(np.ravel(p["EVENT"]["USED"]["value"])[0]) > 0:
        # stored as (minutes, seconds) pairs, one pair per event
        times = np.asarray(p["EVENT"]["TIMES"]["value"], float).reshape(-1, 2)
        kinds = {"Foot Strike": "heel_strike", "Foot Off": "toe_off"}
        for ctx, lab, (mins, secs) in zip(p["EVENT"]["CONTEXTS"]["value"], p["EVENT"]["LABELS"]["value"],
                                          times, strict=True):
            if lab in kinds and ctx in ("Left", "Right"):
                events.append({"side": ctx[0].lower(), "kind": kinds[lab], "time_s": 60 * mins + secs - t0})
    plate_events: list[dict[str, Any]] = []
    if "FORCE_PLATFORM" in p:
        labels = [str(x) for x in p["POINT"]["LABELS"]["value"]]
        pts = c["data"]["points"]  # (4, n_points, n_frames), lab frame
        n = pts.shape[2]

        def track(cands: Sequence[str]) -> np.ndarray | None:
            for lab in cands:
                if lab in labels:
                    return pts[:3, labels.index(lab), :].T
            return None

        analogs = c["data"]["analogs"][0]
        arate = float(c["header"]["analogs"]["frame_rate"])
        chans = np.asarray(p["FORCE_PLATFORM"]["CHANNEL"]["value"])
        corners = np.asarray(p["FORCE_PLATFORM"]["CORNERS"]["value"]).reshape(3, 4, -1)
        for k in range(chans.shape[1]):
            fz = analogs[chans[2, k] - 1]
            fz = np.abs(fz - np.median(fz[: int(0.05 * arate)]))
            on = np.flatnonzero(fz > 20.0)
            if not on.size:
                continue
            on_s, off_s = on[0] / arate, on[-1] / arate
            lo, hi = corners[:2, :, k].min(axis=1), corners[:2, :, k].max(axis=1)

            def over(p3: np.ndarray | None, t: float, lo: np.ndarray = lo, hi: np.ndarray = hi) -> bool:
                # 30 mm margin [mm]: a heel marker sits behind the heel's contact point
                if p3 is None:
                    return False
                q = p3[int(np.clip(round(t * rate), 0, n - 1)), :2]
                return bool(np.all(q >= lo - 30.0) and np.all(q <= hi + 30.0))

            mid = 0.5 * (on_s + off_s)
            for side in "lr":
                heel, toe = track(HEEL_LABELS[side]), track(TOE_LABELS[side])
                if not (over(heel, mid) or over(toe, mid)):
                    continue
                if on[0] > 0 and over(heel, on_s + 0.02):
                    plate_events.append({"side": side, "kind": "heel_strike", "time_s": on_s, "plate": k})
                if on[-1] < len(fz) - 1 and over(toe, off_s - 0.02):
                    plate_events.append({"side": side, "kind": "toe_off", "time_s": off_s, "plate": k})
    return sorted(events, key=lambda e: e["time_s"]), sorted(plate_events, key=lambda e: e["time_s"])


def real_trials(folder: Path) -> dict[str, tuple[pd.DataFrame, dict]]:
    out = {}
    for rel in ("btkdata/PiG_Motion-FlatFoot-Full.c3d", "opensim-core/walking2.c3d"):
        src = SHARED / rel
        if not src.is_file():
            continue
        name = src.stem
        ingest_file(src, folder / f"{name}.ingested.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
        clean_file(folder / f"{name}.ingested.parquet", folder / f"{name}.parquet", config_path=DEFAULT_CONFIG)
        out[name] = read_parquet(folder / f"{name}.parquet")
    return out


# --------------------------------------------------------------------------------------------------


def shipped_captures(folder: Path, kcfg: KinematicsConfig) -> dict[str, dict[str, Any]]:
    """The default configuration on every capture in raw/ (and raw/follow/) against its truth."""
    out: dict[str, dict[str, Any]] = {}
    for raw in sorted((ROOT / "raw").glob("*.csv.gz")) + sorted((ROOT / "raw" / "follow").glob("*.csv.gz")):
        name = raw.name[: -len(".csv.gz")]
        key = f"follow/{name}" if raw.parent.name == "follow" else name
        ingest_file(raw, folder / f"raw_{name}.ingested.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
        clean_file(folder / f"raw_{name}.ingested.parquet", folder / f"raw_{name}.parquet", config_path=DEFAULT_CONFIG)
        df, meta = read_parquet(folder / f"raw_{name}.parquet")
        truth, _ = read_parquet(raw.with_name(f"{name}.truth.parquet"))
        truth = truth.astype({c: float for c in truth.columns if truth[c].dtype.kind == "f"})
        tj = json.loads(raw.with_name(f"{name}.truth.json").read_text())
        res = compute_kinematics(df, meta, kcfg, trial=name)
        frame, _ = align_to_truth(res.frame, truth)
        ev = event_errors_ms(res.summary["events"], tj["events"], window_s=0.6)
        out[key] = {
            "rate_hz": float(meta["rate_hz"]), "synth": {k: tj["synth"]["config"].get(k) for k in
                                                          ("noise_mm", "occlusion", "height_m")},
            "centres_mm": {j: float(np.mean([centre_rms_mm(frame[[f"{j}_centre_{s}_{a}" for a in "xyz"]].to_numpy(),
                                                           truth, j, s) for s in "lr"])) for j in ("hip", "knee", "ankle")},
            "worst_angle_deg": max(angle_rms_deg(frame, truth).items(), key=lambda kv: kv[1]),
            "events": ev,
            "parameters": {k: {"found": res.summary.get(k), "truth": tj.get(k)}
                           for k in ("speed_mps", "step_length_m", "stride_time_s", "duty_ratio")},
        }
    return out


def event_configs(kcfg: KinematicsConfig) -> dict[str, KinematicsConfig]:
    out = {}
    for d1 in (0.005, 0.01, 0.02):
        out[f"foot_height d1={d1 * 1000:.0f}mm"] = dataclasses.replace(
            kcfg, gait=dataclasses.replace(kcfg.gait, event_method="foot_height", delta1_m=d1))
    out["zeni"] = dataclasses.replace(kcfg, gait=dataclasses.replace(kcfg.gait, event_method="zeni"))
    out["hybrid, landing = heel within 1 mm"] = dataclasses.replace(
        kcfg, gait=dataclasses.replace(kcfg.gait, event_method="hybrid", landing_delta_m=0.001, landing_window_s=0.0))
    g = kcfg.gait
    out[f"hybrid (default: {g.landing_delta_m * 1000:.0f} mm, lowest in {g.landing_window_s:.2f} s)"] = \
        dataclasses.replace(kcfg, gait=dataclasses.replace(g, event_method="hybrid"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only normal_1mm and slow_1mm")
    ap.add_argument("--raw", action="store_true", help="also the shipped synthetic captures in raw/")
    args = ap.parse_args()
    kcfg = load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig)
    results: dict[str, Any] = {"rate_hz": RATE_HZ, "cases": {}, "real": {}, "defaults": dataclasses.asdict(kcfg)}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, over in CASES.items():
            if args.quick and name not in QUICK:
                continue
            df, meta, truth, tj = synth_trial(folder, name, over)
            res = compute_kinematics(df, meta, kcfg, trial=name)
            raw_frame = res.frame
            aligned, heading_err = align_to_truth(res.frame, truth)
            res.frame = aligned
            case: dict[str, Any] = {
                "ingest_heading_error_deg": heading_err,
                "synth": over,
                "centres": centres_by_method(df, meta, truth, kcfg, raw_frame),
                "default_centres_mm": {f"{j}": float(np.mean([centre_rms_mm(
                    res.frame[[f"{j}_centre_{s}_{a}" for a in "xyz"]].to_numpy(), truth, j, s) for s in "lr"]))
                    for j in ("hip", "knee", "ankle")},
                "angles_deg": angle_rms_deg(res.frame, truth),
                "events": {},
                "parameters": {k: {"found": res.summary.get(k), "truth": tj.get(k)}
                               for k in ("speed_mps", "stride_time_s", "step_length_m", "step_height_m",
                                         "single_support_s", "double_support_s", "duty_ratio")},
                "body": {k: {"found": v, "truth": tj["body"].get(k)} for k, v in res.summary["body"].items()},
            }
            for label, ecfg in event_configs(kcfg).items():
                r = compute_kinematics(df, meta, ecfg, trial=name)
                case["events"][label] = event_errors_ms(r.summary["events"], tj["events"])
            results["cases"][name] = case
        for name, (df, meta) in real_trials(folder).items():
            src = next(SHARED.rglob(f"{name}.c3d"))
            annotated, plates = c3d_reference_events(src)
            refs = {"annotated": annotated, "force plates": plates}
            real: dict[str, Any] = {}
            for label, ecfg in event_configs(kcfg).items():
                r = compute_kinematics(df, meta, ecfg, trial=name)
                real[label] = {k: event_errors_ms(r.summary["events"], v) for k, v in refs.items() if v}
            results["real"][name] = real
        if args.raw:
            results["raw"] = shipped_captures(folder, kcfg)
    results["elapsed_s"] = time.perf_counter() - t_start
    OUT.parent.mkdir(parents=True, exist_ok=True)
    write_json(results, OUT)
    print_tables(results)


def _f(v: Any, nd: int = 1) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def print_tables(r: Mapping[str, Any]) -> None:
    cases = list(r["cases"])
    print(f"Synthetic captures at {r['rate_hz']:.0f} Hz, low occlusion, ingest -> clean -> kinematics.\n")
    print("Joint centres, RMS error [mm] (mean of both sides):\n")
    print("| joint: method | " + " | ".join(cases) + " |")
    print("|---|" + "---|" * len(cases))
    for key in r["cases"][cases[0]]["centres"]:
        row = [_f(r["cases"][c]["centres"][key]["rms_mm"]) for c in cases]
        print(f"| {key} | " + " | ".join(row) + " |")
    print("| **default** hip / knee / ankle | " + " | ".join(
        " / ".join(_f(r["cases"][c]["default_centres_mm"][j]) for j in ("hip", "knee", "ankle")) for c in cases) + " |")
    print("\nJoint angles with the defaults, RMS error [deg] (both sides pooled):\n")
    keys = list(r["cases"][cases[0]]["angles_deg"])
    print("| angle | " + " | ".join(cases) + " |")
    print("|---|" + "---|" * len(cases))
    for k in keys:
        print(f"| {k} | " + " | ".join(_f(r["cases"][c]["angles_deg"][k], 2) for c in cases) + " |")
    print("\nGait events against synthetic truth, MAE [ms] heel strike / toe off (bias; missed = none within 0.3 s):\n")
    labels = list(r["cases"][cases[0]]["events"])
    print("| method | " + " | ".join(cases) + " |")
    print("|---|" + "---|" * len(cases))
    for lab in labels:
        cells = []
        for c in cases:
            e = r["cases"][c]["events"][lab]
            # events farther than 0.3 s from any found one are missed, not in the MAE: say how many
            miss = e["heel_strike"]["missed"] + e["toe_off"]["missed"]
            cells.append(f"{_f(e['heel_strike']['mae_ms'], 0)} / {_f(e['toe_off']['mae_ms'], 0)} "
                         f"({_f(e['heel_strike']['bias_ms'], 0)} / {_f(e['toe_off']['bias_ms'], 0)}"
                         + (f"; {e['heel_strike']['missed']}+{e['toe_off']['missed']} missed)" if miss else ")"))
        print(f"| {lab} | " + " | ".join(cells) + " |")
    if r["real"]:
        print("\nGait events against real references, MAE [ms] heel strike / toe off (n; missed):\n")
        cols = [(t, ref) for t in r["real"] for ref in next(iter(r["real"][t].values()))]
        print("| method | " + " | ".join(f"{t} ({ref})" for t, ref in cols) + " |")
        print("|---|" + "---|" * len(cols))
        for lab in next(iter(r["real"].values())):
            cells = []
            for t, ref in cols:
                e = r["real"][t][lab][ref]
                cells.append(f"{_f(e['heel_strike']['mae_ms'], 0)} / {_f(e['toe_off']['mae_ms'], 0)} "
                             f"({e['heel_strike']['n']}+{e['toe_off']['n']}; "
                             f"{e['heel_strike']['missed'] + e['toe_off']['missed']})")
            print(f"| {lab} | " + " | ".join(cells) + " |")
    print("\nWalking parameters with the defaults, found / truth:\n")
    keys = list(r["cases"][cases[0]]["parameters"])
    print("| parameter | " + " | ".join(cases) + " |")
    print("|---|" + "---|" * len(cases))
    for k in keys:
        print(f"| {k} | " + " | ".join(
            f"{_f(r['cases'][c]['parameters'][k]['found'], 3)} / {_f(r['cases'][c]['parameters'][k]['truth'], 3)}"
            for c in cases) + " |")
    if r.get("raw"):
        print("\nShipped captures in raw/ (defaults; events matched within 0.6 s):\n")
        print("| capture | Hz, noise, occlusion | hip / knee / ankle [mm] | worst angle [deg] | HS / TO MAE [ms] "
              "| speed found / truth [m/s] | stride [s] |")
        print("|---|---|---|---|---|---|---|")
        for name, x in r["raw"].items():
            c, e, p = x["centres_mm"], x["events"], x["parameters"]
            print(f"| {name} | {x['rate_hz']:.0f}, {x['synth']['noise_mm']}, {x['synth']['occlusion']} | "
                  f"{c['hip']:.1f} / {c['knee']:.1f} / {c['ankle']:.1f} | "
                  f"{x['worst_angle_deg'][1]:.2f} ({x['worst_angle_deg'][0]}) | "
                  f"{_f(e['heel_strike']['mae_ms'], 0)} / {_f(e['toe_off']['mae_ms'], 0)} | "
                  f"{_f(p['speed_mps']['found'], 3)} / {_f(p['speed_mps']['truth'], 3)} | "
                  f"{_f(p['stride_time_s']['found'], 2)} / {_f(p['stride_time_s']['truth'], 2)} |")
    print(f"\n({r['elapsed_s']:.0f} s; figures in {OUT.relative_to(ROOT)})")


if __name__ == "__main__":
    main()
