"""A small analytic human walk in the kinematics contract, for tests and benchmarks of the retarget stage.

Not a model of human gait (the synth stage is): feet move flat from step to step with a heel-to-toe-free
swing, the pelvis moves forward at constant speed with a small vertical and lateral sway, and the joint
angles come from a planar two-link leg. It has exactly what retarget reads (docs/contracts.md,
processed/kinematics): joint centres, pelvis, joint angles, sole centres, contacts, and the JSON keys
(body, steps, events, walking parameters), so the stage can be tested in a second without the other
stages.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipeline.retarget.fit import smootherstep

SIDES = ("l", "r")


def example_kinematics(
    *,
    n_cycles: int = 4,
    period_s: float = 1.1,
    step_length_m: float = 1.3,
    duty_single_fraction: float = 0.38,
    step_height_m: float = 0.08,
    leg_length_m: float = 0.90,
    thigh_m: float = 0.43,
    shank_m: float = 0.41,
    ankle_height_m: float = 0.07,
    hip_spacing_m: float = 0.18,
    ankle_spacing_m: float = 0.20,
    rate_hz: float = 100.0,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A person walking ``n_cycles`` gait cycles (plus a start and a stop step), in the kinematics contract.

    Args:
        period_s: stride time [s]; step_length_m: one foot's forward travel per swing [m];
        duty_single_fraction: swing (= the other foot's single support) as a fraction of the period.
    Returns: (per-frame frame, JSON dict) as processed/kinematics/<t>.parquet and .json hold them.
    """
    swing = duty_single_fraction * period_s
    half = period_s / 2
    ds = half - swing
    n_steps = 2 * n_cycles + 2
    # left starts: the left foot lifts at t0, right lifts half a period later, ...
    t0 = 0.5
    duration = t0 + n_steps * half + 1.0
    t = np.arange(int(duration * rate_hz) + 1) / rate_hz
    n = t.size
    soles = {s: np.zeros((n, 3)) for s in SIDES}
    contact = {s: np.ones(n, dtype=bool) for s in SIDES}
    y0 = {"l": ankle_spacing_m / 2, "r": -ankle_spacing_m / 2}
    for s in SIDES:
        soles[s][:, 1] = y0[s]
    events: list[dict[str, Any]] = []
    steps: list[dict[str, Any]] = []
    x = {"l": 0.0, "r": 0.0}
    for k in range(n_steps):
        side = SIDES[k % 2]
        lift = t0 + k * half
        land = lift + swing
        # first and last steps are half steps (start from / stop at feet side by side)
        if k == 0 or k == n_steps - 1:
            d = step_length_m / 2
        else:
            d = step_length_m
        x0, x1 = x[side], x[side] + d
        sel = (t > lift) & (t < land)
        u = (t[sel] - lift) / swing
        soles[side][sel, 0] = x0 + d * smootherstep(u)
        soles[side][sel, 2] = step_height_m * np.sin(np.pi * u) ** 2
        soles[side][t >= land, 0] = x1
        contact[side][sel] = False
        x[side] = x1
        events.append({"side": side, "kind": "toe_off", "time_s": float(lift)})
        events.append({"side": side, "kind": "heel_strike", "time_s": float(land)})
        steps.append({"side": side, "start_s": float(lift), "end_s": float(land), "step_length_m": d,
                      "step_height_m": step_height_m, "stride_time_s": period_s, "speed_mps": d / period_s,
                      "single_support_s": swing * 2, "double_support_s": ds * 2,
                      "duty_ratio": swing / ds})
    # pelvis: the mid-point of the feet smoothed forward, a little vertical and lateral sway
    mid = (soles["l"][:, 0] + soles["r"][:, 0]) / 2
    kernel = int(half * rate_hz)
    pad = np.pad(mid, kernel, mode="edge")
    px = np.convolve(pad, np.ones(2 * kernel + 1) / (2 * kernel + 1), mode="same")[kernel:-kernel]
    walking = (t > t0) & (t < t0 + n_steps * half)
    sway = np.where(walking, 0.02 * np.sin(2 * np.pi * (t - t0) / period_s), 0.0)
    bob = np.where(walking, 0.01 * np.cos(4 * np.pi * (t - t0) / period_s), 0.0)
    hip_h = leg_length_m - 0.03
    pelvis = np.column_stack([px, sway, hip_h + bob])
    df: dict[str, Any] = {"time_s": t}
    hips = {}
    for s in SIDES:
        hips[s] = pelvis + np.array([0.0, hip_spacing_m / 2 if s == "l" else -hip_spacing_m / 2, 0.0])
    angles: dict[str, np.ndarray] = {}
    for s in SIDES:
        ankle = soles[s] + np.array([0.0, 0.0, ankle_height_m])
        v = ankle - hips[s]
        dist = np.linalg.norm(v[:, [0, 2]], axis=1)
        dist = np.minimum(dist, (thigh_m + shank_m) * 0.999)
        knee = np.arccos(np.clip((dist**2 - thigh_m**2 - shank_m**2) / (2 * thigh_m * shank_m), -1, 1))
        leg_dir = np.arctan2(v[:, 0], -v[:, 2])  # forward angle of the hip->ankle line
        alpha = np.arcsin(np.clip(shank_m * np.sin(knee) / dist, -1, 1))
        hip_pitch = -(leg_dir + alpha)
        ankle_pitch = -(hip_pitch + knee)
        thigh_dir = -hip_pitch
        knee_pos = hips[s] + np.column_stack([thigh_m * np.sin(thigh_dir), np.zeros(n), -thigh_m * np.cos(thigh_dir)])
        angles.update({f"hip_yaw_{s}": np.zeros(n), f"hip_roll_{s}": np.arctan2(v[:, 1], -v[:, 2]) * 0.0,
                       f"hip_pitch_{s}": hip_pitch, f"knee_pitch_{s}": knee, f"ankle_pitch_{s}": ankle_pitch,
                       f"ankle_roll_{s}": np.zeros(n)})
        for name, arr in (("hip", hips[s]), ("knee", knee_pos), ("ankle", ankle)):
            for i, ax in enumerate("xyz"):
                df[f"{name}_centre_{s}_{ax}"] = arr[:, i]
    for i, ax in enumerate("xyz"):
        df[f"pelvis_{ax}"] = pelvis[:, i]
    df["pelvis_yaw"] = np.zeros(n)
    df["pelvis_roll"] = np.zeros(n)
    df["pelvis_pitch"] = np.zeros(n)
    for s in SIDES:
        for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll"):
            df[f"{j}_{s}"] = angles[f"{j}_{s}"]
    for s in SIDES:
        for i, ax in enumerate("xyz"):
            df[f"sole_{s}_{ax}"] = soles[s][:, i]
    for s in SIDES:
        df[f"contact_{s}"] = contact[s]
    frame = pd.DataFrame(df)
    info = {
        "speed_mps": step_length_m / period_s,
        "stride_time_s": period_s,
        "step_length_m": step_length_m,
        "step_height_m": step_height_m,
        "cadence_steps_per_min": 120 / period_s,
        "single_support_s": 2 * swing,
        "double_support_s": 2 * ds,
        "duty_ratio": swing / ds,
        "events": sorted(events, key=lambda e: e["time_s"]),
        "steps": steps,
        "body": {
            "height_m": leg_length_m / 0.53,
            "leg_length_m": leg_length_m,
            "thigh_length_m": thigh_m,
            "shank_length_m": shank_m,
            "ankle_height_m": ankle_height_m,
            "hip_spacing_m": hip_spacing_m,
            "ankle_spacing_m": ankle_spacing_m,
        },
        "methods": {"all": "pipeline.retarget.example"},
        "trust": {},
        "spread": {},
    }
    return frame, info
