"""Every constraint of a sample, recomputed from the stored trajectory with the robot's forward kinematics.

Nothing here trusts the plan: joint angles are read back from the sample's columns, the robot's FK puts
the soles and the whole-body CoM in the world (pelvis upright at the stored pelvis positions), and from
those the checks measure:

- joint angle violations (samples outside [lower, upper]) and joint velocity violations (central
  differences of the stored angles against the velocity limits), per joint;
- sole pitch and roll while the foot is on the ground [deg];
- the lowest point of each foot box (its four bottom corners) against the floor [m];
- the ZMP margin: signed distance of the planned ZMP (the stored ``zmp_*`` columns) to the edge of the
  support polygon (the feet on the ground, from FK), positive inside [m]; and the same for the
  multi-body ZMP of the stored joints (every link's mass and acceleration, from FK:
  ``balance.robot_zmp``) with the base placed so that the stance feet stay where the plan has them,
  which is what the robot's feet feel when it tracks the joints (joint errors move the trunk, not the
  feet);
- how far the FK soles are from the planned soles while on the ground (slip of the plan) [m].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from pipeline.retarget import balance
from pipeline.robot import kinematics as kin
from pipeline.robot.model import RobotModel

@dataclass(frozen=True)
class Thresholds:
    """What a sample must satisfy: tilt [deg], ZMP margins [m], floor tolerance [m], angle tol [rad]."""

    max_sole_tilt_deg: float = 0.5
    min_zmp_margin_m: float = 0.010
    min_multibody_zmp_margin_m: float = 0.005
    floor_tolerance_m: float = 0.001
    max_contact_error_m: float = 0.002
    angle_tolerance_rad: float = 1e-9


def joint_matrix(df: pd.DataFrame, model: RobotModel) -> np.ndarray:
    """(N, 12) joint angles [rad] in ``model.roles`` order from the sample's URDF-named columns."""
    return df[list(model.joint_names)].to_numpy(dtype=float)


def sole_tilt(rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pitch, roll) [rad] of sole frames (N, 3, 3): the tilt of the sole normal about y and x."""
    normal = rot[..., :, 2]
    pitch = np.arctan2(normal[..., 0], normal[..., 2])
    roll = np.arctan2(-normal[..., 1], normal[..., 2])
    return pitch, roll


def foot_corners(pos: np.ndarray, rot: np.ndarray, length_m: float, width_m: float) -> np.ndarray:
    """(N, 4, 3) bottom corners of a foot box centred on the sole centre."""
    c = np.array([[sx * length_m / 2, sy * width_m / 2, 0.0] for sx in (1, -1) for sy in (1, -1)])
    return np.einsum("nij,kj->nki", rot, c) + pos[:, None, :]


def _base_from_stance(df: pd.DataFrame, soles: dict[str, kin.Pose], contact: dict[str, np.ndarray],
                      pelvis: np.ndarray, dt: float) -> np.ndarray:
    """Base positions (N, 3) [m] that put the feet on the ground where the plan has them."""
    from scipy.ndimage import uniform_filter1d

    size = max(1, int(round(0.2 / dt)))
    shift = np.zeros_like(pelvis)
    weight = np.zeros(pelvis.shape[0])
    for s in ("l", "r"):
        planned = df[[f"sole_{s}_x_m", f"sole_{s}_y_m", f"sole_{s}_z_m"]].to_numpy(dtype=float)
        w = uniform_filter1d(uniform_filter1d(contact[s].astype(float), size, mode="nearest"), size, mode="nearest")
        shift += w[:, None] * (planned - soles[s].pos)
        weight += w
    return pelvis + shift / np.maximum(weight, 1e-9)[:, None]


def check_sample(df: pd.DataFrame, model: RobotModel, thresholds: Thresholds = Thresholds()) -> dict[str, Any]:
    """Recompute every constraint of a sample frame (the processed/samples columns) with the robot FK.

    Returns a JSON-able dict: per-constraint figures, ``passed`` (bool) and ``reasons`` (list of str).
    """
    t = df["time_s"].to_numpy(dtype=float)
    q = joint_matrix(df, model)
    pelvis = df[["pelvis_x_m", "pelvis_y_m", "pelvis_z_m"]].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    support = df["support"].astype(str).to_numpy()
    contact = {"l": np.isin(support, ("double", "left")), "r": np.isin(support, ("double", "right"))}
    names = list(model.joint_names)

    below = q < model.lower - thresholds.angle_tolerance_rad
    above = q > model.upper + thresholds.angle_tolerance_rad
    angle_viol = {n: int(c) for n, c in zip(names, (below | above).sum(axis=0), strict=True)}
    vel = np.gradient(q, dt, axis=0)
    vel_ratio = np.abs(vel) / model.velocity
    vel_viol = {n: int(c) for n, c in zip(names, (vel_ratio > 1.0).sum(axis=0), strict=True)}

    soles = kin.sole_poses(model, q, base_pos=pelvis)
    out: dict[str, Any] = {}
    tilt_max = 0.0
    floor_min = np.inf
    contact_err = 0.0
    for s in ("l", "r"):
        pitch, roll = sole_tilt(soles[s].rot)
        c = contact[s]
        tp = float(np.degrees(np.abs(pitch[c]).max())) if c.any() else 0.0
        tr = float(np.degrees(np.abs(roll[c]).max())) if c.any() else 0.0
        out[f"sole_{s}_max_pitch_deg"] = tp
        out[f"sole_{s}_max_roll_deg"] = tr
        tilt_max = max(tilt_max, tp, tr)
        corners = foot_corners(soles[s].pos, soles[s].rot, model.foot_length_m, model.foot_width_m)
        floor_min = min(floor_min, float(corners[:, :, 2].min()))
        planned = df[[f"sole_{s}_x_m", f"sole_{s}_y_m", f"sole_{s}_z_m"]].to_numpy(dtype=float)
        if c.any():
            contact_err = max(contact_err, float(np.linalg.norm(soles[s].pos[c] - planned[c], axis=1).max()))

    zmp_plan = df[["zmp_x_m", "zmp_y_m"]].to_numpy(dtype=float)
    margin_plan = balance.support_margins_of_soles(zmp_plan, soles, contact, model.foot_length_m, model.foot_width_m)
    com = kin.centre_of_mass(model, q, base_pos=pelvis)
    # On the real (or simulated) robot the feet on the ground stay put and joint errors move the trunk
    # instead: put the base where the stance feet are at their planned places (weights smoothed over
    # 0.2 s, so that support changes do not themselves look like accelerations), then take the
    # multi-body ZMP. Millimetre ripples of a fit at a few Hz show up here, not in the ideal base path.
    base = _base_from_stance(df, soles, contact, pelvis, dt)
    soles_b = kin.sole_poses(model, q, base_pos=base)
    zmp_mb = balance.robot_zmp(model, t, q, base)
    margin_mb = balance.support_margins_of_soles(zmp_mb, soles_b, contact, model.foot_length_m, model.foot_width_m)
    com_plan = df[["com_x_m", "com_y_m", "com_z_m"]].to_numpy(dtype=float)

    out.update({
        "joint_angle_violations": angle_viol,
        "joint_angle_violations_total": int(sum(angle_viol.values())),
        "joint_velocity_violations": vel_viol,
        "joint_velocity_violations_total": int(sum(vel_viol.values())),
        "max_velocity_ratio": float(vel_ratio.max()),
        "min_angle_margin_rad": float(np.min(np.minimum(q - model.lower, model.upper - q))),
        "max_sole_tilt_deg": tilt_max,
        "min_foot_height_m": floor_min,
        "max_contact_sole_error_m": contact_err,
        "min_zmp_margin_m": float(margin_plan.min()),
        "min_multibody_zmp_margin_m": float(margin_mb.min()),
        "max_com_plan_error_m": float(np.linalg.norm(com - com_plan, axis=1).max()),
    })
    reasons = []
    if out["joint_angle_violations_total"]:
        bad = [n for n, c in angle_viol.items() if c]
        reasons.append(f"joint angle limits exceeded ({', '.join(bad)})")
    if out["joint_velocity_violations_total"]:
        bad = [n for n, c in vel_viol.items() if c]
        reasons.append(f"joint velocity limits exceeded ({', '.join(bad)}; {out['max_velocity_ratio']:.2f} x limit)")
    if tilt_max >= thresholds.max_sole_tilt_deg:
        reasons.append(f"sole tilt {tilt_max:.2f} deg in contact (limit {thresholds.max_sole_tilt_deg} deg)")
    if floor_min < -thresholds.floor_tolerance_m:
        reasons.append(f"foot {-floor_min * 1000:.1f} mm below the floor")
    if contact_err > thresholds.max_contact_error_m:
        reasons.append(f"sole {contact_err * 1000:.1f} mm from its planned place while on the ground")
    if out["min_zmp_margin_m"] < thresholds.min_zmp_margin_m:
        reasons.append(f"planned ZMP margin {out['min_zmp_margin_m'] * 1000:.1f} mm "
                       f"(needs {thresholds.min_zmp_margin_m * 1000:.0f} mm)")
    if out["min_multibody_zmp_margin_m"] < thresholds.min_multibody_zmp_margin_m:
        reasons.append(f"multi-body ZMP margin {out['min_multibody_zmp_margin_m'] * 1000:.1f} mm "
                       f"(needs {thresholds.min_multibody_zmp_margin_m * 1000:.0f} mm)")
    out["passed"] = not reasons
    out["reasons"] = reasons
    return out
