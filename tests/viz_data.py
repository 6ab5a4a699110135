"""Small artefacts built to docs/contracts.md for the record and report tests (a fake processed/ tree).

A planar walker: the pelvis moves forward at a constant speed, hips and knees swing sinusoidally, so
joint centres, angles, markers, gaps, samples and follow logs are all consistent and known.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.io.artifacts import write_json, write_parquet

MARKERS = ["asis_l", "asis_r", "hip_l", "hip_r", "knee_lat_l", "knee_lat_r", "ankle_lat_l", "ankle_lat_r",
           "heel_l", "heel_r", "toe_l", "toe_r"]
SIDES = ("l", "r")
ROLES = ["hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll"]
JOINTS = [f"{r}_{s}" for s in SIDES for r in ROLES]
PERIOD_S = 1.2
SPEED_MPS = 0.8


def walker(n: int, rate_hz: float) -> dict[str, np.ndarray]:
    """Joint centres (N, 3) [m] and angles (N,) [rad] of the planar walker."""
    t = np.arange(n) / rate_hz
    out: dict[str, np.ndarray] = {"time_s": t}
    pelvis = np.column_stack([SPEED_MPS * t, np.zeros(n), np.full(n, 0.9)])
    out["pelvis"] = pelvis
    for k, s in enumerate(SIDES):
        ph = 2 * np.pi * t / PERIOD_S + k * np.pi
        hip_pitch = -0.35 * np.sin(ph)
        knee = 0.4 * (1 + np.sin(ph + 0.8)) / 2
        y = 0.08 if s == "l" else -0.08
        hip = pelvis + [0, y, 0]
        knee_c = hip + 0.42 * np.column_stack([-np.sin(hip_pitch), np.zeros(n), -np.cos(hip_pitch)])
        a = hip_pitch + knee
        ankle = knee_c + 0.4 * np.column_stack([-np.sin(a), np.zeros(n), -np.cos(a)])
        sole = ankle + [0.03, 0, -0.07]
        out |= {f"hip_centre_{s}": hip, f"knee_centre_{s}": knee_c, f"ankle_centre_{s}": ankle, f"sole_{s}": sole}
        out |= {f"hip_pitch_{s}": hip_pitch, f"knee_pitch_{s}": knee, f"ankle_pitch_{s}": -(hip_pitch + knee) * 0.5,
                f"hip_yaw_{s}": np.zeros(n), f"hip_roll_{s}": 0.02 * np.sin(ph), f"ankle_roll_{s}": -0.02 * np.sin(ph),
                f"contact_{s}": np.sin(ph) < 0.3}
    return out


def build_tree(root: Path, *, trial: str = "demo", n: int = 240, rate_hz: float = 60.0, follow: bool = True,
               rejected: bool = True, verified_cop: bool = True) -> dict[str, Path]:
    """Write a small processed/ + reports/follow tree under ``root``; return the paths."""
    w = walker(n, rate_hz)
    t = w["time_s"]
    rng = np.random.default_rng(7)
    # markers: joint centres pushed out laterally, plus heel/toe near the sole
    pos = {
        "asis_l": w["pelvis"] + [0.08, 0.12, 0.1], "asis_r": w["pelvis"] + [0.08, -0.12, 0.1],
        "hip_l": w["hip_centre_l"] + [0, 0.06, 0], "hip_r": w["hip_centre_r"] + [0, -0.06, 0],
        "knee_lat_l": w["knee_centre_l"] + [0, 0.05, 0], "knee_lat_r": w["knee_centre_r"] + [0, -0.05, 0],
        "ankle_lat_l": w["ankle_centre_l"] + [0, 0.04, 0], "ankle_lat_r": w["ankle_centre_r"] + [0, -0.04, 0],
        "heel_l": w["sole_l"] + [-0.1, 0, 0.02], "heel_r": w["sole_r"] + [-0.1, 0, 0.02],
        "toe_l": w["sole_l"] + [0.12, 0, 0.02], "toe_r": w["sole_r"] + [0.12, 0, 0.02],
    }
    ing = {"frame": np.arange(n, dtype=np.int64), "time_s": t}
    trk = dict(ing)
    fills = {}
    for m in MARKERS:
        clean = pos[m]
        noisy = clean + rng.normal(0, 0.001, clean.shape)
        fill = np.zeros(n, dtype=np.int8)
        if m == "hip_l":
            fill[50:80] = 2  # a pchip-filled gap
        if m == "knee_lat_r":
            fill[100:110] = 1
            fill[200:205] = -1  # left NaN
        raw = noisy.copy()
        raw[fill != 0] = np.nan
        cl = clean.copy()
        cl[fill == -1] = np.nan
        for i, a in enumerate("xyz"):
            ing[f"{m}_{a}"] = raw[:, i]
            trk[f"{m}_{a}"] = cl[:, i]
        fills[m] = fill
    for m in MARKERS:
        trk[f"{m}_fill"] = fills[m]
    meta = {"rate_hz": rate_hz, "n_frames": n, "markers": MARKERS, "source_file": f"{trial}.csv.gz",
            "source_format": "phasespace_csv_wide", "warnings": []}
    paths: dict[str, Path] = {}
    p = root / "processed"
    paths["ingested"] = p / "ingested" / f"{trial}.parquet"
    write_parquet(pd.DataFrame(ing), paths["ingested"], meta)
    paths["tracks"] = p / "tracks" / f"{trial}.parquet"
    write_parquet(pd.DataFrame(trk), paths["tracks"], meta | {"clean": {"pchip": 1, "linear": 1}})
    qc = {"markers": {}, "n_frames": n}
    for m in MARKERS:
        f = fills[m]
        qc["markers"][m] = {"missing_pct": float(100 * np.mean(f != 0)),
                            "filled_pct": {"linear": float(100 * np.mean(f == 1)), "pchip": float(100 * np.mean(f == 2)),
                                           "rigid": 0.0},
                            "longest_gap_s": float({"hip_l": 30, "knee_lat_r": 10}.get(m, 0) / rate_hz),
                            "left_nan_pct": float(100 * np.mean(f == -1)), "spikes_removed": 0}
    qc["missing_pct"] = float(np.mean([v["missing_pct"] for v in qc["markers"].values()]))
    paths["qc"] = p / "tracks" / f"{trial}.qc.json"
    write_json(qc, paths["qc"])

    kin = {"time_s": t}
    for name in [f"{j}_{s}" for s in SIDES for j in ("hip_centre", "knee_centre", "ankle_centre")] + ["pelvis", "sole_l", "sole_r"]:
        for i, a in enumerate("xyz"):
            kin[f"{name}_{a}"] = w[name][:, i]
    for name in ["pelvis_yaw", "pelvis_roll", "pelvis_pitch"]:
        kin[name] = np.zeros(n)
    for j in JOINTS:
        kin[j] = w[j]
    kin["contact_l"], kin["contact_r"] = w["contact_l"], w["contact_r"]
    paths["kinematics"] = p / "kinematics" / f"{trial}.parquet"
    write_parquet(pd.DataFrame(kin), paths["kinematics"], {"rate_hz": rate_hz})
    events = []
    for k, s in enumerate(SIDES):
        for c in range(3):
            t0 = c * PERIOD_S + k * PERIOD_S / 2
            events += [{"side": s, "kind": "toe_off", "time_s": t0 + 0.1}, {"side": s, "kind": "heel_strike", "time_s": t0 + 0.5}]
    summary = {"speed_mps": SPEED_MPS, "stride_time_s": PERIOD_S, "step_length_m": SPEED_MPS * PERIOD_S,
               "step_height_m": 0.08, "cadence_steps_per_min": 100.0, "single_support_s": 0.8,
               "double_support_s": 0.4, "duty_ratio": 2.0, "events": events,
               "steps": [{"side": "l", "start_s": 0.1, "end_s": 0.5, "step_length_m": 0.96, "step_height_m": 0.08,
                          "stride_time_s": 1.2, "speed_mps": 0.8, "single_support_s": 0.8, "double_support_s": 0.4,
                          "duty_ratio": 2.0}],
               "body": {"height_m": 1.75, "leg_length_m": 0.9, "thigh_length_m": 0.42, "shank_length_m": 0.4,
                        "ankle_height_m": 0.07, "hip_spacing_m": 0.16, "ankle_spacing_m": 0.16},
               "methods": {"joint_centres": "sphere"}, "spread": {"step_length_m": 0.01},
               "trust": {"speed_mps": True, "step_height_m": "too few steps"}}
    paths["kinematics_json"] = p / "kinematics" / f"{trial}.json"
    write_json(summary, paths["kinematics_json"])

    # sample at 50 Hz: the walker's angles scaled, planned CoM/ZMP/soles
    ns = 150
    ts = np.arange(ns) / 50.0
    ws = walker(ns, 50.0)
    smp: dict[str, object] = {"time_s": ts}
    for j in JOINTS:
        smp[j] = ws[j] * 0.8
    phase = np.array(["squat"] * 20 + ["accelerate"] * 30 + ["steady"] * 60 + ["decelerate"] * 30 + ["stand"] * 10)
    support = np.where(ws["contact_l"] & ws["contact_r"], "double", np.where(ws["contact_l"], "left", "right"))
    smp["phase"], smp["support"] = phase, support
    smp["com_x_m"], smp["com_y_m"], smp["com_z_m"] = 0.1 * ts, 0.02 * np.sin(ts), np.full(ns, 0.45)
    smp["zmp_x_m"], smp["zmp_y_m"] = 0.1 * ts + 0.01, 0.05 * np.sin(ts)
    for s, y in (("l", 0.0625), ("r", -0.0625)):
        smp[f"sole_{s}_x_m"], smp[f"sole_{s}_y_m"], smp[f"sole_{s}_z_m"] = 0.1 * ts, np.full(ns, y), np.zeros(ns)
    fams = {"sines": {"sse": 0.01, "r2": 0.99, "rmse": 0.002}, "fourier": {"sse": 0.02, "r2": 0.98, "rmse": 0.003},
            "gaussian": {"sse": 0.2, "r2": 0.8, "rmse": 0.01}}
    fit = {"chosen": "sines", "n_terms": 8, "stored": "fit", "fallback_reason": "",
           "table": {j: fams for j in JOINTS}, "summary": {f: {"sse": v["sse"] * 12, "r2": v["r2"], "rmse": v["rmse"]}
                                                          for f, v in fams.items()}}
    scaling = {"origin_m": [0.1, 0.0, 0.0], "ratios": {f"k_{i}_{d}": 0.5 for i in ("hip", "ankle")
                                                       for d in ("forward", "lateral", "vertical")}}
    smeta = {"robot": {"name": "minibot", "urdf": "minibot.urdf", "toml": "minibot.toml"}, "source_trial": trial,
             "body": summary["body"],
             "params": {"step_length_m": 0.2, "step_height_m": 0.03, "period_s": 2.0, "speed_mps": 0.1, "duty_ratio": 3.0},
             "steps": [], "fit": fit, "scaling": scaling, "checks": {"limit_violations": 0, "min_zmp_margin_mm": 12.5}}
    paths["sample"] = p / "samples" / f"{trial}.parquet"
    write_parquet(pd.DataFrame(smp), paths["sample"], smeta)
    ver = {"passed": True, "fell": False, "reason": "", "max_tracking_error_deg": 0.12, "rms_tracking_error_deg": 0.05,
           "min_cop_margin_mm": 21.0, "max_foot_slip_mm": 1.1, "max_trunk_tilt_deg": 2.5, "distance_walked_m": 0.29,
           "planned_distance_m": 0.3, "final_position_error_mm": 8.0,
           "by_friction": {"0.8": {"passed": True, "max_tracking_error_deg": 0.12},
                           "0.3": {"passed": True, "max_tracking_error_deg": 0.15}},
           "sample": {"file": f"{trial}.parquet", "sha256": "0" * 64}}
    if verified_cop:
        ver["cop_trace"] = {"time_s": ts[::5].tolist(), "x_m": (0.1 * ts[::5] + 0.012).tolist(),
                            "y_m": (0.05 * np.sin(ts[::5])).tolist()}
    paths["verified"] = p / "verified" / f"{trial}.json"
    write_json(ver, paths["verified"])

    lib = p / "library"
    index = pd.DataFrame({
        "sample_id": [trial, "other"], "source_trial": [trial, "other"], "source_sha256": ["a" * 64, "b" * 64],
        "height_m": [1.75, 1.62], "leg_length_m": [0.9, 0.82], "step_length_m": [0.2, 0.16], "step_height_m": [0.03, 0.025],
        "period_s": [2.0, 1.6], "speed_mps": [0.1, 0.1], "duty_ratio": [3.0, 2.5], "fit_family": ["sines", "sines"],
        "fit_r2": [0.99, 0.97], "max_tracking_error_deg": [0.12, 0.2], "min_cop_margin_mm": [21.0, 15.0],
    })
    paths["index"] = lib / "index.parquet"
    write_parquet(index, paths["index"], {"n_samples": 2})
    write_parquet(pd.DataFrame({"sample_id": [trial] * 3, "time_s": [0.0, 0.02, 0.04]}), lib / "samples.parquet", {})
    if rejected:
        rej = pd.DataFrame({"sample_id": ["bad1"], "source_trial": ["bad1"], "reason": ["fell at t=3.2 s (trunk tilt 41 deg)"],
                            "max_trunk_tilt_deg": [41.0]})
        paths["rejected"] = lib / "rejected.parquet"
        write_parquet(rej, paths["rejected"], {})

    if follow:
        nf = 600
        tf = np.arange(nf) / 20.0
        person = 0.03 * tf
        err = 45 * np.exp(-tf / 8) * np.sin(tf / 2)
        robot = person - 0.6 - err / 1000
        sid = np.where(tf < 12, trial, "other").astype(object)
        sid[:40] = ""  # the real log: no sample during the squat and the first cycle
        ev = np.array([""] * nf, dtype=object)
        ev[0] = "squat"
        ev[240] = "switch"
        ev[500] = "person stopped"
        flog = pd.DataFrame({"time_s": tf, "person_x_m": person, "robot_x_m": robot, "error_mm": err,
                             "sample_id": sid, "event": ev})
        fdir = root / "reports" / "follow" / "f1"
        paths["follow_log"] = fdir / "log.parquet"
        write_parquet(flog, paths["follow_log"], {})
        fsum = {"max_following_error_mm": float(np.max(np.abs(err))), "final_error_mm": float(err[-1]),
                "rms_following_error_mm": float(np.sqrt(np.mean(err ** 2))), "settling_time_s": 14.0, "switches": 1,
                "fell": False, "fall_reason": None, "largest_transition_jump_deg": 1.5,
                "transitions_inside_limits": True, "saturated": False, "trial": "f1",
                "decisions": [{"time_s": 6.0, "person_speed_mps": 0.03, "error_mm": 20.0, "target_speed_mps": 0.032,
                               "best": trial, "s_ret": 0.97, "s_prev": None, "chosen": trial, "saturated": False},
                              {"time_s": 12.0, "person_speed_mps": 0.03, "error_mm": -5.0, "target_speed_mps": 0.029,
                               "best": "other", "s_ret": 0.99, "s_prev": 0.8, "chosen": "other", "saturated": False}],
                "events": [{"time_s": 0.0, "event": "squat"}, {"time_s": 12.0, "event": "switch demo -> other"}]}
        paths["follow_summary"] = fdir / "summary.json"
        write_json(fsum, paths["follow_summary"])
    return paths


def mini_robot(folder: Path) -> Path:
    """A 12-DOF box biped URDF + TOML named by the roles (``<folder>/minibot.urdf``)."""
    folder.mkdir(parents=True, exist_ok=True)
    axes = {"hip_yaw": "0 0 1", "hip_roll": "1 0 0", "hip_pitch": "0 1 0", "knee_pitch": "0 1 0",
            "ankle_pitch": "0 1 0", "ankle_roll": "1 0 0"}
    offsets = {"hip_yaw": "0 {y} -0.05", "hip_roll": "0 0 0", "hip_pitch": "0 0 0", "knee_pitch": "0 0 -0.2",
               "ankle_pitch": "0 0 -0.18", "ankle_roll": "0 0 0"}
    links = ['<link name="pelvis"><visual><geometry><box size="0.1 0.2 0.1"/></geometry></visual></link>']
    joints = []
    for s, y in (("l", 0.0625), ("r", -0.0625)):
        parent = "pelvis"
        for r in ROLES:
            child = f"{r}_link_{s}" if r != "ankle_roll" else f"foot_{s}"
            geom = '<box size="0.16 0.1 0.02"/>' if r == "ankle_roll" else '<cylinder radius="0.02" length="0.05"/>'
            links.append(f'<link name="{child}"><visual><geometry>{geom}</geometry></visual></link>')
            joints.append(
                f'<joint name="{r}_{s}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                f'<origin xyz="{offsets[r].format(y=y)}" rpy="0 0 0"/><axis xyz="{axes[r]}"/>'
                f'<limit lower="-1.6" upper="1.6" effort="100" velocity="5"/></joint>')
            parent = child
    urdf = folder / "minibot.urdf"
    urdf.write_text('<?xml version="1.0"?>\n<robot name="minibot">\n' + "\n".join(links + joints) + "\n</robot>\n")
    (folder / "minibot.toml").write_text(
        'name = "minibot"\nurdf = "minibot.urdf"\nbase_link = "pelvis"\n'
        '[soles.l]\nlink = "foot_l"\noffset_m = [0.0, 0.0, -0.05]\n'
        '[soles.r]\nlink = "foot_r"\noffset_m = [0.0, 0.0, -0.05]\n'
        '[foot]\nlength_m = 0.16\nwidth_m = 0.10\n')
    return urdf
