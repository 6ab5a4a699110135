"""Tests of pipeline.verify on real PyBullet physics: standing, squatting, walking, a fall, both frictions,
CoP margins on known polygons, the CLI, and an independent re-simulation of a library sample."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline import verify
from pipeline.cli import main
from pipeline.io.artifacts import read_json, sha256_file, write_parquet
from pipeline import library
from pipeline.retarget import balance
from pipeline.robot.kinematics import legs_ik, sole_poses
from pipeline.robot.model import load_robot

RATE_HZ = 1000.0  # the samples' control rate (notes: plan at the control rate, not interpolated)
CFG = verify.VerifyConfig()


@pytest.fixture(scope="module")
def robot():  # type: ignore[no-untyped-def]
    return load_robot("gorobot2")


def _minimum_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def _frame(robot, t: np.ndarray, q: np.ndarray, support: np.ndarray | None = None) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    """A contract-shaped sample: time_s, URDF joint columns, phase, support, planned soles from FK."""
    df = pd.DataFrame({"time_s": t})
    for i, name in enumerate(robot.joint_names):
        df[name] = q[:, i]
    df["phase"] = "stand"
    df["support"] = "double" if support is None else support
    poses = sole_poses(robot, q)
    # planned soles: FK with the pelvis fixed above the first pose's mid-sole (feet do not move here)
    mid0 = (poses["l"].pos[0] + poses["r"].pos[0]) / 2.0
    for s in "lr":
        p = poses[s].pos - mid0 + np.array([0.0, 0.0, 0.0])
        df[f"sole_{s}_x_m"], df[f"sole_{s}_y_m"], df[f"sole_{s}_z_m"] = p[:, 0], p[:, 1], p[:, 2] - p[0, 2]
    return df


def standing(robot, duration_s: float = 1.5) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    """Standing still, legs straight."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / RATE_HZ)
    return _frame(robot, t, np.zeros((t.size, 12)))


def squat(robot, depth_m: float = 0.05, duration_s: float = 2.0) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    """Squat down by depth_m and up again (minimum jerk), soles fixed and flat, pelvis upright."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / RATE_HZ)
    leg = robot.legs["l"]
    soles0 = sole_poses(robot, np.zeros(12))
    h = 0.5 * (_minimum_jerk(t / (duration_s / 2)) - _minimum_jerk(t / (duration_s / 2) - 1.0))
    pelvis = np.zeros((t.size, 3))
    pelvis[:, 2] = -h * depth_m
    sl = np.broadcast_to(soles0["l"].pos, (t.size, 3))
    sr = np.broadcast_to(soles0["r"].pos, (t.size, 3))
    q = legs_ik(robot, sl, sr, pelvis_pos=pelvis)
    assert leg.thigh_m > 0
    return _frame(robot, t, q)


def leaning(robot, duration_s: float = 1.5) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    """A sudden lean: both ankles plantarflex 20 deg in 0.3 s, tipping the robot backwards over its heels."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / RATE_HZ)
    q = np.zeros((t.size, 12))
    a = math.radians(20.0) * _minimum_jerk((t - 0.2) / 0.3)
    for s in ("l", "r"):
        q[:, robot.role_index(f"ankle_pitch_{s}")] = a
    return _frame(robot, t, q)


def walking(robot, *, step_m: float = 0.15, single_s: float = 0.7, double_s: float = 0.4, n_steps: int = 3,  # type: ignore[no-untyped-def]
            height_m: float = 0.03, squat_m: float = 0.05) -> pd.DataFrame:
    """A short walk planned with the robot engineer's preview control (retarget.balance.plan_balance).

    Squatted by squat_m, the robot stands 1.7 s (longer than the 1.6 s preview horizon, so the plan starts
    at rest), then takes n_steps steps (half, full..., half: feet together at the end; left first), each
    single_s on one foot and double_s on both, swing feet flat with a sin^2 lift of height_m, and stands.
    """
    t_start, t_end = 1.7, 0.8
    dur = t_start + n_steps * (single_s + double_s) + t_end
    t = np.arange(0.0, dur + 1e-9, 1.0 / RATE_HZ)
    n = t.size
    soles = {s: np.column_stack([np.zeros(n), np.full(n, robot.legs[s].hip_m[1]), np.zeros(n)]) for s in "lr"}
    support = np.full(n, "double", dtype=object)
    x = {"l": 0.0, "r": 0.0}
    for k in range(n_steps):
        side = "lr"[k % 2]
        d = step_m / 2 if k in (0, n_steps - 1) else step_m
        lift = t_start + k * (single_s + double_s)
        sel = (t >= lift) & (t < lift + single_s)
        u = (t[sel] - lift) / single_s
        soles[side][sel, 0] = x[side] + d * _minimum_jerk(u)
        soles[side][sel, 2] = height_m * np.sin(np.pi * u) ** 2
        soles[side][t >= lift + single_s, 0] = x[side] + d
        x[side] += d
        support[sel] = "right" if side == "l" else "left"
    plan = balance.plan_balance(robot, t, soles, support.astype(str), robot.legs["l"].leg_length_m - squat_m)
    df = pd.DataFrame({"time_s": t})
    for i, name in enumerate(robot.joint_names):
        df[name] = plan.q[:, i]
    df["phase"] = np.where(t < t_start, "stand", "steady")
    df["support"] = support.astype(str)
    for i, a in enumerate("xyz"):
        df[f"com_{a}_m"] = plan.com_plan[:, i]
    df["zmp_x_m"], df["zmp_y_m"] = plan.zmp_ref[:, 0], plan.zmp_ref[:, 1]
    for s in "lr":
        for i, a in enumerate("xyz"):
            df[f"sole_{s}_{a}_m"] = soles[s][:, i]
    return df


@pytest.fixture(scope="module")
def walk(robot) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    return walking(robot)


@pytest.fixture(scope="module")
def walk_result(robot, walk: pd.DataFrame) -> dict:  # type: ignore[no-untyped-def, type-arg]
    return verify.verify_sample(walk, robot, CFG)


# ------------------------------------------------------------------------------------------- geometry
def test_support_margin_known_rectangle() -> None:
    """CoP margin inside a 160 x 100 mm sole is the distance to the nearest edge; outside it is negative."""
    corners = verify.foot_corners(np.zeros(3), np.eye(3), 0.16, 0.10)
    assert verify.support_margin(np.array([0.03, 0.01]), corners) == pytest.approx(0.04)
    assert verify.support_margin(np.array([0.0, 0.0]), corners) == pytest.approx(0.05)
    assert verify.support_margin(np.array([0.10, 0.0]), corners) == pytest.approx(-0.02)


def test_support_margin_two_feet_and_rotation() -> None:
    """Two feet: the hull of both soles; a yawed sole's corners rotate with it."""
    left = verify.foot_corners(np.array([0.0, 0.0625, 0.0]), np.eye(3), 0.16, 0.10)
    right = verify.foot_corners(np.array([0.0, -0.0625, 0.0]), np.eye(3), 0.16, 0.10)
    both = np.vstack([left, right])
    assert verify.support_margin(np.zeros(2), both) == pytest.approx(0.08)
    # stepped: left foot 0.1 m ahead: the hull's slanted edges are closer to the mid-point
    ahead = verify.foot_corners(np.array([0.1, 0.0625, 0.0]), np.eye(3), 0.16, 0.10)
    m = verify.support_margin(np.array([0.05, 0.0]), np.vstack([ahead, right]))
    # hull edges nearest (0.05, 0): from the right sole's front-right corner (0.08, -0.1125) to the left
    # sole's front-right corner (0.18, 0.0125), and its mirror; distance = cross / |edge|, by hand
    edge, rel = np.array([0.1, 0.125]), np.array([0.05 - 0.08, 0.0 + 0.1125])
    d = (edge[0] * rel[1] - edge[1] * rel[0]) / np.hypot(*edge)
    assert d == pytest.approx(0.015 / math.hypot(0.1, 0.125))
    assert m == pytest.approx(d, rel=1e-9)
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    rotated = verify.foot_corners(np.zeros(3), rz, 0.16, 0.10)
    assert verify.support_margin(np.array([0.04, 0.0]), rotated) == pytest.approx(0.01)


def test_stance_slips() -> None:
    """Slip per stance is the largest distance from where that stance began."""
    contact = np.array([1, 1, 1, 0, 0, 1, 1], dtype=bool)
    xy = np.array([[0, 0], [0.001, 0], [0.0005, 0], [0.1, 0], [0.2, 0], [0.3, 0], [0.3, 0.002]])
    assert verify.stance_slips(contact, xy) == pytest.approx([0.001, 0.002])


def test_contact_mapping_numbers() -> None:
    """The Table 1 law linearised at single support: d0 = (W/k)^(1/e), tangent k = e W / d0, split over 4 points."""
    cp = verify.contact_parameters(CFG, 22.0)
    w = 22.0 * 9.81
    d0 = (w / (1e5 * 1000.0**1.5)) ** (1 / 1.5)
    assert cp.static_penetration_m == pytest.approx(d0) and 1.6e-5 < d0 < 1.7e-5
    assert cp.stiffness_n_per_m == pytest.approx(1.5 * w / d0 / 4)
    assert cp.damping_n_s_per_m == pytest.approx(1e5 / 4)
    sec = verify.contact_parameters(dataclasses.replace(CFG, contact_mapping="secant"), 22.0)
    assert sec.stiffness_n_per_m == pytest.approx(cp.stiffness_n_per_m / 1.5)


# ------------------------------------------------------------------------------------------- physics
def test_standing_passes_at_both_frictions(robot) -> None:  # type: ignore[no-untyped-def]
    """A standing robot passes at friction 0.8 and 0.3, tracks to a hundredth of a degree, does not slip."""
    res = verify.verify_sample(standing(robot), robot, CFG)
    assert res["passed"], res["reason"]
    assert set(res["by_friction"]) == {"0.8", "0.3"}
    for key in verify.RESULT_KEYS:
        assert key in res and all(key in r for r in res["by_friction"].values())
    assert res["max_tracking_error_deg"] < 0.05
    assert res["max_foot_slip_mm"] < 0.1  # frictionAnchor: no creep (docs/contact_model.md)
    assert res["min_cop_margin_mm"] > 40.0  # CoP near the middle of the two soles
    assert abs(res["distance_walked_m"]) < 1e-3 and res["planned_distance_m"] == pytest.approx(0.0)
    assert res["max_trunk_tilt_deg"] < 0.1


def test_squat_tracks_and_passes(robot) -> None:  # type: ignore[no-untyped-def]
    """A 5 cm squat and stand-up passes with tracking error well under the paper's 0.24 deg."""
    run = verify.simulate(squat(robot), robot, CFG, friction=0.3)
    assert run["passed"], run["reason"]
    assert run["max_tracking_error_deg"] < 0.24
    assert 0 < run["rms_tracking_error_deg"] <= run["max_tracking_error_deg"]
    # the knees really bent: the peak knee torque is well above standing's
    assert max(run["peak_torque_n_m"]["knee_pitch_l"], run["peak_torque_n_m"]["knee_pitch_r"]) > 1.0


def test_walk_passes_and_walks_the_plan(walk_result: dict) -> None:  # type: ignore[type-arg]
    """A preview-control walk of 3 steps (0.15 m) passes at both frictions and walks the planned 0.15 m."""
    res = walk_result
    assert res["passed"], res["reason"]
    assert res["planned_distance_m"] == pytest.approx(0.15, abs=1e-6)
    assert res["distance_walked_m"] == pytest.approx(0.15, rel=0.05)
    assert res["max_tracking_error_deg"] < 0.24
    assert res["max_foot_slip_mm"] < 2.0
    assert res["min_cop_margin_mm"] > 5.0
    for f in ("0.8", "0.3"):
        run = res["by_friction"][f]
        assert run["passed"] and run["friction"] == float(f)
        # three stances of each foot at least (stand, the steps, stand)
        assert len(run["foot_slip_per_stance_mm"]["l"]) >= 2 and len(run["foot_slip_per_stance_mm"]["r"]) >= 2
        assert run["cop_zmp_rms_mm"] < 30.0  # the CoP follows the planned ZMP


def test_cop_trace_is_kept_for_plots(walk_result: dict) -> None:  # type: ignore[type-arg]
    """The JSON keeps the measured CoP at cop_trace_rate_hz, on the sample's clock, under the feet."""
    trace = walk_result["cop_trace"]
    t, x, y = (np.asarray(trace[k], dtype=float) for k in ("time_s", "x_m", "y_m"))
    assert len(t) == len(x) == len(y) > 10
    assert np.allclose(np.diff(t), 1.0 / CFG.cop_trace_rate_hz, atol=1e-3)
    ok = np.isfinite(x)
    assert ok.mean() > 0.9
    assert np.all(np.abs(y[ok]) < 0.125 / 2 + 0.05 + 1e-3)  # within the feet's lateral extent
    assert x[ok].max() - x[ok].min() > 0.1  # it travels with the walk


def test_sudden_lean_falls(robot) -> None:  # type: ignore[no-untyped-def]
    """Plantarflexing both ankles 20 deg in 0.3 s tips the robot over: fell, failed, reason says why."""
    run = verify.simulate(leaning(robot), robot, CFG, friction=0.8)
    assert run["fell"] and not run["passed"]
    assert run["reason"].startswith("fell at")
    assert run["fall_time_s"] < 1.5
    assert run["max_trunk_tilt_deg"] > CFG.fall_trunk_tilt_deg
    assert run["max_trunk_pitch_deg"] > 25.0 and run["max_trunk_roll_deg"] < 5.0  # backwards, not sideways


def test_verdict_combines_frictions() -> None:
    """A sample that passes only at 0.8 is failed overall and reported as passing only at 0.8."""
    base = {"fell": False, "max_tracking_error_deg": 0.1, "rms_tracking_error_deg": 0.05, "min_cop_margin_mm": 20.0,
            "max_foot_slip_mm": 1.0, "max_trunk_tilt_deg": 1.0, "max_trunk_roll_deg": 1.0, "max_trunk_pitch_deg": 1.0,
            "cop_zmp_rms_mm": 5.0, "distance_walked_m": 0.6, "planned_distance_m": 0.6, "final_position_error_mm": 2.0}
    hi = {**base, "friction": 0.8, "passed": True, "reason": "ok"}
    lo = {**base, "friction": 0.3, "passed": False, "reason": "foot slip 12.0 mm > 5 mm", "max_foot_slip_mm": 12.0}
    res = verify.combine([hi, lo])
    assert not res["passed"] and res["passed_frictions"] == [0.8]
    assert res["reason"].startswith("passes only at friction 0.8; at 0.3: foot slip")
    assert res["max_foot_slip_mm"] == 12.0 and set(res["by_friction"]) == {"0.8", "0.3"}


def test_cli_writes_contract_json(robot, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """walklib verify writes the contract's keys, the sample's relative path and sha256, deterministically."""
    sp = tmp_path / "samples" / "stand.parquet"
    write_parquet(standing(robot, 0.6), sp, {"robot": {"name": "gorobot2"}, "source_trial": "stand"})
    out = tmp_path / "verified" / "stand.json"
    runner = CliRunner()
    res = runner.invoke(main, ["verify", str(sp), "-o", str(out)])
    assert res.exit_code == 0, res.output
    rec = read_json(out)
    for key in (*verify.RESULT_KEYS, "by_friction", "sample", "provenance"):
        assert key in rec
    assert rec["sample"] == {"file": "../samples/stand.parquet", "sha256": sha256_file(sp)}
    first = out.read_bytes()
    assert runner.invoke(main, ["verify", str(sp), "-o", str(out)]).exit_code == 0
    assert out.read_bytes() == first
    bad = tmp_path / "samples" / "bad.parquet"
    write_parquet(standing(robot, 0.1).drop(columns=["knee_pitch_l"]), bad, {"robot": {"name": "gorobot2"}})
    res = runner.invoke(main, ["verify", str(bad), "-o", str(tmp_path / "verified" / "bad.json")])
    assert res.exit_code == 1 and "missing column(s) knee_pitch_l" in res.output
    assert not (tmp_path / "verified" / "bad.json").exists()
    nan = standing(robot, 0.1)
    nan.loc[7, "hip_roll_r"] = float("nan")
    write_parquet(nan, bad, {"robot": {"name": "gorobot2"}})
    res = runner.invoke(main, ["verify", str(bad), "-o", str(tmp_path / "verified" / "bad.json")])
    assert res.exit_code == 1 and "frame 7: joint hip_roll_r is not a finite number" in res.output


def _independent_walk(robot, frame: pd.DataFrame, friction: float) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """A minimal PyBullet loop written apart from pipeline.verify (default contact model, own placement,
    own fall test): trunk tilt [deg] at its largest, whether a non-foot link touched the plane, distance [m]."""
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

    c = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(0.001)
        c.setPhysicsEngineParameter(numSolverIterations=50)
        plane = c.createMultiBody(0, c.createCollisionShape(pybullet.GEOM_PLANE))
        body = c.loadURDF(str(robot.urdf_path), [0, 0, 0.5], flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        info = [c.getJointInfo(body, i) for i in range(c.getNumJoints(body))]
        by_joint = {i[1].decode(): i[0] for i in info}
        by_link = {i[12].decode(): i[0] for i in info}
        joints = [by_joint[n] for n in robot.joint_names]
        feet = {by_link["foot_l"], by_link["foot_r"]}
        for f in feet:
            c.changeDynamics(body, f, lateralFriction=friction)
        t = frame["time_s"].to_numpy()
        q = frame[list(robot.joint_names)].to_numpy()
        qd = np.gradient(q, t, axis=0)
        for j, a in zip(joints, q[0], strict=True):
            c.resetJointState(body, j, a)
        # lowest point of the feet's collision boxes -> z = 0
        low = min(c.getAABB(body, f)[0][2] for f in feet)
        pos, orn = c.getBasePositionAndOrientation(body)
        c.resetBasePositionAndOrientation(body, [pos[0], pos[1], pos[2] - low], orn)
        x0 = np.mean([c.getLinkState(body, f)[4][0] for f in feet])
        tilt, touched = 0.0, False
        for k in range(1, len(t)):  # the sample is at 1 kHz = the step rate
            c.setJointMotorControlArray(body, joints, pybullet.POSITION_CONTROL, targetPositions=q[k].tolist(),
                                        targetVelocities=qd[k].tolist(), forces=[100.0] * 12)
            c.stepSimulation()
            if k % 20 == 0:
                up = c.getMatrixFromQuaternion(c.getBasePositionAndOrientation(body)[1])[8]
                tilt = max(tilt, math.degrees(math.acos(min(1.0, up))))
                touched |= any(cp[3] not in feet for cp in c.getContactPoints(body, plane))
                if tilt > 30 or touched:
                    break
        x1 = np.mean([c.getLinkState(body, f)[4][0] for f in feet])
    finally:
        c.disconnect()
    return {"tilt_deg": tilt, "touched": float(touched), "distance_m": float(x1 - x0)}


def test_independent_resimulation_agrees_with_library(robot, walk: pd.DataFrame, walk_result: dict,  # type: ignore[no-untyped-def, type-arg]
                                                      tmp_path: Path) -> None:
    """A library sample re-simulated by a separate minimal PyBullet loop walks (as verify said), and the
    rejected leaning sample falls in it too."""
    from pipeline.io.artifacts import write_json

    meta = {"robot": {"name": "gorobot2"}, "source_trial": "walk",
            "params": {"step_length_m": 0.15, "period_s": 2.2, "speed_mps": 0.15 / 2.2}}
    lean = leaning(robot)
    for sid, frame, res in (("walk", walk, walk_result), ("lean", lean, verify.verify_sample(lean, robot, CFG))):
        sp = tmp_path / "samples" / f"{sid}.parquet"
        write_parquet(frame, sp, meta)
        write_json({**res, "sample": {"file": f"../samples/{sid}.parquet", "sha256": sha256_file(sp)}},
                   tmp_path / "verified" / f"{sid}.json")
    built = library.build_library(library.collect_entries(tmp_path / "verified"), tmp_path / "library",
                                  cfg=library.LibraryConfig(), config_sha256=None)
    assert built.accepted == ["walk"] and [r[0] for r in built.rejected] == ["lean"]
    rows = library.read_sample(tmp_path / "library", "walk")
    again = _independent_walk(robot, rows, friction=0.3)
    assert again["tilt_deg"] < 5.0 and not again["touched"]
    assert again["distance_m"] == pytest.approx(walk_result["planned_distance_m"], rel=0.05)
    fell = _independent_walk(robot, lean, friction=0.8)
    assert fell["tilt_deg"] > 30.0 or fell["touched"]


def test_cli_folder_in_parallel(robot, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """walklib verify on a folder with --jobs 2 verifies every sample in its own process and client."""
    for name, frame in (("a", standing(robot, 0.3)), ("b", leaning(robot, 0.9))):
        write_parquet(frame, tmp_path / "samples" / f"{name}.parquet", {"robot": {"name": "gorobot2"}})
    res = CliRunner().invoke(main, ["verify", str(tmp_path / "samples"), "-o", str(tmp_path / "verified"), "-j", "2"])
    assert res.exit_code == 0, res.output
    assert "failed verification: at 0.8: fell" in res.output  # the leaning sample, reported as a warning
    a, b = read_json(tmp_path / "verified" / "a.json"), read_json(tmp_path / "verified" / "b.json")
    assert a["passed"] and not b["passed"] and b["fell"]


# ------------------------------------------------------------------------------------------- issue 8: the fast loop
def test_support_margins_equal_the_hull_margin() -> None:
    """The vectorised margin (corner pairs as hull edges) equals support_margin's hull, inside and outside, one
    or two feet, collinear front edges included."""
    rng = np.random.default_rng(0)
    pts, corners, masks, want = [], [], [], []
    for i in range(300):
        yaw_l, yaw_r = rng.uniform(-0.3, 0.3, 2) * (i % 3 != 0)  # every third: both feet straight (collinear edges)
        dx = rng.uniform(-0.2, 0.2) * (i % 5 != 0)
        rot = [np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) for a in (yaw_l, yaw_r)]
        c = np.vstack([verify.foot_corners(np.array([dx, 0.0625, 0.0]), rot[0], 0.16, 0.10),
                       verify.foot_corners(np.array([0.0, -0.0625, 0.0]), rot[1], 0.16, 0.10)])
        m = np.ones(8, dtype=bool)
        if i % 4 == 1:
            m[:4] = False  # right foot only
        p = rng.uniform([-0.2, -0.15], [0.2, 0.15])
        pts.append(p), corners.append(c), masks.append(m)
        want.append(verify.support_margin(p, c[m]))
    got = verify.support_margins(np.array(pts), np.array(corners), np.array(masks))
    assert np.allclose(got, want, rtol=0, atol=1e-12)
    assert (np.array(want) < 0).any() and (np.array(want) > 0).any()


def test_quaternion_matrices_match_pybullet() -> None:
    """The vectorised quaternion -> matrix equals PyBullet's getMatrixFromQuaternion."""
    pb = verify._pybullet()
    q = np.random.default_rng(1).normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    want = np.array([np.reshape(pb.getMatrixFromQuaternion(x.tolist()), (3, 3)) for x in q])
    assert np.allclose(verify.quaternion_matrices(q), want, rtol=0, atol=1e-15)


def test_simulate_is_deterministic(robot) -> None:  # type: ignore[no-untyped-def]
    """Two runs of the same sample give identical results (every number, the CoP trace included)."""
    frame = squat(robot, duration_s=0.6)
    a = verify.simulate(frame, robot, CFG, friction=0.3)
    b = verify.simulate(frame, robot, CFG, friction=0.3)
    import json
    assert json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


def test_no_pybullet_banner_on_stdout_or_stderr() -> None:
    """Importing PyBullet through verify prints neither its build-time banner nor "argv[0]" (fd 1 and 2)."""
    import subprocess
    import sys

    code = ("import numpy as np, pandas as pd\nfrom pipeline import verify\nfrom pipeline.robot.model import load_robot\n"
            "r = load_robot('gorobot2')\nt = np.arange(0.0, 0.05, 0.001)\n"
            "f = pd.DataFrame({'time_s': t, **{j: np.zeros(t.size) for j in r.joint_names}})\n"
            "verify.simulate(f, r, verify.VerifyConfig(), friction=0.8)\nprint('done')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parent.parent,
                         check=True)
    assert res.stdout == "done\n" and "build time" not in res.stderr and "argv" not in res.stderr


def test_feet_cop_uses_the_feet_in_contact_only() -> None:
    """The CoP is the force-weighted mean of the feet in contact; a foot under the contact threshold (lifting
    off) neither enters the polygon nor pulls the CoP towards it; no foot in contact gives NaN."""
    force = np.array([[100.0, 100.0], [200.0, 3.0], [2.0, 1.0]])
    # moments = force x the foot's CoP: left foot at x = 0, right foot at x = 0.2 m
    cop_l, cop_r = np.array([0.0, 0.06]), np.array([0.2, -0.06])
    moment = np.stack([np.outer(force[:, 0], cop_l), np.outer(force[:, 1], cop_r)], axis=1)
    cop, on = verify.feet_cop(force, moment, 5.0)
    np.testing.assert_allclose(cop[0], [0.1, 0.0])
    np.testing.assert_allclose(cop[1], cop_l)  # the right foot's 3 N are left out (they would move it 3 mm)
    assert np.isnan(cop[2]).all()
    np.testing.assert_array_equal(on, [[True, True], [True, False], [False, False]])


def test_servo_gain_keeps_its_time_constant_at_any_step(tmp_path: Path) -> None:
    """positionGain = step / time constant (PyBullet's motor corrects gain x error / dt per second); a step
    longer than the time constant is refused, by the config check too."""
    from pipeline.config import load_section

    cfg = dataclasses.replace(CFG, servo_time_constant_s=0.01)
    assert verify.position_gain(cfg, 0.001) == pytest.approx(0.1)
    assert verify.position_gain(cfg, 0.0025) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="shorter than the physics step"):
        verify.position_gain(cfg, 0.02)
    bad = tmp_path / "servo.toml"
    bad.write_text("[verify]\ntime_step_s = 0.004\nservo_time_constant_s = 0.002\n")
    with pytest.raises(Exception, match="servo_time_constant_s"):
        load_section(bad, "verify", verify.VerifyConfig)
