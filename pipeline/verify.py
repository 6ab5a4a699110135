"""Verify a robot walking sample in PyBullet: does the robot walk it without falling? (PAPER.md 6.1)

``verify_sample(frame, robot, cfg)`` simulates the sample once per friction value of ``cfg.frictions``
and returns the verdict and the metrics as a plain dict (the verify JSON without ``sample`` and
``provenance``). ``simulate(frame, robot, cfg, friction=...)`` is one run. Both are pure functions of their
arguments: each run has its own DIRECT client (``BulletClient``), so runs in parallel processes never
share physics state, and the same inputs give the same numbers.

The simulation: the robot's URDF on a plane, gravity, ``cfg.time_step_s`` steps (2.5 ms), the joints under
position control (``POSITION_CONTROL`` with target positions *and* target velocities, motor forces = the
robot's effort limits, the servo's time constant ``cfg.servo_time_constant_s`` at any step), the sample's
joint trajectory linearly interpolated to the step times. The robot is
placed with the soles of its first pose at z = 0 and their mid-point on the planned one. Foot-ground
contact comes from the paper's Table 1 through :func:`contact_parameters` (docs/contact_model.md). States
are read every ``record_every`` steps (``cfg.record_rate_hz``), not every step, to keep the loop fast.

Metrics (per friction; the sample's verdict is the worst):
  fell (and why: trunk tilt, base height, a non-foot link on the ground), largest trunk roll / pitch /
  tilt, centre of pressure (normal-force-weighted contact points of the feet in contact) and its smallest
  margin to the support polygon (convex hull of the same feet), foot slip per stance, joint tracking error (max, RMS),
  distance walked against planned, final position error, CoP against planned ZMP, peak joint torques.
"""

from __future__ import annotations

import contextlib
import ctypes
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
    time_step_s: float = param(0.0025, unit="s", min=1e-5, max=0.005,
                               doc="physics step of the verification (the follow trial steps at the samples' rate)")
    solver_iterations: int = param(30, min=1, max=1000,
                                   doc="PyBullet constraint solver iterations (bench_verify.py --sweep: 30 passes every library sample)")
    record_rate_hz: float = param(200.0, unit="Hz", min=1.0, max=10000.0, doc="rate states are read at")
    cop_trace_rate_hz: float = param(50.0, unit="Hz", min=0.0, max=1000.0,
                                     doc="rate of the CoP trace kept in the JSON for plots (0 = none)")
    settle_s: float = param(0.2, unit="s", min=0.0, max=5.0,
                            doc="the first pose is held this long before the sample starts (not measured)")
    servo_time_constant_s: float = param(0.0075, unit="s", min=1e-4, max=1.0,
                                         doc="the joint servos close a position error with this time constant: "
                                             "PyBullet positionGain = step / this (0.33 at 2.5 ms; the same "
                                             "servo at any step)")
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

    def validate(self) -> None:
        position_gain(self, self.time_step_s)  # the servo's time constant must not be shorter than the step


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
def feet_cop(force_n: NDArray[np.float64], moment_xy: NDArray[np.float64], min_force_n: float
             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Centre of pressure [m] (n, 2) of the feet in contact, and which feet are (n, 2) (left, right).

    Args:
        force_n: (n, 2) normal force of each foot [N].
        moment_xy: (n, 2, 2) per foot, the sum of normal force x contact point (x, y) [N m].
        min_force_n: a foot carrying less is not in contact.

    The CoP is taken over the same feet as the support polygon: a foot lifting off (or landing) with less than
    ``min_force_n`` is out of the polygon, so its last newtons do not pull the CoP towards it either. NaN where
    no foot is in contact.
    """
    in_contact = force_n > min_force_n
    total = (force_n * in_contact).sum(axis=1)
    has = in_contact.any(axis=1)
    cop = np.full((len(force_n), 2), np.nan)
    cop[has] = (moment_xy * in_contact[..., None]).sum(axis=1)[has] / total[has, None]
    return cop, in_contact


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


def _c_flush() -> None:
    """fflush(NULL): write out C stdio buffers (PyBullet prints with printf; a pipe's buffer outlives dup2)."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def _fds_silenced(*fds: int) -> Iterator[None]:
    """Send the file descriptors to /dev/null for the block, C-level prints included (flushed inside)."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(fd) for fd in fds]
    except (OSError, ValueError):
        yield
        return
    _c_flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        _c_flush()  # what the block printf'ed into the C buffers goes to /dev/null, not to the real fd later
        for fd, keep in zip(fds, saved, strict=True):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(devnull)


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    """fd 1 to /dev/null for the block (PyBullet's DIRECT connect prints "argv[0]=" there)."""
    with _fds_silenced(1):
        yield


def position_gain(cfg: VerifyConfig, time_step_s: float) -> float:
    """PyBullet's positionGain for the servo time constant at this physics step.

    PyBullet's position motor asks the solver for the joint velocity ``v* + positionGain (q* - q) / dt +
    (velocityGain - 1)(v* - v)``: a position error decays at ``positionGain / dt`` per second, so the same servo
    at another step needs ``positionGain = dt / time constant``.

    Raises:
        ValueError: the step is longer than the time constant (positionGain > 1).
    """
    kp = float(time_step_s) / cfg.servo_time_constant_s
    if kp > 1.0:
        raise ValueError(f"servo_time_constant_s {cfg.servo_time_constant_s:g} s is shorter than the physics step "
                         f"{time_step_s:g} s")
    return kp


def engine_parameters(cfg: VerifyConfig) -> dict[str, Any]:
    """Keyword arguments of ``setPhysicsEngineParameter`` for ``cfg`` (pipeline.follow.trial can share them).

    ``deterministicOverlappingPairs`` sorts the broadphase pairs, so the same inputs give the same contacts
    in the same order (byte-identical runs).
    """
    return {"numSolverIterations": int(cfg.solver_iterations), "deterministicOverlappingPairs": 1}


def _pybullet() -> Any:
    """The pybullet module, imported with its build-time banner (printed by the C module on fd 2) silenced."""
    if "pybullet" not in sys.modules:
        with _fds_silenced(1, 2):
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]


def quaternion_matrices(quat: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 3, 3) rotation matrices of (..., 4) quaternions (x, y, z, w), PyBullet's order (normalised here)."""
    q = np.asarray(quat, dtype=np.float64)
    s = 2.0 / np.sum(q * q, axis=-1)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = 1.0 - (yy + zz), xy - wz, xz + wy
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = xy + wz, 1.0 - (xx + zz), yz - wx
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = xz - wy, yz + wx, 1.0 - (xx + yy)
    return out


def support_margins(point_xy: NDArray[np.float64], corners_xy: NDArray[np.float64],
                    mask: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
    """:func:`support_margin` of many points at once: (M,) signed distances [m] to each row's hull.

    Args:
        point_xy: (M, 2) points.
        corners_xy: (M, K, 2) the polygon corners of each row (K <= 8 or so: the work is M K^3).
        mask: (M, K) which corners count (each row needs >= 3 not collinear); None = all.

    The hull's edges are the corner pairs (i, j) with every other counted corner on the left of (or on)
    the line i -> j; the margin is the smallest signed distance of the point to those lines (positive
    inside). Collinear corners give several pairs on one edge line: the same distance.
    """
    c = np.asarray(corners_xy, dtype=np.float64)
    p = np.asarray(point_xy, dtype=np.float64)
    m_rows, k = c.shape[0], c.shape[1]
    valid = np.ones((m_rows, k), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    i_idx, j_idx = np.nonzero(~np.eye(k, dtype=bool))  # ordered pairs i != j
    a, b = c[:, i_idx], c[:, j_idx]  # (M, P, 2)
    edge = b - a
    length = np.hypot(edge[..., 0], edge[..., 1])
    rel = c[:, None, :, :] - a[:, :, None, :]  # (M, P, K, 2): every corner from the pair's start
    cross = edge[..., None, 0] * rel[..., 1] - edge[..., None, 1] * rel[..., 0]
    # a corner that does not count never vetoes a pair; a pair through one is no edge
    left = (cross >= -1e-12) | ~valid[:, None, :]
    is_edge = left.all(axis=2) & valid[:, i_idx] & valid[:, j_idx] & (length > 1e-12)
    relp = p[:, None, :] - a
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = (edge[..., 0] * relp[..., 1] - edge[..., 1] * relp[..., 0]) / length
    return np.where(is_edge, dist, np.inf).min(axis=1)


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

    The loop does per step only what the physics needs (the servo targets, ``stepSimulation``); every
    ``record_every`` steps it reads the raw states into preallocated arrays (joints, base, the two sole
    links' poses, the contact forces) and checks for a fall; everything derived (sole poses, CoP, support
    polygon margins, Euler angles) is computed from those arrays after the loop, vectorised.
    """
    pb = _pybullet()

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
        cid = pb.connect(pb.DIRECT)
    kw = {"physicsClientId": cid}
    try:
        pb.setGravity(0.0, 0.0, -GRAVITY_MPS2, **kw)
        pb.setTimeStep(dt, **kw)
        pb.setPhysicsEngineParameter(**engine_parameters(cfg), **kw)
        plane = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, **kw), **kw)
        pb.changeDynamics(plane, -1, lateralFriction=1.0, **kw)
        flags = pb.URDF_USE_INERTIA_FROM_FILE
        if cfg.self_collision:
            flags |= pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        body = pb.loadURDF(str(robot.urdf_path), [0.0, 0.0, 1.0], [0, 0, 0, 1], flags=flags, **kw)
        infos = [pb.getJointInfo(body, i, **kw) for i in range(pb.getNumJoints(body, **kw))]
        link_index = {info[12].decode(): info[0] for info in infos}
        link_index[robot.base_link] = -1
        joint_index = {info[1].decode(): info[0] for info in infos}
        jidx = [joint_index[n] for n in robot.joint_names]
        if cfg.self_collision:
            for a, b in (robot.contact.get("self_collision_exclude") or []):
                if a in link_index and b in link_index:
                    pb.setCollisionFilterPair(body, body, link_index[a], link_index[b], 0, **kw)
        contact = contact_parameters(cfg, robot.total_mass_kg)
        feet = _foot_links(robot)
        foot_idx = {s: {link_index[n] for n in feet[s]} for s in SIDES}
        foot_of = {i: SIDES.index(s) for s in SIDES for i in foot_idx[s]}
        for i in foot_of:
            if cfg.contact_mapping == "pybullet_default":
                pb.changeDynamics(body, i, lateralFriction=friction, frictionAnchor=int(cfg.friction_anchor), **kw)
            else:
                pb.changeDynamics(body, i, lateralFriction=friction, contactStiffness=contact.stiffness_n_per_m,
                                  contactDamping=contact.damping_n_s_per_m, frictionAnchor=int(cfg.friction_anchor),
                                  **kw)
        # zero the default velocity motors' hold so only our servos act, then the first pose
        for i, q0, v0 in zip(jidx, q_plan[0], qd_plan[0], strict=True):
            pb.resetJointState(body, i, float(q0), float(v0), **kw)
        sole_links = [link_index[robot.legs[s].sole_link] for s in SIDES]
        sole_off = np.array([robot.legs[s].sole_link_offset_m for s in SIDES], dtype=np.float64)  # (2, 3)

        def sole_poses() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            """(2, 3) sole centres [m] and (2, 3, 3) sole orientations, left then right."""
            ls = pb.getLinkStates(body, sole_links, computeForwardKinematics=1, **kw)
            rot = np.array([np.reshape(pb.getMatrixFromQuaternion(st[5], **kw), (3, 3)) for st in ls])
            return np.array([st[4] for st in ls]) + np.einsum("sij,sj->si", rot, sole_off), rot

        s0, _ = sole_poses()
        mid0 = (s0[0] + s0[1]) / 2.0
        z0 = min(s0[0][2], s0[1][2])
        plan_mid = planned_mid_sole(frame)
        target_xy = plan_mid[0] if plan_mid is not None else np.zeros(2)
        # PyBullet's base position is the base link's inertial frame: move it by the sole offset
        inertial0 = np.array(pb.getBasePositionAndOrientation(body, **kw)[0])
        base0 = inertial0 + np.array([target_xy[0] - mid0[0], target_xy[1] - mid0[1], -z0])
        pb.resetBasePositionAndOrientation(body, base0.tolist(), [0, 0, 0, 1], **kw)
        base_h0 = float(base0[2])
        min_base_z = cfg.fall_base_height_ratio * base_h0
        max_tilt_cos = math.cos(math.radians(cfg.fall_trunk_tilt_deg))

        n_rec = n_steps // record_every
        # raw records, appended as PyBullet returns them (cheaper than numpy row writes), arrays after the loop
        raw_joints: list[tuple[Any, ...]] = []
        raw_base: list[tuple[Any, ...]] = []
        raw_soles: list[tuple[Any, ...]] = []
        # (force l, force r, sum f x l, sum f y l, sum f x r, sum f y r): the moments per foot, so the CoP can be
        # taken over the feet that count as in contact
        raw_contact: list[tuple[float, float, float, float, float, float]] = []
        fell_reason: str | None = None
        forces = [float(e) for e in robot.effort]
        kp = [position_gain(cfg, dt)] * len(jidx)
        kd = [cfg.velocity_gain] * len(jidx)
        q_list = q_cmd[:-1].tolist()
        qd_list = qd_cmd[:-1].tolist()
        pos_ctrl = pb.POSITION_CONTROL
        control, step = pb.setJointMotorControlArray, pb.stepSimulation
        joint_states, base_state = pb.getJointStates, pb.getBasePositionAndOrientation
        link_states, contact_points = pb.getLinkStates, pb.getContactPoints
        # settle: hold the first pose so the contacts load up (PyBullet builds a box's 4-point manifold over
        # the first steps, and the robot sinks its 17 um) before the sample and the measurements start. The
        # motors keep their targets between steps: one command holds the pose.
        control(body, jidx, pos_ctrl, targetPositions=q_list[0], targetVelocities=[0.0] * len(jidx),
                forces=forces, positionGains=kp, velocityGains=kd, physicsClientId=cid)
        for _ in range(int(round(cfg.settle_s / dt))):
            step(physicsClientId=cid)
        n_done = 0
        r = 0
        k = 0
        while k < n_steps:
            stop = min(n_steps, (r + 1) * record_every) if r < n_rec else n_steps
            for k in range(k, stop):  # noqa: B020 - k continues where the block ends
                control(body, jidx, pos_ctrl, targetPositions=q_list[k], targetVelocities=qd_list[k],
                        forces=forces, positionGains=kp, velocityGains=kd, physicsClientId=cid)
                step(physicsClientId=cid)
            k = stop
            n_done = stop
            if r >= n_rec or stop != (r + 1) * record_every:
                continue
            # a record: raw states only (the derived metrics are computed after the loop)
            raw_joints.append(joint_states(body, jidx, physicsClientId=cid))
            pos, orn = base_state(body, physicsClientId=cid)
            raw_base.append((pos, orn))
            raw_soles.append(link_states(body, sole_links, computeForwardKinematics=1, physicsClientId=cid))
            f_l = f_r = fx_l = fy_l = fx_r = fy_r = 0.0
            other: int | None = None
            for cp in contact_points(bodyA=body, bodyB=plane, physicsClientId=cid):
                li, fn = cp[3], cp[9]
                side = foot_of.get(li)
                if side is None:
                    if fn > 0.0:
                        other = li
                    continue
                pt = cp[6]
                if side:
                    f_r += fn
                    fx_r += fn * pt[0]
                    fy_r += fn * pt[1]
                else:
                    f_l += fn
                    fx_l += fn * pt[0]
                    fy_l += fn * pt[1]
            raw_contact.append((f_l, f_r, fx_l, fy_l, fx_r, fy_r))
            r += 1
            # trunk tilt from vertical: the base z axis's z component (1 - 2 (x^2 + y^2) of the quaternion)
            cos_tilt = 1.0 - 2.0 * (orn[0] * orn[0] + orn[1] * orn[1])
            if cos_tilt < max_tilt_cos:
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
                fell_reason = f"trunk tilt {tilt:.1f} deg > {cfg.fall_trunk_tilt_deg:g} deg"
            elif pos[2] < min_base_z:
                fell_reason = f"base height {pos[2]:.3f} m < {cfg.fall_base_height_ratio:g} x start {base_h0:.3f} m"
            elif other is not None:
                name = robot.base_link if other == -1 else infos[other][12].decode()
                fell_reason = f"link {name} touched the ground"
            if fell_reason is not None:
                break
        final, _ = sole_poses()
        n = r
        rec_rpy = np.array([pb.getEulerFromQuaternion(b[1], **kw) for b in raw_base]).reshape(n, 3)
    finally:
        pb.disconnect(cid)

    n_j = len(robot.joint_names)
    rec_q = np.array([[st[0] for st in js] for js in raw_joints]).reshape(n, n_j)
    rec_tau = np.array([[st[3] for st in js] for js in raw_joints]).reshape(n, n_j)
    rec_orn = np.array([b[1] for b in raw_base]).reshape(n, 4)
    rec_link_pos = np.array([(ls[0][4], ls[1][4]) for ls in raw_soles]).reshape(n, 2, 3)
    rec_link_orn = np.array([(ls[0][5], ls[1][5]) for ls in raw_soles]).reshape(n, 2, 4)
    contact_rec = np.array(raw_contact).reshape(n, 6)
    rec_force, rec_fxy_foot = contact_rec[:, :2], contact_rec[:, 2:].reshape(n, 2, 2)

    rec_k = (np.arange(n) + 1) * record_every - 1  # the step each record follows
    rec_t = t_steps[rec_k] - t_plan[0] if n else np.zeros(0)
    fell_time = float(rec_t[n - 1]) if fell_reason is not None else None
    rot_base = quaternion_matrices(rec_orn)
    rec_tilt = np.degrees(np.arccos(np.clip(rot_base[:, 2, 2], -1.0, 1.0)))
    rot_sole = quaternion_matrices(rec_link_orn)  # (n, 2, 3, 3)
    sole_pos = rec_link_pos + np.einsum("nsij,sj->nsi", rot_sole, sole_off)  # (n, 2, 3)
    rec_sole = sole_pos[..., :2]
    rec_cop, in_contact = feet_cop(rec_force, rec_fxy_foot, cfg.min_contact_force_n)
    has_cop = in_contact.any(axis=1)
    rec_margin = np.full(n, np.nan)
    rows = np.flatnonzero(has_cop)
    if rows.size:
        hx, hy = robot.foot_length_m / 2.0, robot.foot_width_m / 2.0
        local = np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])
        corners = (sole_pos[rows, :, None, :] + np.einsum("nsij,cj->nsci", rot_sole[rows], local))[..., :2]
        rec_margin[rows] = support_margins(rec_cop[rows], corners.reshape(rows.size, 8, 2),
                                           np.repeat(in_contact[rows], 4, axis=1))
    stance = in_contact
    # sole tilt from horizontal: the angle of the sole's normal (its z axis) to the world z
    sole_tilt = np.degrees(np.arccos(np.clip(rot_sole[..., 2, 2], -1.0, 1.0)))
    sole_tilt_stance = sole_tilt[stance]
    err = rec_q - q_steps[rec_k] if n else np.zeros((0, len(ROLES)))
    err_deg = np.degrees(np.abs(err))
    slips: dict[str, list[float]] = {}
    for i, s in enumerate(SIDES):
        slips[s] = stance_slips(in_contact[:, i], rec_sole[:, i])
    all_slips = slips["l"] + slips["r"]
    # distance walked: mid-sole x from start to the end of the run; planned: the plan over the same span
    mid_start = target_xy
    mid_end = (final[0][:2] + final[1][:2]) / 2.0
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
