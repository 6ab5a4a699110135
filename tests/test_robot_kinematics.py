"""Tests of pipeline.robot.kinematics: FK against PyBullet, IK(FK(q)) = q, CoM, unreachable targets."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from pipeline.errors import UnreachableError
from pipeline.robot import kinematics as K
from pipeline.robot.model import ROLES, RobotModel, load_robot

ROBOT_NAMES = ("gorobot2", "minibot")


@pytest.fixture(scope="module", params=ROBOT_NAMES)
def robot(request: pytest.FixtureRequest) -> RobotModel:
    return load_robot(request.param)


def _random_q(model: RobotModel, n: int, seed: int) -> np.ndarray:
    """Random joint angles inside the limits; knee >= 0.02 rad (arccos loses precision at a straight knee)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.lower, model.upper, size=(n, 12))
    for side in ("l", "r"):
        i = ROLES.index(f"knee_pitch_{side}")
        q[:, i] = rng.uniform(0.02, model.upper[i], size=n)
    return q


def _pybullet_frames(model: RobotModel, q: np.ndarray, base_pos: np.ndarray, base_quat: np.ndarray):
    """Per link: PyBullet's CoM frame (position, 3x3), double precision; plus masses, for one q."""
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(model.urdf_path), basePosition=[0, 0, 0], useFixedBase=False,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        jidx, lidx = {}, {}
        for i in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, i, physicsClientId=cid)
            jidx[info[1].decode()] = i
            lidx[info[12].decode()] = i
        # PyBullet's base pose is its inertial (CoM) frame: place it so the URDF base frame is base_pos/base_quat
        dyn = p.getDynamicsInfo(body, -1, physicsClientId=cid)
        # (in numpy: p.multiplyTransforms works in float32); the URDFs' inertial frames carry no rotation
        assert np.allclose(dyn[4], [0.0, 0.0, 0.0, 1.0])
        base_rot = np.array(p.getMatrixFromQuaternion(base_quat.tolist())).reshape(3, 3)
        cpos = base_pos + base_rot @ np.array(dyn[3])
        p.resetBasePositionAndOrientation(body, cpos.tolist(), base_quat.tolist(), physicsClientId=cid)
        for name, v in zip(model.joint_names, q, strict=True):
            p.resetJointState(body, jidx[name], float(v), physicsClientId=cid)
        out = {}
        bpos, born = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        out[model.base_link] = (np.array(bpos), np.array(p.getMatrixFromQuaternion(born)).reshape(3, 3), dyn[0])
        for name, li in lidx.items():
            # indices 0/1 (link CoM frame) are double precision; 4/5 (URDF link frame) come back as float32
            st = p.getLinkState(body, li, computeForwardKinematics=True, physicsClientId=cid)
            mass = p.getDynamicsInfo(body, li, physicsClientId=cid)[0]
            out[name] = (np.array(st[0]), np.array(p.getMatrixFromQuaternion(st[1])).reshape(3, 3), mass)
        return out
    finally:
        p.disconnect(cid)


def test_fk_matches_pybullet(robot: RobotModel) -> None:
    """Every link's frame and CoM from our FK equal PyBullet's on the same URDF to 1e-9 m / 1e-9, moved base."""
    rng = np.random.default_rng(3)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    base_pos = np.array([0.3, -0.2, 0.5])
    base_rot = np.array(p.getMatrixFromQuaternion(quat.tolist())).reshape(3, 3)
    worst = 0.0
    for q in _random_q(robot, 4, seed=11):
        pb = _pybullet_frames(robot, q, base_pos, quat)
        frames = K.link_transforms(robot, q, base_pos, base_rot)
        coms = K.link_coms(robot, q, base_pos, base_rot)
        assert set(pb) == set(robot.link_names)
        worst = max(worst, max(float(np.abs(coms[i] - pb[lk.name][0]).max()) for i, lk in enumerate(robot.links)))
        for lk in robot.links:
            t = frames[robot.link_index(lk.name)]
            com = t[:3, :3] @ lk.com_m + t[:3, 3]  # the URDFs' inertial frames carry no rotation
            pos, rot, _ = pb[lk.name]
            worst = max(worst, float(np.abs(com - pos).max()), float(np.abs(t[:3, :3] - rot).max()))
    assert worst < 1e-9


def test_com_matches_pybullet_masses(robot: RobotModel) -> None:
    """Whole-body CoM from the URDF equals the PyBullet link-mass-weighted CoM (floating base) to 1e-9 m."""
    q = _random_q(robot, 1, seed=5)[0]
    base_pos = np.array([0.1, 0.2, 0.4])
    pb = _pybullet_frames(robot, q, base_pos, np.array([0.0, 0.0, 0.0, 1.0]))
    masses = np.array([v[2] for v in pb.values()])
    pts = np.array([v[0] for v in pb.values()])
    expected = (masses[:, None] * pts).sum(0) / masses.sum()
    assert masses.sum() == pytest.approx(robot.total_mass_kg, rel=1e-12)
    np.testing.assert_allclose(K.centre_of_mass(robot, q, base_pos), expected, atol=1e-9)


def test_ik_inverts_fk(robot: RobotModel) -> None:
    """IK(FK(q)) == q to 1e-9 rad over 5000 random configurations inside the limits, both legs."""
    q = _random_q(robot, 5000, seed=1)
    soles = K.sole_poses(robot, q)
    q_ik = K.legs_ik(robot, soles["l"].pos, soles["r"].pos, soles["l"].rot, soles["r"].rot)
    assert np.abs(q_ik - q).max() < 1e-9


def test_ik_in_world_frame(robot: RobotModel) -> None:
    """IK with a pelvis pose in the world recovers q from world-frame sole targets."""
    q = _random_q(robot, 200, seed=2)
    rng = np.random.default_rng(4)
    pelvis_pos = rng.normal(size=(200, 3))
    pelvis_rot = K.pelvis_rotation(*rng.uniform(-0.3, 0.3, size=(3, 200)))
    soles = K.sole_poses(robot, q, pelvis_pos, pelvis_rot)
    q_ik = K.legs_ik(robot, soles["l"].pos, soles["r"].pos, soles["l"].rot, soles["r"].rot,
                     pelvis_pos=pelvis_pos, pelvis_rot=pelvis_rot)
    assert np.abs(q_ik - q).max() < 1e-9


def test_zero_pose_soles_flat_below_hips(robot: RobotModel) -> None:
    """At q = 0 each sole is flat, one leg length straight below its hip, ahead by the ankle offset."""
    soles = K.sole_poses(robot, np.zeros(12))
    for side in ("l", "r"):
        leg = robot.legs[side]
        np.testing.assert_allclose(soles[side].rot, np.eye(3), atol=1e-12)
        expected = leg.hip_m + np.array([leg.sole_offset_m[0], 0.0, -leg.leg_length_m])
        np.testing.assert_allclose(soles[side].pos, expected, atol=1e-12)


def test_sign_convention() -> None:
    """Contracts' signs: hip flexion (<0) swings the foot forward, knee flexion (>0) raises it, dorsiflexion
    (<0) lifts the toes, hip roll > 0 moves the foot left, hip yaw > 0 turns the toes left."""
    m = load_robot("gorobot2")

    def sole(role: str, angle: float) -> K.Pose:
        q = np.zeros(12)
        q[ROLES.index(role)] = angle
        return K.sole_poses(m, q)["l"]

    zero = sole("hip_pitch_l", 0.0)
    assert sole("hip_pitch_l", -0.3).pos[0] > zero.pos[0] + 0.1
    assert sole("knee_pitch_l", 0.5).pos[2] > zero.pos[2] + 0.02
    assert sole("knee_pitch_l", 0.5).pos[0] < zero.pos[0]  # the shank swings back
    toes = sole("ankle_pitch_l", -0.3).rot @ np.array([1.0, 0.0, 0.0])
    assert toes[2] > 0.25  # toes up
    assert sole("hip_roll_l", 0.2).pos[1] > zero.pos[1] + 0.05
    assert (sole("hip_yaw_l", 0.3).rot @ np.array([1.0, 0.0, 0.0]))[1] > 0.25


def test_single_pose_shapes(robot: RobotModel) -> None:
    """A (12,) q gives unbatched outputs; a (3,) target gives a (6,) solution."""
    q = _random_q(robot, 1, seed=9)[0]
    assert K.link_transforms(robot, q).shape == (len(robot.links), 4, 4)
    assert K.centre_of_mass(robot, q).shape == (3,)
    s = K.sole_poses(robot, q)["r"]
    assert s.pos.shape == (3,) and s.rot.shape == (3, 3)
    np.testing.assert_allclose(K.leg_ik(robot, "r", s.pos, s.rot), q[6:], atol=1e-9)


def test_unreachable_target_raises(robot: RobotModel) -> None:
    """A sole target beyond the leg's reach raises UnreachableError naming the leg and the sample."""
    leg = robot.legs["l"]
    targets = np.tile(leg.hip_m + leg.sole_offset_m + np.array([0, 0, -leg.max_reach_m + 0.01]), (5, 1))
    K.leg_ik(robot, "l", targets)  # reachable
    targets[3, 2] -= 0.02  # 10 mm too far
    with pytest.raises(UnreachableError) as exc:
        K.leg_ik(robot, "l", targets)
    assert exc.value.leg == "l" and exc.value.index == 3
    assert exc.value.distance_m == pytest.approx(leg.max_reach_m + 0.01)
    assert "leg l" in str(exc.value) and "sample 3" in str(exc.value)


def test_straight_leg_within_tolerance(robot: RobotModel) -> None:
    """A target exactly at full reach gives a straight knee (0) instead of an error."""
    q = K.leg_ik(robot, "l", K.sole_poses(robot, np.zeros(12))["l"].pos)
    np.testing.assert_allclose(q, np.zeros(6), atol=1e-6)


def test_com_at_zero_pose_is_symmetric(robot: RobotModel) -> None:
    """At q = 0 the CoM lies on the robot's plane of symmetry (y = 0) and above the hips."""
    com = K.centre_of_mass(robot, np.zeros(12))
    assert abs(com[1]) < 1e-12
    assert com[2] > robot.legs["l"].hip_m[2]
