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
    link_coms(model, q, base_pos=None, base_rot=None) -> (N, L, 3)     every link's CoM [m]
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
    "Pose", "centre_of_mass", "leg_ik", "legs_ik", "link_coms", "link_pose", "link_transforms",
    "pelvis_rotation", "rot_x", "rot_y", "rot_z", "sole_poses",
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


def _as_q(q: np.ndarray) -> tuple[np.ndarray, bool]:
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    q2 = q[None, :] if single else q
    if q2.ndim != 2 or q2.shape[1] != len(ROLES):
        raise ValueError(f"q must be (N, {len(ROLES)}) or ({len(ROLES)},) [rad] in model.roles order, found {q.shape}")
    return q2, single


def _mul(a, b):  # type: ignore[no-untyped-def]
    """a * b where either may be a Python float; exact 0.0 and 1.0 floats short-cut (sparse constants)."""
    if isinstance(a, float):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
    if isinstance(b, float):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
    return a * b


def _add(a, b):  # type: ignore[no-untyped-def]
    if isinstance(a, float) and a == 0.0:
        return b
    if isinstance(b, float) and b == 0.0:
        return a
    return a + b


def _mm(a: list, b: list) -> list:
    """3x3 product of nested lists whose entries are floats or (N,) arrays."""
    out = []
    for i in range(3):
        row = []
        for k in range(3):
            acc = _mul(a[i][0], b[0][k])
            acc = _add(acc, _mul(a[i][1], b[1][k]))
            acc = _add(acc, _mul(a[i][2], b[2][k]))
            row.append(acc)
        out.append(row)
    return out


def _mv(a: list, v: list) -> list:
    return [_add(_add(_mul(a[i][0], v[0]), _mul(a[i][1], v[1])), _mul(a[i][2], v[2])) for i in range(3)]


def _consts(m: np.ndarray) -> list:
    return [[float(x) for x in row] for row in m]


def _axis_rotation(axis: np.ndarray, angle: np.ndarray) -> list:
    """Rodrigues I + sin q K + (1 - cos q) K^2 as a nested list, constants kept as floats."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    k2 = k @ k
    s, omc = np.sin(angle), 1.0 - np.cos(angle)
    out = []
    for i in range(3):
        row = []
        for j in range(3):
            e = 1.0 if i == j else 0.0
            e = _add(e, _mul(float(k[i, j]), s))
            e = _add(e, _mul(float(k2[i, j]), omc))
            row.append(e)
        out.append(row)
    return out


def _chain(model: RobotModel, q2: np.ndarray, base_pos: np.ndarray | None,
           base_rot: np.ndarray | None) -> dict[str, tuple[list, list]]:
    """Per link (rotation as a nested 3x3 list, position as a 3-list) of floats or (N,) arrays.

    Structure of arrays: batched 3x3 products of (N, 3, 3) stacks are slow in numpy (a dispatch per
    matrix); entry-wise (N,) arithmetic that skips the many exact zeros of URDF origins is ~5x faster.
    """
    n = q2.shape[0]
    if base_rot is None:
        r0: list = _consts(np.eye(3))
    else:
        br = np.broadcast_to(np.asarray(base_rot, dtype=float), (n, 3, 3))
        r0 = [[np.ascontiguousarray(br[:, i, j]) for j in range(3)] for i in range(3)]
    if base_pos is None:
        p0: list = [0.0, 0.0, 0.0]
    else:
        bp = np.broadcast_to(np.asarray(base_pos, dtype=float), (n, 3))
        p0 = [np.ascontiguousarray(bp[:, i]) for i in range(3)]
    frames: dict[str, tuple[list, list]] = {model.base_link: (r0, p0)}
    role_col = {name: i for i, name in enumerate(model.joint_names)}
    for j in model.joints:
        r_par, p_par = frames[j.parent]
        t_o = j.origin
        r_o = _consts(t_o[:3, :3])
        p = [_add(p_par[i], v) for i, v in enumerate(_mv(r_par, [float(x) for x in t_o[:3, 3]]))]
        r = _mm(r_par, r_o)
        col = role_col.get(j.name)
        if j.type != "fixed" and col is not None:
            angle = q2[:, col]
            if j.type == "prismatic":
                d = _mv(r, [float(x) for x in j.axis])
                p = [_add(p[i], _mul(d[i], angle)) for i in range(3)]
            else:
                r = _mm(r, _axis_rotation(j.axis, angle))
        frames[j.child] = (r, p)
    return frames


def _stack_rot(r: list, n: int) -> np.ndarray:
    out = np.empty((n, 3, 3))
    for i in range(3):
        for k in range(3):
            out[:, i, k] = r[i][k]
    return out


def _stack_pos(p: list, n: int) -> np.ndarray:
    out = np.empty((n, 3))
    for i in range(3):
        out[:, i] = p[i]
    return out


def link_transforms(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
                    base_rot: np.ndarray | None = None) -> np.ndarray:
    """Every link frame for joint angles q: (N, L, 4, 4), links in ``model.link_names`` order.

    q: (N, 12) or (12,) [rad], ``model.roles`` order; joints that play no role stay at 0.
    base_pos (N, 3) or (3,) [m], base_rot (N, 3, 3) or (3, 3): the base link frame in the world.
    """
    q2, single = _as_q(q)
    n = q2.shape[0]
    frames = _chain(model, q2, base_pos, base_rot)
    out = np.zeros((n, len(model.links), 4, 4))
    out[..., 3, 3] = 1.0
    for name, (r, p) in frames.items():
        i = model.link_index(name)
        for a in range(3):
            for b in range(3):
                out[:, i, a, b] = r[a][b]
            out[:, i, a, 3] = p[a]
    return out[0] if single else out


def link_pose(model: RobotModel, q: np.ndarray, link: str, base_pos: np.ndarray | None = None,
              base_rot: np.ndarray | None = None) -> np.ndarray:
    """The frame of one link: (N, 4, 4) (or (4, 4) for a single q)."""
    return link_transforms(model, q, base_pos, base_rot)[..., model.link_index(link), :, :]


def sole_poses(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
               base_rot: np.ndarray | None = None) -> dict[str, Pose]:
    """Sole-centre poses {"l", "r"}: pos (N, 3) [m], rot (N, 3, 3); frame = base frame at q = 0."""
    q2, single = _as_q(q)
    n = q2.shape[0]
    frames = _chain(model, q2, base_pos, base_rot)
    out = {}
    for side in SIDES:
        leg = model.legs[side]
        r, p = frames[leg.sole_link]
        pos = _stack_pos([_add(p[i], v) for i, v in enumerate(_mv(r, [float(x) for x in leg.sole_link_offset_m]))], n)
        rot = _stack_rot(_mm(r, _consts(leg.foot_rot0.T)), n)
        out[side] = Pose(pos[0], rot[0]) if single else Pose(pos, rot)
    return out


def link_coms(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
              base_rot: np.ndarray | None = None) -> np.ndarray:
    """Every link's centre of mass (N, L, 3) [m], links in ``model.link_names`` order."""
    q2, single = _as_q(q)
    n = q2.shape[0]
    frames = _chain(model, q2, base_pos, base_rot)
    out = np.empty((n, len(model.links), 3))
    for i, lk in enumerate(model.links):
        r, p = frames[lk.name]
        c = _mv(r, [float(x) for x in lk.com_m])
        for a in range(3):
            out[:, i, a] = _add(p[a], c[a])
    return out[0] if single else out


def centre_of_mass(model: RobotModel, q: np.ndarray, base_pos: np.ndarray | None = None,
                   base_rot: np.ndarray | None = None) -> np.ndarray:
    """Whole-body centre of mass (N, 3) [m] from the URDF link masses and CoM offsets."""
    q2, single = _as_q(q)
    n = q2.shape[0]
    frames = _chain(model, q2, base_pos, base_rot)
    total: list = [0.0, 0.0, 0.0]
    mass = 0.0
    for lk in model.links:
        if lk.mass_kg == 0.0:
            continue
        r, p = frames[lk.name]
        c = _mv(r, [float(x) for x in lk.com_m])
        total = [_add(total[i], _mul(float(lk.mass_kg), _add(p[i], c[i]))) for i in range(3)]
        mass += lk.mass_kg
    com = _stack_pos([_mul(1.0 / mass, v) for v in total], n)
    return com[0] if single else com


def _targets(pos: np.ndarray, rot: np.ndarray | None, pelvis_pos: np.ndarray | None,
             pelvis_rot: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, bool]:
    pos = np.asarray(pos, dtype=float)
    single = pos.ndim == 1
    p = np.atleast_2d(pos)
    if p.shape[-1] != 3 or p.ndim != 2:
        raise ValueError(f"sole positions must be (N, 3) or (3,) [m], found {pos.shape}")
    n = p.shape[0]
    r = np.broadcast_to(np.eye(3), (n, 3, 3)) if rot is None else np.broadcast_to(np.asarray(rot, float), (n, 3, 3))
    if pelvis_pos is not None:
        p = p - np.broadcast_to(np.asarray(pelvis_pos, float), (n, 3))
    if pelvis_rot is not None:
        rp = np.broadcast_to(np.asarray(pelvis_rot, float), (n, 3, 3))
        p = np.stack([(rp[:, :, i] * p).sum(axis=1) for i in range(3)], axis=1)
        r = np.einsum("nji,njk->nik", rp, r)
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
    d = leg.sole_offset_m
    # column arithmetic: batched (N, 3, 3) matmul / einsum cost ~10x more for 3x3 blocks
    ankle = p - (r[:, :, 0] * d[0] + r[:, :, 1] * d[1] + r[:, :, 2] * d[2])
    w = leg.hip_m - ankle
    v = np.stack([(r[:, :, i] * w).sum(axis=1) for i in range(3)], axis=1)  # ankle -> hip, foot frame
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
    # M = R Rx(-roll) Ry(-(knee + pitch)) = Rz(yaw) Rx(hip roll) Ry(hip pitch), by columns
    cr, sr = np.cos(-roll)[:, None], np.sin(-roll)[:, None]
    t0, t1, t2 = r[:, :, 0], cr * r[:, :, 1] + sr * r[:, :, 2], -sr * r[:, :, 1] + cr * r[:, :, 2]
    cp, sp = np.cos(-(knee + pitch))[:, None], np.sin(-(knee + pitch))[:, None]
    m0, m1, m2 = cp * t0 - sp * t2, t1, sp * t0 + cp * t2
    hip_yaw = np.arctan2(-m1[:, 0], m1[:, 1])
    hip_roll = np.arcsin(np.clip(m1[:, 2], -1.0, 1.0))
    hip_pitch = np.arctan2(-m0[:, 2], m2[:, 2])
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
