"""Robot kinematics from the URDF tree: forward kinematics, analytic leg IK, whole-body centre of mass.

API (q is (N, 12) [rad] in ``model.roles`` order, or (12,) for one pose; outputs then drop the N axis):
    link_transforms(model, q, base_pos=None, base_rot=None) -> (N, L, 4, 4)  every link frame, order
                                                               ``model.link_names``; base frame by default
    link_pose(model, q, link, ...)                  -> (N, 4, 4)
    sole_poses(model, q, base_pos=None, base_rot=None) -> {"l": Pose, "r": Pose}  sole centres; the sole
                                                               frame is aligned with the base at q = 0
    leg_ik(model, side, sole_pos, sole_rot=None, *, pelvis_pos=None, pelvis_rot=None) -> (N, 6)
                                                               hip yaw, roll, pitch, knee, ankle pitch, roll
    legs_ik(model, sole_l_pos, sole_r_pos, sole_l_rot=None, sole_r_rot=None, *, pelvis_pos=None,
            pelvis_rot=None) -> (N, 12)                        both legs, ``model.roles`` order
    centre_of_mass(model, q, base_pos=None, base_rot=None) -> (N, 3)   whole-body CoM [m] from URDF masses
    rot_x(a), rot_y(a), rot_z(a) -> (..., 3, 3);  pelvis_rotation(yaw, roll, pitch) = Rz Rx Ry (contracts)
    Pose                                             NamedTuple(pos (N, 3) [m], rot (N, 3, 3))

Frames: base_pos / base_rot (= pelvis_pos / pelvis_rot) place the URDF base link frame in the world
((N, 3) [m], (N, 3, 3)); omitted, everything is in the base frame. Forward kinematics walks the URDF
joints (origins, rpy, axes) and so works for any tree; only the IK relies on the leg structure that
``load_robot`` checks (hip axes meet, ankle axes meet, leg straight at zero).

IK derivation (per leg, all in the pelvis frame, rotations relative to the zero pose). With joints
q1..q6 = hip yaw, roll, pitch, knee, ankle pitch, roll about Z, X, Y, Y, Y, X the foot orientation is
``R = Rz(q1) Rx(q2) Ry(q3 + q4 + q5) Rx(q6)`` and ``hip - ankle = R_thigh (0,0,A) + R_shank (0,0,B)``
(A thigh, B shank). The ankle centre is ``p_sole - R d`` (d = ankle->sole offset). In the foot frame the
vector ankle->hip is ``r = R^T (hip - ankle) = Rx(-q6) Ry(-q5) [Ry(-q4)(0,0,A) + (0,0,B)]``, so
``|r|^2 = A^2 + B^2 + 2AB cos q4`` (knee >= 0), ``q6 = atan(r_y / r_z)`` (|q6| < 90 deg), and q5 is the angle between
``(r_x, r_y sin q6 + r_z cos q6)`` and ``(-A sin q4, A cos q4 + B)`` in the sagittal plane. Then
``Rz(q1) Rx(q2) Ry(q3) = R Rx(-q6) Ry(-(q4 + q5))`` gives q1 = atan2(-M01, M11), q2 = asin(M21),
q3 = atan2(-M20, M22). Targets further than A + B from the hip raise UnreachableError.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.errors import UnreachableError
from pipeline.robot.model import JOINT_TYPES, ROLES, SIDES, RobotModel

__all__ = [
    "Pose", "centre_of_mass", "leg_ik", "legs_ik", "link_pose", "link_transforms", "pelvis_rotation",
    "rot_x", "rot_y", "rot_z", "sole_poses",
]


class Pose(NamedTuple):
    """Positions (N, 3) [m] and rotation matrices (N, 3, 3)."""

    pos: np.ndarray
    rot: np.ndarray


def _rot(axis: int, a: np.ndarray | float) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def rot_x(a: np.ndarray | float) -> np.ndarray:
    """Rotation about x by a [rad], shape a.shape + (3, 3)."""
    return _rot(0, a)


def rot_y(a: np.ndarray | float) -> np.ndarray:
    """Rotation about y by a [rad], shape a.shape + (3, 3)."""
    return _rot(1, a)


def rot_z(a: np.ndarray | float) -> np.ndarray:
    """Rotation about z by a [rad], shape a.shape + (3, 3)."""
    return _rot(2, a)


def pelvis_rotation(yaw: np.ndarray | float, roll: np.ndarray | float, pitch: np.ndarray | float) -> np.ndarray:
    """The contracts' pelvis orientation Rz(yaw) Rx(roll) Ry(pitch) [rad] -> (..., 3, 3)."""
    return rot_z(yaw) @ rot_x(roll) @ rot_y(pitch)


def _axis_angle(axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rodrigues: (N,) angles about a unit axis -> (N, 3, 3)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(q)[:, None, None], np.cos(q)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _as_q(q: np.ndarray) -> tuple[np.ndarray, bool]:
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    q2 = q[None, :] if single else q
    if q2.ndim != 2 or q2.shape[1] != len(ROLES):
        raise ValueError(f"q must be (N, {len(ROLES)}) or ({len(ROLES)},) [rad] in model.roles order, found {q.shape}")
    return q2, single


def _base(n: int, base_pos: np.ndarray | None, base_rot: np.ndarray | None) -> np.ndarray:
    t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    if base_rot is not None:
        t[:, :3, :3] = np.broadcast_to(np.asarray(base_rot, dtype=float), (n, 3, 3))
    if base_pos is not None:
        t[:, :3, 3] = np.broadcast_to(np.asarray(base_pos, dtype=float), (n, 3))
    return t


def link_transforms(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
                    base_rot: np.ndarray | None = None) -> np.ndarray:
    """Every link frame for joint angles q: (N, L, 4, 4), links in ``model.link_names`` order.

    q: (N, 12) or (12,) [rad], ``model.roles`` order; joints that play no role stay at 0.
    base_pos (N, 3) or (3,) [m], base_rot (N, 3, 3) or (3, 3): the base link frame in the world.
    """
    q2, single = _as_q(q)
    n = q2.shape[0]
    out = np.empty((n, len(model.links), 4, 4))
    out[:, model.link_index(model.base_link)] = _base(n, base_pos, base_rot)
    role_col = {name: i for i, name in enumerate(model.joint_names)}
    for j in model.joints:
        parent = out[:, model.link_index(j.parent)]
        t = parent @ j.origin
        if j.type != "fixed":
            col = role_col.get(j.name)
            angle = q2[:, col] if col is not None else np.zeros(n)
            if j.type == "prismatic":
                move = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
                move[:, :3, 3] = angle[:, None] * j.axis
                t = t @ move
            else:
                move = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
                move[:, :3, :3] = _axis_angle(j.axis, angle)
                t = t @ move
        out[:, model.link_index(j.child)] = t
    return out[0] if single else out


def link_pose(model: RobotModel, q: np.ndarray, link: str, base_pos: np.ndarray | None = None,
              base_rot: np.ndarray | None = None) -> np.ndarray:
    """The frame of one link: (N, 4, 4) (or (4, 4) for a single q)."""
    return link_transforms(model, q, base_pos, base_rot)[..., model.link_index(link), :, :]


def sole_poses(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
               base_rot: np.ndarray | None = None) -> dict[str, Pose]:
    """Sole-centre poses {"l", "r"}: pos (N, 3) [m], rot (N, 3, 3); frame = base frame at q = 0."""
    frames = link_transforms(model, q, base_pos, base_rot)
    out = {}
    for side in SIDES:
        leg = model.legs[side]
        t = frames[..., model.link_index(leg.sole_link), :, :]
        pos = t[..., :3, :3] @ leg.sole_link_offset_m + t[..., :3, 3]
        out[side] = Pose(pos, t[..., :3, :3] @ leg.foot_rot0.T)
    return out


def centre_of_mass(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
                   base_rot: np.ndarray | None = None) -> np.ndarray:
    """Whole-body centre of mass (N, 3) [m] from the URDF link masses and CoM offsets."""
    frames = link_transforms(model, q, base_pos, base_rot)
    masses = np.array([lk.mass_kg for lk in model.links])
    coms = np.stack([lk.com_m for lk in model.links])  # (L, 3)
    world = np.einsum("...lij,lj->...li", frames[..., :3, :3], coms) + frames[..., :3, 3]
    return np.einsum("...li,l->...i", world, masses) / masses.sum()


def _targets(pos: np.ndarray, rot: np.ndarray | None, pelvis_pos: np.ndarray | None,
             pelvis_rot: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, bool]:
    pos = np.asarray(pos, dtype=float)
    single = pos.ndim == 1
    p = np.atleast_2d(pos)
    if p.shape[-1] != 3 or p.ndim != 2:
        raise ValueError(f"sole positions must be (N, 3) or (3,) [m], found {pos.shape}")
    n = p.shape[0]
    r = np.broadcast_to(np.eye(3), (n, 3, 3)) if rot is None else np.broadcast_to(np.asarray(rot, float), (n, 3, 3))
    if pelvis_pos is not None or pelvis_rot is not None:
        rp = np.broadcast_to(np.eye(3) if pelvis_rot is None else np.asarray(pelvis_rot, float), (n, 3, 3))
        pp = np.broadcast_to(np.zeros(3) if pelvis_pos is None else np.asarray(pelvis_pos, float), (n, 3))
        rpt = np.swapaxes(rp, -1, -2)
        p = np.einsum("nij,nj->ni", rpt, p - pp)
        r = rpt @ r
    return p, r, single


def leg_ik(model: RobotModel, side: str, sole_pos: np.ndarray, sole_rot: np.ndarray | None = None, *,
           pelvis_pos: np.ndarray | None = None, pelvis_rot: np.ndarray | None = None,
           tol_m: float = 1e-9) -> np.ndarray:
    """Analytic IK of one leg: joint angles (N, 6) [rad]: hip yaw, roll, pitch, knee, ankle pitch, roll.

    sole_pos (N, 3) [m] and sole_rot (N, 3, 3) (identity = flat, facing +x) are the sole-centre targets;
    in the pelvis frame, or in the world if pelvis_pos (N, 3) / pelvis_rot (N, 3, 3) are given. The knee
    solution is the one with knee >= 0 (flexion). Joint limits are not applied here.
    Raises UnreachableError (first offending sample) when the ankle centre is more than thigh + shank
    (+ tol_m) from the hip centre; within tol_m the leg is taken as straight.
    """
    if side not in SIDES:
        raise ValueError(f"side must be 'l' or 'r', found {side!r}")
    p, r, single = _targets(sole_pos, sole_rot, pelvis_pos, pelvis_rot)
    leg = model.legs[side]
    a, b = leg.thigh_m, leg.shank_m
    ankle = p - np.einsum("nij,j->ni", r, leg.sole_offset_m)
    rt = np.swapaxes(r, -1, -2)
    v = np.einsum("nij,nj->ni", rt, leg.hip_m - ankle)  # ankle -> hip in the foot frame
    dist = np.linalg.norm(v, axis=1)
    bad = (dist > a + b + tol_m) | (dist < abs(a - b) - tol_m) | ~np.isfinite(dist)
    if bad.any():
        i = int(np.argmax(bad))
        raise UnreachableError(side, float(dist[i]), a + b, index=i)
    cos_knee = np.clip((dist**2 - a**2 - b**2) / (2.0 * a * b), -1.0, 1.0)
    knee = np.arccos(cos_knee)
    # ankle roll in (-90, 90) deg: (q5, q6) and (q5', q6 + pi) reach the same point; the joint limits
    # choose the first. u_z < 0 then means a knee bent so far that the hip is "below" the ankle axis.
    flip = np.where(v[:, 2] < 0.0, -1.0, 1.0)
    roll = np.arctan2(flip * v[:, 1], flip * v[:, 2])
    uz = v[:, 1] * np.sin(roll) + v[:, 2] * np.cos(roll)
    pitch = np.arctan2(-a * np.sin(knee), a * np.cos(knee) + b) - np.arctan2(v[:, 0], uz)
    m = r @ rot_x(-roll) @ rot_y(-(knee + pitch))
    hip_yaw = np.arctan2(-m[:, 0, 1], m[:, 1, 1])
    hip_roll = np.arcsin(np.clip(m[:, 2, 1], -1.0, 1.0))
    hip_pitch = np.arctan2(-m[:, 2, 0], m[:, 2, 2])
    out = np.stack([hip_yaw, hip_roll, hip_pitch, knee, pitch, roll], axis=1)
    return out[0] if single else out


def legs_ik(model: RobotModel, sole_l_pos: np.ndarray, sole_r_pos: np.ndarray, sole_l_rot: np.ndarray | None = None,
            sole_r_rot: np.ndarray | None = None, *, pelvis_pos: np.ndarray | None = None,
            pelvis_rot: np.ndarray | None = None, tol_m: float = 1e-9) -> np.ndarray:
    """Both legs' IK: (N, 12) [rad] in ``model.roles`` order (see leg_ik for the arguments)."""
    ql = leg_ik(model, "l", sole_l_pos, sole_l_rot, pelvis_pos=pelvis_pos, pelvis_rot=pelvis_rot, tol_m=tol_m)
    qr = leg_ik(model, "r", sole_r_pos, sole_r_rot, pelvis_pos=pelvis_pos, pelvis_rot=pelvis_rot, tol_m=tol_m)
    return np.concatenate([ql, qr], axis=-1)


assert len(JOINT_TYPES) * len(SIDES) == len(ROLES)
