"""Joint angles from segment frames, in the convention the robot shares (docs/contracts.md).

Chain per leg from the pelvis: ``R_pelvis^T R_thigh = Rz(hip_yaw) Rx(hip_roll) Ry(hip_pitch)``,
``R_thigh^T R_shank = Ry(knee_pitch)`` (its other two components are kept as a consistency figure),
``R_shank^T R_foot = Ry(ankle_pitch) Rx(ankle_roll)``; pelvis ``R_pelvis = Rz(yaw) Rx(roll) Ry(pitch)``.
Segment frames: x forward, y left, z up at the neutral standing pose.

- pelvis: from its markers (y right ASIS -> left ASIS, x from the posterior point to mid-ASIS);
- thigh: z from knee centre to hip centre, y along the knee's lateral axis (pointing left);
- shank: z from ankle centre to knee centre, y along the knee's axis too, so the knee is a hinge about y;
- foot: x from heel to toe marker, z the normal of the heel-toe-meta5 plane (or from the ankle axis).

Neutral offsets (:func:`calibrate`): a marker line is not a bone axis (the heel marker sits higher than
the toe marker; the ASIS-PSIS line tilts forward), so a constant rotation per segment is found where the
pose is known: the foot frame is levelled over the frames where the foot is flat on the ground, and with
a standing calibration every segment is aligned with the levelled pelvis while the person stands.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.human.body import Array, frame_from_axes, frame_from_y

ANGLE_NAMES = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")
SEGMENTS = ("pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")


def rot_x(a: Array | float) -> Array:
    """Rotations about +x by ``a`` [rad]: ``(..., 3, 3)``."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: Array | float) -> Array:
    """Rotations about +y by ``a`` [rad]."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: Array | float) -> Array:
    """Rotations about +z by ``a`` [rad]."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def zxy_angles(r: Array) -> tuple[Array, Array, Array]:
    """``(yaw, roll, pitch)`` [rad] of ``R = Rz(yaw) Rx(roll) Ry(pitch)``; r ``(N, 3, 3)``."""
    roll = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    yaw = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    pitch = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    return yaw, roll, pitch


def yx_angles(r: Array) -> tuple[Array, Array]:
    """``(pitch, roll)`` [rad] of ``R = Ry(pitch) Rx(roll)`` (best fit when R has some yaw too)."""
    roll = np.arctan2(-r[..., 1, 2], r[..., 1, 1])
    pitch = np.arctan2(-r[..., 2, 0], r[..., 0, 0])
    return pitch, roll


def relative(parent: Array, child: Array) -> Array:
    """``R_parent^T R_child`` per frame."""
    return np.einsum("nji,njk->nik", parent, child)


def segment_frames(
    markers: Mapping[str, Array],
    centres: Mapping[str, Array],
    knee_axes: Mapping[str, Array],
    pelvis: Array,
) -> dict[str, Array]:
    """Uncalibrated anatomical frames ``(N, 3, 3)`` of the pelvis and each leg's thigh, shank and foot.

    Args:
        markers: canonical name -> ``(N, 3)`` [m].
        centres: ``hip_l knee_l ankle_l`` (and ``_r``) -> ``(N, 3)`` [m].
        knee_axes: ``l``/``r`` -> ``(N, 3)`` the knee's lateral axis pointing to the person's left.
        pelvis: ``(N, 3, 3)`` the pelvis marker frame.
    """
    frames: dict[str, Array] = {"pelvis": pelvis}
    for s in "lr":
        hip, knee, ankle = centres[f"hip_{s}"], centres[f"knee_{s}"], centres[f"ankle_{s}"]
        axis = knee_axes[s]
        frames[f"thigh_{s}"] = frame_from_y(axis, hip - knee)
        frames[f"shank_{s}"] = frame_from_y(axis, knee - ankle)
        heel, toe, meta5 = (markers.get(f"{m}_{s}") for m in ("heel", "toe", "meta5"))
        shank_y = frames[f"shank_{s}"][:, :, 1]
        if heel is None or toe is None:
            # no foot line: the foot follows the shank (its angles then read zero)
            frames[f"foot_{s}"] = frames[f"shank_{s}"]
            continue
        x = toe - heel
        if meta5 is not None:
            # meta5 is lateral: left of the heel-toe line on the left foot, right of it on the right
            normal = np.cross(x, meta5 - heel) * (1.0 if s == "l" else -1.0)
            # a frame where meta5 is missing falls back on the shank's axis
            fallback = np.cross(x, shank_y)
            bad = ~np.isfinite(normal).all(axis=1)
            normal[bad] = fallback[bad]
        else:
            normal = np.cross(x, shank_y)
        frames[f"foot_{s}"] = frame_from_axes(x, normal, primary="x")
    return frames


def mean_rotation(r: Array) -> Array:
    """The chordal mean of rotations ``(M, 3, 3)`` (NaN frames ignored) -> ``(3, 3)``."""
    ok = np.isfinite(r).all(axis=(1, 2))
    if not ok.any():
        return np.eye(3)
    return Rotation.from_matrix(r[ok]).mean().as_matrix()


def level(r: Array) -> Array:
    """The yaw-only part ``Rz(yaw)`` of frames ``(N, 3, 3)``, yaw from the frame's x axis on the floor."""
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    return rot_z(yaw)


def calibrate(
    frames: Mapping[str, Array],
    *,
    standing: Array | None,
    foot_flat: Mapping[str, Array],
    mode: str,
) -> tuple[dict[str, Array], dict[str, str]]:
    """Constant neutral offsets per segment; returns the calibrated frames and how each was calibrated.

    Args:
        frames: segment name -> ``(N, 3, 3)`` uncalibrated frames.
        standing: ``(N,)`` bool, the standing calibration frames (None or empty: none in this trial).
        foot_flat: ``l``/``r`` -> ``(N,)`` bool, frames where that foot is flat on the floor.
        mode: ``none``; ``foot`` (level each foot where it is flat); ``standing`` (``foot`` plus every
            segment aligned with the levelled pelvis while standing, when the trial starts standing).
    """
    out = dict(frames)
    how = {k: "none" for k in frames}
    if mode == "none":
        return out, how
    has_standing = standing is not None and int(np.sum(standing)) >= 3
    if mode == "standing" and has_standing:
        assert standing is not None
        st = np.asarray(standing, bool)
        target = level(frames["pelvis"][st])
        for name, r in frames.items():
            off = mean_rotation(relative(r[st], target))
            out[name] = np.einsum("nij,jk->nik", r, off)
            how[name] = "standing"
    for s in "lr":
        name = f"foot_{s}"
        flat = np.asarray(foot_flat.get(s, np.zeros(len(frames[name]), bool)), bool)
        if how[name] == "standing" or int(flat.sum()) < 3:
            continue
        r = frames[name][flat]
        off = mean_rotation(relative(r, level(r)))
        out[name] = np.einsum("nij,jk->nik", frames[name], off)
        how[name] = "foot flat"
    return out, how


def joint_angles(frames: Mapping[str, Array]) -> dict[str, Array]:
    """Joint and pelvis angles [rad] ``(N,)`` by column name (``hip_yaw_l`` ... ``ankle_roll_r``,
    ``pelvis_yaw`` ...), plus ``knee_offaxis_l/_r``: the knee's rotation not about its axis [rad]."""
    out: dict[str, Array] = {}
    yaw, roll, pitch = zxy_angles(frames["pelvis"])
    out.update(pelvis_yaw=np.unwrap(yaw), pelvis_roll=roll, pelvis_pitch=pitch)
    for s in "lr":
        hy, hr, hp = zxy_angles(relative(frames["pelvis"], frames[f"thigh_{s}"]))
        knee = relative(frames[f"thigh_{s}"], frames[f"shank_{s}"])
        kp = np.arctan2(knee[:, 0, 2], knee[:, 0, 0])
        off = np.arccos(np.clip(knee[:, 1, 1], -1.0, 1.0))
        ap, ar = yx_angles(relative(frames[f"shank_{s}"], frames[f"foot_{s}"]))
        out.update({f"hip_yaw_{s}": hy, f"hip_roll_{s}": hr, f"hip_pitch_{s}": hp, f"knee_pitch_{s}": kp,
                    f"ankle_pitch_{s}": ap, f"ankle_roll_{s}": ar, f"knee_offaxis_{s}": off})
    return out


def chain_rotations(angles: Mapping[str, Array], side: str) -> dict[str, Array]:
    """Segment rotations relative to the pelvis from joint angles (the forward map of the convention)."""
    s = side
    thigh = rot_z(angles[f"hip_yaw_{s}"]) @ rot_x(angles[f"hip_roll_{s}"]) @ rot_y(angles[f"hip_pitch_{s}"])
    shank = thigh @ rot_y(angles[f"knee_pitch_{s}"])
    foot = shank @ rot_y(angles[f"ankle_pitch_{s}"]) @ rot_x(angles[f"ankle_roll_{s}"])
    return {f"thigh_{s}": thigh, f"shank_{s}": shank, f"foot_{s}": foot}
