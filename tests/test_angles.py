"""Joint angles: the shared convention (signs, order), round trips, segment frames and calibration."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.human import angles as ang


def _random_angles(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    lim = {"hip_yaw": 0.3, "hip_roll": 0.3, "hip_pitch": 0.8, "knee_pitch": 1.0, "ankle_pitch": 0.5,
           "ankle_roll": 0.3}
    out = {}
    for s in "lr":
        for k, v in lim.items():
            out[f"{k}_{s}"] = rng.uniform(-v, v, n)
    return out


def test_round_trip_of_the_convention() -> None:
    """Frames built from known angles by the contract's products give those angles back."""
    rng = np.random.default_rng(0)
    n = 200
    truth = _random_angles(rng, n)
    pelvis_ang = rng.uniform(-0.3, 0.3, (3, n))
    pelvis = ang.rot_z(pelvis_ang[0]) @ ang.rot_x(pelvis_ang[1]) @ ang.rot_y(pelvis_ang[2])
    frames = {"pelvis": pelvis}
    for s in "lr":
        for k, r in ang.chain_rotations(truth, s).items():
            frames[k] = pelvis @ r
    got = ang.joint_angles(frames)
    for k, v in truth.items():
        np.testing.assert_allclose(got[k], v, atol=1e-10, err_msg=k)
    np.testing.assert_allclose(got["pelvis_roll"], pelvis_ang[1], atol=1e-10)
    np.testing.assert_allclose(got["pelvis_pitch"], pelvis_ang[2], atol=1e-10)
    np.testing.assert_allclose(got["knee_offaxis_l"], 0, atol=1e-7)


def _leg_frames(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, heel: np.ndarray, toe: np.ndarray,
                meta5: np.ndarray) -> dict[str, np.ndarray]:
    n = len(hip)
    centres = {"hip_l": hip, "knee_l": knee, "ankle_l": ankle, "hip_r": hip, "knee_r": knee, "ankle_r": ankle}
    markers = {"heel_l": heel, "toe_l": toe, "meta5_l": meta5}
    axes = {"l": np.tile([0.0, 1.0, 0.0], (n, 1)), "r": np.tile([0.0, 1.0, 0.0], (n, 1))}
    return ang.segment_frames(markers, centres, axes, np.tile(np.eye(3), (n, 1, 1)))


def test_signs_of_flexion() -> None:
    """Thigh forward: hip pitch < 0; knee bent: knee pitch > 0; toes up: ankle pitch < 0 (contracts)."""
    d = np.deg2rad(20)
    hip = np.array([[0.0, 0.1, 0.9]])
    knee = hip + 0.4 * np.array([[np.sin(d), 0.0, -np.cos(d)]])  # thigh forward by 20 deg
    ankle = knee + np.array([[0.0, 0.0, -0.4]])  # shank vertical: knee flexed 20 deg
    e = np.deg2rad(10)
    heel = ankle + np.array([[-0.05, 0.0, -0.05]])
    toe = heel + 0.2 * np.array([[np.cos(e), 0.0, np.sin(e)]])  # toes up by 10 deg
    meta5 = toe + np.array([[-0.03, 0.04, 0.0]])
    got = ang.joint_angles(_leg_frames(hip, knee, ankle, heel, toe, meta5))
    assert np.isclose(got["hip_pitch_l"][0], -d)
    assert np.isclose(got["knee_pitch_l"][0], d)
    assert np.isclose(got["ankle_pitch_l"][0], -e)


def test_hip_roll_sign_moves_foot_left() -> None:
    """A left leg whose foot moves to +y (abduction) has a positive hip roll."""
    d = np.deg2rad(8)
    hip = np.array([[0.0, 0.1, 0.9]])
    knee = hip + 0.4 * np.array([[0.0, np.sin(d), -np.cos(d)]])
    ankle = hip + 0.8 * np.array([[0.0, np.sin(d), -np.cos(d)]])
    heel = ankle + np.array([[-0.05, 0.0, -0.05]])
    toe = heel + np.array([[0.2, 0.0, 0.0]])
    meta5 = toe + np.array([[-0.03, 0.04, 0.0]])
    n = 1
    centres = {"hip_l": hip, "knee_l": knee, "ankle_l": ankle, "hip_r": hip, "knee_r": knee, "ankle_r": ankle}
    # the knee axis rolls with the leg
    axis = np.array([[0.0, np.cos(d), np.sin(d)]])
    frames = ang.segment_frames({"heel_l": heel, "toe_l": toe, "meta5_l": meta5}, centres,
                                {"l": axis, "r": axis}, np.tile(np.eye(3), (n, 1, 1)))
    got = ang.joint_angles(frames)
    assert np.isclose(got["hip_roll_l"][0], d)


def test_foot_calibration_removes_marker_tilt() -> None:
    """A heel marker 2 cm above the toe marker tilts the marker line; levelling it where flat gives 0."""
    n = 50
    hip = np.tile([0.0, 0.1, 0.9], (n, 1))
    knee = np.tile([0.0, 0.1, 0.5], (n, 1))
    ankle = np.tile([0.0, 0.1, 0.08], (n, 1))
    heel = np.tile([-0.05, 0.1, 0.05], (n, 1))
    toe = np.tile([0.15, 0.1, 0.03], (n, 1))
    meta5 = np.tile([0.12, 0.14, 0.03], (n, 1))
    frames = _leg_frames(hip, knee, ankle, heel, toe, meta5)
    raw = ang.joint_angles(frames)
    assert abs(raw["ankle_pitch_l"][0]) > np.deg2rad(3)
    flat = np.ones(n, bool)
    cal, how = ang.calibrate(frames, standing=None, foot_flat={"l": flat, "r": flat}, mode="foot")
    got = ang.joint_angles(cal)
    assert how["foot_l"] == "foot flat"
    np.testing.assert_allclose(got["ankle_pitch_l"], 0, atol=1e-9)
    np.testing.assert_allclose(got["ankle_roll_l"], 0, atol=1e-9)


def test_standing_calibration_zeroes_the_standing_pose() -> None:
    """With a standing start, every angle reads zero there and rotations after it are kept."""
    rng = np.random.default_rng(1)
    n = 100
    truth = _random_angles(rng, n)
    for k in truth:
        truth[k][:30] = 0.0
    off = ang.rot_y(0.2) @ ang.rot_x(0.05)  # a marker frame tilted against the bone
    frames = {"pelvis": np.tile(ang.rot_z(0.1) @ off, (n, 1, 1))}
    for s in "lr":
        for k, r in ang.chain_rotations(truth, s).items():
            frames[k] = np.einsum("ij,njk,kl->nil", ang.rot_z(0.1), r, off if k.startswith("thigh") else np.eye(3))
    standing = np.zeros(n, bool)
    standing[:30] = True
    cal, _ = ang.calibrate(frames, standing=standing, foot_flat={}, mode="standing")
    got = ang.joint_angles(cal)
    for k, v in truth.items():
        np.testing.assert_allclose(got[k], v, atol=1e-9, err_msg=k)
    np.testing.assert_allclose(got["pelvis_pitch"], 0, atol=1e-9)

_ang = st.floats(-1.4, 1.4, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(_ang, _ang, _ang)
def test_zxy_decomposition_inverts_the_product(yaw: float, roll: float, pitch: float) -> None:
    """For |roll| < 90 deg, zxy_angles(Rz Rx Ry) returns the three angles (property test)."""
    r = ang.rot_z(np.array([yaw])) @ ang.rot_x(np.array([roll])) @ ang.rot_y(np.array([pitch]))
    got = ang.zxy_angles(r)
    np.testing.assert_allclose([g[0] for g in got], [yaw, roll, pitch], atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(_ang, st.floats(-1.2, 1.2, allow_nan=False))
def test_yx_decomposition_inverts_the_product(pitch: float, roll: float) -> None:
    """yx_angles(Ry Rx) returns pitch and roll (property test)."""
    r = ang.rot_y(np.array([pitch])) @ ang.rot_x(np.array([roll]))
    p, q = ang.yx_angles(r)
    np.testing.assert_allclose([p[0], q[0]], [pitch, roll], atol=1e-9)
