"""Verify a robot walking sample in PyBullet: does the robot walk it without falling? (PAPER.md 6.1)

``verify_sample(frame, robot, cfg)`` simulates the sample once per friction value of ``cfg.frictions``
and returns the verdict and the metrics as a plain dict (the verify JSON without ``sample`` and
``provenance``). ``simulate(frame, robot, cfg, friction=...)`` is one run. Both are pure functions of their
arguments: each run has its own DIRECT client (``BulletClient``), so runs in parallel processes never
share physics state, and the same inputs give the same numbers.

The simulation: the robot's URDF on a plane, gravity, ``cfg.time_step_s`` steps (1 ms), the joints under
position control (``POSITION_CONTROL`` with target positions *and* target velocities, motor forces = the
robot's effort limits), the sample's joint trajectory linearly interpolated to the step times. The robot is
placed with the soles of its first pose at z = 0 and their mid-point on the planned one. Foot-ground
contact comes from the paper's Table 1 through :func:`contact_parameters` (docs/contact_model.md). States
are read every ``record_every`` steps (``cfg.record_rate_hz``), not every step, to keep the loop fast.

Metrics (per friction; the sample's verdict is the worst):
  fell (and why: trunk tilt, base height, a non-foot link on the ground), largest trunk roll / pitch /
  tilt, centre of pressure (normal-force-weighted contact points) and its smallest margin to the support
  polygon (convex hull of the feet in contact), foot slip per stance, joint tracking error (max, RMS),
  distance walked against planned, final position error, CoP against planned ZMP, peak joint torques.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline.config import param
from pipeline.robot.model import ROLES, SIDES, RobotModel

GRAVITY_MPS2 = 9.81

# the keys every result (and every by_friction entry) holds: the contract of processed/verified/<t>.json
RESULT_KEYS: tuple[str, ...] = (
    "passed", "fell", "reason", "max_tracking_error_deg", "rms_tracking_error_deg", "min_cop_margin_mm",
    "max_foot_slip_mm", "max_trunk_tilt_deg", "distance_walked_m", "planned_distance_m", "final_position_error_mm",
)


@dataclass(frozen=True)
class VerifyConfig:
    """``[verify]`` of configs/pipeline.toml: simulation, contact model (PAPER Table 1) and pass thresholds."""

    # simulation
    time_step_s: float = param(0.001, unit="s", min=1e-5, max=0.001, doc="physics step (1 ms or finer)")
    solver_iterations: int = param(50, min=1, max=1000, doc="PyBullet constraint solver iterations")
    record_rate_hz: float = param(200.0, unit="Hz", min=1.0, max=10000.0, doc="rate states are read at")
    cop_trace_rate_hz: float = param(50.0, unit="Hz", min=0.0, max=1000.0,
                                     doc="rate of the CoP trace kept in the JSON for plots (0 = none)")
    settle_s: float = param(0.2, unit="s", min=0.0, max=5.0,
                            doc="the first pose is held this long before the sample starts (not measured)")
    position_gain: float = param(0.1, min=0.001, max=1.0, doc="PyBullet positionGain of the joint servos")
    velocity_gain: float = param(1.0, min=0.0, max=10.0, doc="PyBullet velocityGain of the joint servos")
    self_collision: bool = param(True, doc="feet/legs collide with each other (robot's exclude pairs apply)")
    frictions: tuple[float, ...] = param((0.8, 0.3), min=0.01, max=2.0,
                                         doc="foot-ground friction values simulated (PAPER: 0.8 static, 0.3 dynamic)")
    # contact, PAPER Table 1 (ADAMS impact law F = k d^e + step(d, 0, 0, d_max, c_max) d')
    contact_stiffness_n_per_mm_e: float = param(1e5, min=1.0, doc="Hertz-like stiffness k [N/mm^e]")
    contact_exponent: float = param(1.5, min=1.0, max=3.0, doc="force exponent e")
    contact_damping_n_s_per_mm: float = param(100.0, min=0.0, doc="largest damping c_max [N s/mm]")
    contact_penetration_mm: float = param(0.1, min=0.0, doc="penetration d_max at which damping is full [mm]")
    contact_points_per_foot: int = param(4, min=1, max=16, doc="PyBullet contact points of a box foot on a plane")
    contact_mapping: str = param("tangent", choices=("tangent", "secant", "pybullet_default"),
                                 doc="linear stiffness = tangent or secant of the law at the static penetration "
                                     "(pybullet_default: leave PyBullet's own contact, for comparison)")
    friction_anchor: bool = param(True, doc="PyBullet frictionAnchor on the feet: static friction without creep")
    # fall detection
    fall_trunk_tilt_deg: float = param(30.0, unit="deg", min=1.0, max=90.0, doc="trunk tilt that counts as a fall")
    fall_base_height_ratio: float = param(0.6, min=0.0, max=1.0,
                                          doc="base height below this fraction of its start counts as a fall")
    min_contact_force_n: float = param(5.0, unit="N", min=0.0, doc="a foot carrying less is not in contact")
    # pass thresholds
    max_tracking_error_deg: float = param(0.24, unit="deg", min=0.0, doc="PAPER: tracking error at most 0.24 deg")
    min_cop_margin_mm: float = param(2.0, unit="mm", doc="smallest CoP margin inside the support polygon")
    max_foot_slip_mm: float = param(5.0, unit="mm", min=0.0, doc="largest slip of a foot during one stance")
    max_distance_error_ratio: float = param(0.05, min=0.0, max=1.0, doc="|walked - planned| / planned")
    distance_tolerance_m: float = param(0.01, unit="m", min=0.0, doc="absolute floor of the distance tolerance")
    max_final_position_error_mm: float = param(50.0, unit="mm", min=0.0, doc="final mid-sole position vs plan")
    max_trunk_tilt_deg: float = param(10.0, unit="deg", min=0.0, max=90.0, doc="largest trunk tilt of a pass")


# --------------------------------------------------------------------------------------------- contact
@dataclass(frozen=True)
class ContactParameters:
    """PyBullet contact parameters per contact point and what they were derived from."""

    stiffness_n_per_m: float  # per contact point
    damping_n_s_per_m: float  # per contact point
    static_penetration_m: float  # of the Hertz law, whole weight on one foot
    foot_stiffness_n_per_m: float  # the whole foot (points in parallel)
    foot_damping_n_s_per_m: float
    load_n: float  # the static load the law is linearised at


def contact_parameters(cfg: VerifyConfig, total_mass_kg: float) -> ContactParameters:
    """Map the paper's nonlinear contact law (Table 1) to PyBullet's linear per-point stiffness and damping.

    The ADAMS law ``F = k d^e`` (k in N/mm^e) is linearised at the static penetration of one foot carrying
    the whole robot (single support, the stiffest demand): ``d0 = (W / k)^(1/e)``; the foot's linear
    stiffness is the tangent ``e W / d0`` (or the secant ``W / d0``). PyBullet applies contactStiffness
    per contact point and a box foot on a plane gets ``n`` points in parallel, so each point gets 1/n of the
    foot's value. Damping: the law's full ``c_max`` (100 N s/mm = 1e5 N s/m) per foot, 1/n per point.
    See docs/contact_model.md for the reasoning and the alternatives.
    """
    weight = total_mass_kg * GRAVITY_MPS2
    e = cfg.contact_exponent
    k_si = cfg.contact_stiffness_n_per_mm_e * 1000.0**e  # N/mm^e -> N/m^e
    d0 = (weight / k_si) ** (1.0 / e)
    k_foot = (e if cfg.contact_mapping == "tangent" else 1.0) * weight / d0
    c_foot = cfg.contact_damping_n_s_per_mm * 1000.0
    n = cfg.contact_points_per_foot
    return ContactParameters(k_foot / n, c_foot / n, d0, k_foot, c_foot, weight)


# --------------------------------------------------------------------------------------------- geometry
def support_margin(point_xy: NDArray[np.float64], corners_xy: NDArray[np.float64]) -> float:
    """Signed distance [m] of a point to the boundary of the convex hull of ``corners_xy``.

    Positive inside (distance to the nearest edge), negative outside (distance beyond the most violated
    edge line, a lower bound of the true distance). ``corners_xy``: (K, 2), K >= 3, not collinear.
    """
    pts = np.asarray(corners_xy, dtype=np.float64)
    hull = _hull(pts)
    # edges counter-clockwise: the inside is on the left; distance = cross / |edge|
    a = hull
    b = np.roll(hull, -1, axis=0)
    edge = b - a
    rel = np.asarray(point_xy, dtype=np.float64) - a
    cross = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    return float(np.min(cross / np.linalg.norm(edge, axis=1)))


def _hull(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Convex hull vertices counter-clockwise (Andrew's monotone chain; K is 4 or 8 here)."""
    p = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def half(seq: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        out: list[NDArray[np.float64]] = []
        for q in seq:
            while len(out) >= 2:
                o, a = out[-2], out[-1]
                if (a[0] - o[0]) * (q[1] - o[1]) - (a[1] - o[1]) * (q[0] - o[0]) > 1e-15:
                    break
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def foot_corners(pos: NDArray[np.float64], rot: NDArray[np.float64], length_m: float,
                 width_m: float) -> NDArray[np.float64]:
    """(4, 2) ground-plane corners of a sole rectangle centred at ``pos`` (3,) with orientation ``rot`` (3, 3)."""
    hx, hy = length_m / 2.0, width_m / 2.0
    local = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
    return (pos + local @ rot.T)[:, :2]


def stance_slips(contact: NDArray[np.bool_], xy: NDArray[np.float64]) -> list[float]:
    """Slip [m] of each stance: the largest horizontal distance of the sole from where the stance began.

    Args:
        contact: (N,) foot in contact at each record.
        xy: (N, 2) sole centre [m] at each record.
    """
    slips = []
    c = np.asarray(contact, dtype=bool)
    edges = np.flatnonzero(np.diff(np.r_[False, c, False].astype(np.int8)))
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        seg = xy[start:end]
        slips.append(float(np.max(np.linalg.norm(seg - seg[0], axis=1))))
    return slips


# --------------------------------------------------------------------------------------------- sample
def joint_targets(frame: pd.DataFrame, robot: RobotModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(time_s (N,), q (N, 12)) of a sample, joints in ``robot.roles`` order (columns = URDF joint names)."""
    missing = [j for j in robot.joint_names if j not in frame.columns]
    if missing:
        raise KeyError(f"sample has no column for joint(s) {', '.join(missing)}")
    t = frame["time_s"].to_numpy(dtype=np.float64)
    q = frame[list(robot.joint_names)].to_numpy(dtype=np.float64)
    return t, q


def planned_mid_sole(frame: pd.DataFrame) -> NDArray[np.float64] | None:
    """(N, 2) planned mid-point of the two soles [m], or None when the sample has no planned soles."""
    cols = ["sole_l_x_m", "sole_l_y_m", "sole_r_x_m", "sole_r_y_m"]
    if not all(c in frame.columns for c in cols):
        return None
    s = frame[cols].to_numpy(dtype=np.float64)
    return np.column_stack([(s[:, 0] + s[:, 2]) / 2.0, (s[:, 1] + s[:, 3]) / 2.0])


# --------------------------------------------------------------------------------------------- simulate
def _foot_links(robot: RobotModel) -> dict[str, set[str]]:
    """Per side, the links rigidly attached to the ankle roll joint's child (they make up the foot)."""
    by_parent: dict[str, list[Any]] = {}
    for j in robot.joints:
        by_parent.setdefault(j.parent, []).append(j)
    out: dict[str, set[str]] = {}
    for side in SIDES:
        roll = next(j for j in robot.joints if j.name == robot.joint_name(f"ankle_roll_{side}"))
        links, stack = {roll.child}, [roll.child]
        while stack:
            for j in by_parent.get(stack.pop(), []):
                if j.type == "fixed":
                    links.add(j.child)
                    stack.append(j.child)
        out[side] = links
    return out


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def simulate(frame: pd.DataFrame, robot: RobotModel, cfg: VerifyConfig, *, friction: float,
             duration_s: float | None = None) -> dict[str, Any]:
    """Simulate one sample at one friction value; the metrics and the verdict (keys: RESULT_KEYS + more).

    Args:
        frame: the sample (contract processed/samples): ``time_s``, one column per URDF joint [rad],
            optionally ``support`` and the planned soles / ZMP.
        robot: the robot the sample is for.
        cfg: simulation settings and thresholds.
        friction: foot-ground friction coefficient (the foot's lateralFriction; the plane has 1.0).
        duration_s: simulate only this long (default: the whole sample).
    """
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

    t_plan, q_plan = joint_targets(frame, robot)
    if t_plan.size < 2 or not np.all(np.diff(t_plan) > 0):
        raise ValueError("time_s must hold at least two strictly increasing values")
    qd_plan = np.gradient(q_plan, t_plan, axis=0)
    dt = cfg.time_step_s
    t_end = t_plan[-1] - t_plan[0] if duration_s is None else min(duration_s, t_plan[-1] - t_plan[0])
    n_steps = int(math.floor(t_end / dt + 1e-9))
    # step k runs from t_k to t_k+1. PyBullet's position motor drives the joint so that it is at the target
    # *as of the step's start* while moving at the target velocity (its error term uses the current angle),
    # so step k is commanded the sample at t_k and ends at the sample of t_k+1; commanding t_k+1 instead
    # makes the joint run exactly one step (v dt, 0.11 deg at 2 rad/s) ahead of the sample.
    t_cmd = t_plan[0] + dt * np.arange(n_steps + 1)
    q_cmd = np.column_stack([np.interp(t_cmd, t_plan, q_plan[:, i]) for i in range(q_plan.shape[1])])
    qd_cmd = np.column_stack([np.interp(t_cmd, t_plan, qd_plan[:, i]) for i in range(q_plan.shape[1])])
    t_steps = t_cmd[1:]  # the time at the end of step k
    q_steps = q_cmd[1:]  # the sample there: what the state after step k is compared with
    record_every = max(1, round(1.0 / (cfg.record_rate_hz * dt)))

    with _stdout_silenced():  # the DIRECT connect prints "argv[0]=" on fd 1
        c = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        c.setGravity(0.0, 0.0, -GRAVITY_MPS2)
        c.setTimeStep(dt)
        c.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, deterministicOverlappingPairs=1)
        plane = c.createMultiBody(0, c.createCollisionShape(pybullet.GEOM_PLANE))
        c.changeDynamics(plane, -1, lateralFriction=1.0)
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        if cfg.self_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        body = c.loadURDF(str(robot.urdf_path), [0.0, 0.0, 1.0], [0, 0, 0, 1], flags=flags)
        link_index = {c.getJointInfo(body, i)[12].decode(): i for i in range(c.getNumJoints(body))}
        link_index[robot.base_link] = -1
        joint_index = {c.getJointInfo(body, i)[1].decode(): i for i in range(c.getNumJoints(body))}
        jidx = [joint_index[n] for n in robot.joint_names]
        if cfg.self_collision:
            for a, b in (robot.contact.get("self_collision_exclude") or []):
                if a in link_index and b in link_index:
                    c.setCollisionFilterPair(body, body, link_index[a], link_index[b], 0)
        contact = contact_parameters(cfg, robot.total_mass_kg)
        feet = _foot_links(robot)
        foot_idx = {s: {link_index[n] for n in feet[s]} for s in SIDES}
        foot_of = {i: s for s in SIDES for i in foot_idx[s]}
        for i in foot_of:
            if cfg.contact_mapping == "pybullet_default":
                c.changeDynamics(body, i, lateralFriction=friction, frictionAnchor=int(cfg.friction_anchor))
            else:
                c.changeDynamics(body, i, lateralFriction=friction, contactStiffness=contact.stiffness_n_per_m,
                                 contactDamping=contact.damping_n_s_per_m, frictionAnchor=int(cfg.friction_anchor))
        # zero the default velocity motors' hold so only our servos act, then the first pose
        for i, q0, v0 in zip(jidx, q_plan[0], qd_plan[0], strict=True):
            c.resetJointState(body, i, float(q0), float(v0))
        sole_idx = {s: link_index[robot.legs[s].sole_link] for s in SIDES}
        sole_off = {s: np.asarray(robot.legs[s].sole_link_offset_m) for s in SIDES}

        def soles() -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
            out = {}
            for s in SIDES:
                ls = c.getLinkState(body, sole_idx[s], computeForwardKinematics=True)
                rot = np.array(c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
                out[s] = (np.array(ls[4]) + rot @ sole_off[s], rot)
            return out

        s0 = soles()
        mid0 = (s0["l"][0] + s0["r"][0]) / 2.0
        z0 = min(s0["l"][0][2], s0["r"][0][2])
        plan_mid = planned_mid_sole(frame)
        target_xy = plan_mid[0] if plan_mid is not None else np.zeros(2)
        # PyBullet's base position is the base link's inertial frame: move it by the sole offset
        inertial0 = np.array(c.getBasePositionAndOrientation(body)[0])
        base0 = inertial0 + np.array([target_xy[0] - mid0[0], target_xy[1] - mid0[1], -z0])
        c.resetBasePositionAndOrientation(body, base0.tolist(), [0, 0, 0, 1])
        base_h0 = float(base0[2])

        n_rec = n_steps // record_every
        rec_t = np.zeros(n_rec)
        rec_q = np.zeros((n_rec, len(jidx)))
        rec_tau = np.zeros((n_rec, len(jidx)))
        rec_rpy = np.zeros((n_rec, 3))
        rec_tilt = np.zeros(n_rec)
        rec_cop = np.full((n_rec, 2), np.nan)
        rec_margin = np.full(n_rec, np.nan)
        rec_force = np.zeros((n_rec, 2))
        rec_sole = np.zeros((n_rec, 2, 2))
        rec_tilt_sole = np.zeros((n_rec, 2))
        rec_k = np.zeros(n_rec, dtype=np.int64)
        fell_reason: str | None = None
        fell_time: float | None = None
        forces = [float(e) for e in robot.effort]
        kp = [cfg.position_gain] * len(jidx)
        kd = [cfg.velocity_gain] * len(jidx)
        q_list = q_cmd[:-1].tolist()
        qd_list = qd_cmd[:-1].tolist()
        pos_ctrl = pybullet.POSITION_CONTROL
        # settle: hold the first pose so the contacts load up (PyBullet builds a box's 4-point manifold over
        # the first steps, and the robot sinks its 17 um) before the sample and the measurements start
        for _ in range(int(round(cfg.settle_s / dt))):
            c.setJointMotorControlArray(body, jidx, pos_ctrl, targetPositions=q_list[0], targetVelocities=[0.0] * len(jidx),
                                        forces=forces, positionGains=kp, velocityGains=kd)
            c.stepSimulation()
        n_done = 0
        r = 0
        for k in range(n_steps):
            c.setJointMotorControlArray(body, jidx, pos_ctrl, targetPositions=q_list[k], targetVelocities=qd_list[k],
                                        forces=forces, positionGains=kp, velocityGains=kd)
            c.stepSimulation()
            n_done = k + 1
            if n_done % record_every or r >= n_rec:
                continue
            rec_k[r] = k
            rec_t[r] = t_steps[k] - t_plan[0]
            states = c.getJointStates(body, jidx)
            rec_q[r] = [st[0] for st in states]
            rec_tau[r] = [st[3] for st in states]
            pos, orn = c.getBasePositionAndOrientation(body)
            rec_rpy[r] = c.getEulerFromQuaternion(orn)
            rot_b = c.getMatrixFromQuaternion(orn)
            rec_tilt[r] = math.degrees(math.acos(max(-1.0, min(1.0, rot_b[8]))))
            sl = soles()
            rec_sole[r, 0] = sl["l"][0][:2]
            # sole tilt from horizontal: the angle of the sole's normal (its z axis) to the world z
            rec_tilt_sole[r] = [sl[s][1][2, 2] for s in SIDES]
            rec_sole[r, 1] = sl["r"][0][:2]
            fsum, pxy = np.zeros(2), np.zeros(2)
            other: int | None = None
            for cp in c.getContactPoints(bodyA=body, bodyB=plane):
                li, fn = cp[3], cp[9]
                side = foot_of.get(li)
                if side is None:
                    if fn > 0.0:
                        other = li
                    continue
                fsum[SIDES.index(side)] += fn
                pxy += fn * np.asarray(cp[6][:2])
            rec_force[r] = fsum
            total = fsum.sum()
            if total > cfg.min_contact_force_n:
                rec_cop[r] = pxy / total
                corners = [foot_corners(sl[s][0], sl[s][1], robot.foot_length_m, robot.foot_width_m)
                           for i, s in enumerate(SIDES) if fsum[i] > cfg.min_contact_force_n]
                if corners:
                    rec_margin[r] = support_margin(rec_cop[r], np.vstack(corners))
            r += 1
            if rec_tilt[r - 1] > cfg.fall_trunk_tilt_deg:
                fell_reason = f"trunk tilt {rec_tilt[r - 1]:.1f} deg > {cfg.fall_trunk_tilt_deg:g} deg"
            elif pos[2] < cfg.fall_base_height_ratio * base_h0:
                fell_reason = f"base height {pos[2]:.3f} m < {cfg.fall_base_height_ratio:g} x start {base_h0:.3f} m"
            elif other is not None:
                name = robot.base_link if other == -1 else c.getJointInfo(body, other)[12].decode()
                fell_reason = f"link {name} touched the ground"
            if fell_reason is not None:
                fell_time = float(rec_t[r - 1])
                break
        final = soles()
    finally:
        c.disconnect()

    n = r
    rec_t, rec_q, rec_tau, rec_rpy, rec_tilt = rec_t[:n], rec_q[:n], rec_tau[:n], rec_rpy[:n], rec_tilt[:n]
    rec_cop, rec_margin, rec_force, rec_sole, rec_k = rec_cop[:n], rec_margin[:n], rec_force[:n], rec_sole[:n], rec_k[:n]
    stance = rec_force > cfg.min_contact_force_n
    sole_tilt = np.degrees(np.arccos(np.clip(rec_tilt_sole[:n], -1.0, 1.0)))
    sole_tilt_stance = sole_tilt[stance]
    err = rec_q - q_steps[rec_k] if n else np.zeros((0, len(ROLES)))
    err_deg = np.degrees(np.abs(err))
    slips: dict[str, list[float]] = {}
    for i, s in enumerate(SIDES):
        slips[s] = stance_slips(rec_force[:, i] > cfg.min_contact_force_n, rec_sole[:, i])
    all_slips = slips["l"] + slips["r"]
    # distance walked: mid-sole x from start to the end of the run; planned: the plan over the same span
    mid_start = target_xy
    mid_end = (final["l"][0][:2] + final["r"][0][:2]) / 2.0
    t_run = n_done * dt
    if plan_mid is not None:
        plan_end = np.array([np.interp(t_plan[0] + t_run, t_plan, plan_mid[:, i]) for i in range(2)])
        plan_full = plan_mid[-1]
    else:
        plan_end = plan_full = mid_start
    walked = float(mid_end[0] - mid_start[0])
    planned = float(plan_full[0] - mid_start[0])
    final_err = float(np.linalg.norm(mid_end - plan_end))
    zmp_rms = float("nan")
    if {"zmp_x_m", "zmp_y_m"} <= set(frame.columns) and n:
        ok = np.isfinite(rec_cop[:, 0])
        zt = t_plan[0] + rec_t[ok]
        zmp = np.column_stack([np.interp(zt, t_plan, frame[k].to_numpy(dtype=float)) for k in ("zmp_x_m", "zmp_y_m")])
        if ok.any():
            zmp_rms = float(np.sqrt(np.mean(np.sum((rec_cop[ok] - zmp) ** 2, axis=1))))
    margin_ok = np.isfinite(rec_margin)
    margins = rec_margin[margin_ok]
    margin_time = float(rec_t[margin_ok][np.argmin(margins)]) if margins.size else float("nan")
    out: dict[str, Any] = {
        "friction": friction,
        "fell": fell_reason is not None,
        "fall_reason": fell_reason,
        "fall_time_s": fell_time,
        "simulated_s": t_run,
        "sample_duration_s": float(t_plan[-1] - t_plan[0]),
        "max_tracking_error_deg": float(err_deg.max()) if err_deg.size else float("nan"),
        "rms_tracking_error_deg": float(np.sqrt(np.mean(err_deg**2))) if err_deg.size else float("nan"),
        "max_tracking_error_time_s": float(rec_t[np.unravel_index(np.argmax(err_deg), err_deg.shape)[0]])
        if err_deg.size else float("nan"),
        "max_tracking_error_by_joint_deg": dict(zip(robot.joint_names, err_deg.max(axis=0).tolist(), strict=True))
        if err_deg.size else {},
        "min_cop_margin_mm": float(margins.min() * 1000.0) if margins.size else float("nan"),
        "min_cop_margin_time_s": margin_time,
        # how long the CoP was within min_cop_margin_mm of the polygon edge (the robot on a foot's edge)
        "cop_edge_time_s": float(np.count_nonzero(margins < cfg.min_cop_margin_mm / 1000.0)) * record_every * dt,
        "max_stance_sole_tilt_deg": float(sole_tilt_stance.max()) if sole_tilt_stance.size else 0.0,
        "cop_zmp_rms_mm": zmp_rms * 1000.0,
        "max_foot_slip_mm": float(max(all_slips) * 1000.0) if all_slips else 0.0,
        "foot_slip_per_stance_mm": {s: [round(v * 1000.0, 4) for v in slips[s]] for s in SIDES},
        "max_trunk_roll_deg": float(np.degrees(np.abs(rec_rpy[:, 0])).max()) if n else float("nan"),
        "max_trunk_pitch_deg": float(np.degrees(np.abs(rec_rpy[:, 1])).max()) if n else float("nan"),
        "max_trunk_tilt_deg": float(rec_tilt.max()) if n else float("nan"),
        "distance_walked_m": walked,
        "planned_distance_m": planned,
        "cop_trace": _cop_trace(t_plan[0] + rec_t, rec_cop, record_every * dt, cfg.cop_trace_rate_hz),
        "final_position_error_mm": final_err * 1000.0,
        "peak_torque_n_m": dict(zip(robot.joint_names, np.abs(rec_tau).max(axis=0).tolist(), strict=True))
        if n else {},
    }
    out["passed"], out["reason"] = judge(out, cfg)
    return out


def judge(m: Mapping[str, Any], cfg: VerifyConfig) -> tuple[bool, str]:
    """(passed, reason) of one run's metrics against the thresholds; the reason lists every failed check."""
    if m["fell"]:
        return False, f"fell at {m['fall_time_s']:.2f} s: {m['fall_reason']}"
    if m["simulated_s"] < m["sample_duration_s"] - 2 * cfg.time_step_s - 1.0 / cfg.record_rate_hz:
        return False, f"simulated only {m['simulated_s']:.2f} s of {m['sample_duration_s']:.2f} s"
    fails = []

    def bad(v: float) -> bool:
        return not np.isfinite(v)

    if bad(m["max_tracking_error_deg"]) or m["max_tracking_error_deg"] > cfg.max_tracking_error_deg:
        fails.append(f"tracking error {m['max_tracking_error_deg']:.3f} deg > {cfg.max_tracking_error_deg:g} deg")
    if bad(m["min_cop_margin_mm"]) or m["min_cop_margin_mm"] < cfg.min_cop_margin_mm:
        fails.append(f"CoP margin {m['min_cop_margin_mm']:.1f} mm < {cfg.min_cop_margin_mm:g} mm")
    if m["max_foot_slip_mm"] > cfg.max_foot_slip_mm:
        fails.append(f"foot slip {m['max_foot_slip_mm']:.1f} mm > {cfg.max_foot_slip_mm:g} mm")
    if m["max_trunk_tilt_deg"] > cfg.max_trunk_tilt_deg:
        fails.append(f"trunk tilt {m['max_trunk_tilt_deg']:.1f} deg > {cfg.max_trunk_tilt_deg:g} deg")
    tol = max(cfg.max_distance_error_ratio * abs(m["planned_distance_m"]), cfg.distance_tolerance_m)
    if abs(m["distance_walked_m"] - m["planned_distance_m"]) > tol:
        fails.append(f"walked {m['distance_walked_m']:.3f} m of {m['planned_distance_m']:.3f} m planned "
                     f"(tolerance {tol:.3f} m)")
    if m["final_position_error_mm"] > cfg.max_final_position_error_mm:
        fails.append(f"final position error {m['final_position_error_mm']:.1f} mm > "
                     f"{cfg.max_final_position_error_mm:g} mm")
    return (not fails), ("; ".join(fails) if fails else "ok")


def _key(friction: float) -> str:
    return f"{friction:g}"


def combine(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The sample's verdict from its runs: passed only if every friction passed; worst value of each metric.

    ``distance_walked_m`` / ``planned_distance_m`` / ``final_position_error_mm`` come from the run with the
    largest final position error. ``reason`` says which frictions failed and why (e.g. "passes only at
    friction 0.8; at 0.3: foot slip 12.0 mm > 5 mm").
    """
    by = {_key(r["friction"]): dict(r) for r in runs}
    passed_at = [r["friction"] for r in runs if r["passed"]]
    failed = [r for r in runs if not r["passed"]]
    worst = max(runs, key=lambda r: (r["final_position_error_mm"]))

    def mx(k: str) -> float:
        vals = [r[k] for r in runs if np.isfinite(r[k])]
        return float(max(vals)) if vals else float("nan")

    margins = [r["min_cop_margin_mm"] for r in runs if np.isfinite(r["min_cop_margin_mm"])]
    if not failed:
        reason = "ok"
    elif passed_at:
        reason = (f"passes only at friction {', '.join(_key(f) for f in passed_at)}; "
                  + "; ".join(f"at {_key(r['friction'])}: {r['reason']}" for r in failed))
    else:
        reason = "; ".join(f"at {_key(r['friction'])}: {r['reason']}" for r in failed)
    return {
        "passed": not failed,
        "fell": any(r["fell"] for r in runs),
        "reason": reason,
        "passed_frictions": passed_at,
        "max_tracking_error_deg": mx("max_tracking_error_deg"),
        "rms_tracking_error_deg": mx("rms_tracking_error_deg"),
        "min_cop_margin_mm": float(min(margins)) if margins else float("nan"),
        "max_foot_slip_mm": mx("max_foot_slip_mm"),
        "max_trunk_tilt_deg": mx("max_trunk_tilt_deg"),
        "max_trunk_roll_deg": mx("max_trunk_roll_deg"),
        "max_trunk_pitch_deg": mx("max_trunk_pitch_deg"),
        "cop_zmp_rms_mm": mx("cop_zmp_rms_mm"),
        "distance_walked_m": worst["distance_walked_m"],
        "planned_distance_m": worst["planned_distance_m"],
        "final_position_error_mm": worst["final_position_error_mm"],
        "by_friction": by,
        # the CoP of the first friction's run, for the recordings' and reports' plan-vs-CoP plots
        "cop_trace": runs[0].get("cop_trace") if runs else None,
    }


def _cop_trace(time_s: np.ndarray, cop_xy: np.ndarray, record_dt_s: float, rate_hz: float) -> dict[str, list]:
    """The measured CoP decimated to ``rate_hz``: ``{time_s, x_m, y_m}`` lists (NaN where no foot touched)."""
    if rate_hz <= 0 or not len(time_s):
        return {"time_s": [], "x_m": [], "y_m": []}
    every = max(1, round(1.0 / (rate_hz * record_dt_s)))
    t, xy = time_s[::every], cop_xy[::every]
    return {"time_s": np.round(t, 4).tolist(), "x_m": np.round(xy[:, 0], 5).tolist(),
            "y_m": np.round(xy[:, 1], 5).tolist()}


def verify_sample(frame: pd.DataFrame, robot: RobotModel, cfg: VerifyConfig, *,
                  duration_s: float | None = None) -> dict[str, Any]:
    """Simulate a sample at every friction of ``cfg.frictions`` and combine the verdicts (see :func:`combine`).

    Returns the verify record without ``sample`` and ``provenance``; adds ``sim`` (the settings used, the
    mapped contact parameters).
    """
    runs = [simulate(frame, robot, cfg, friction=f, duration_s=duration_s) for f in cfg.frictions]
    out = combine(runs)
    cp = contact_parameters(cfg, robot.total_mass_kg)
    out["sim"] = {
        "time_step_s": cfg.time_step_s,
        "solver_iterations": cfg.solver_iterations,
        "record_rate_hz": cfg.record_rate_hz,
        "contact_stiffness_n_per_m_per_point": cp.stiffness_n_per_m,
        "contact_damping_n_s_per_m_per_point": cp.damping_n_s_per_m,
        "contact_points_per_foot": cfg.contact_points_per_foot,
        "hertz_static_penetration_mm": cp.static_penetration_m * 1000.0,
        "frictions": list(cfg.frictions),
    }
    out["robot"] = {"name": robot.name, "urdf_sha256": robot.urdf_sha256, "toml_sha256": robot.toml_sha256}
    return out
