"""A simulated follow trial (PAPER.md 6.2): a person's capture streamed to the follower, the robot in PyBullet.

:func:`run_follow` is the closed loop. Every 1 ms physics step:

1. the person's frames up to the simulation time are pushed to the online extractor
   (pipeline.follow.online) -- the follower never sees a frame of the future;
2. when the robot's planned joint trajectory reaches its end (always a double-support instant: a landing)
   the follower plans the next half gait cycle: once per cycle (at the right foot's landing) the PD law,
   retrieval and hysteresis (pipeline.follow.controller); on a switch, the splice point and the quintic
   transition (pipeline.follow.splice), re-checked against the limits and for balance, else the current
   sample is kept; once the person has stopped, the stop: the decelerating part of the library sample and
   the splice instant whose predicted travel (odometry) lands the robot nearest the set distance;
3. the joint servos get the next target (angles and velocities), the same controller and contact model
   as ``walklib verify`` (pipeline.verify: ``contact_parameters``, friction, position/velocity gains).

The robot starts one cycle behind: it stands while the follower measures the person's first gait cycle
(step length, period, speed; body features from the frames seen so far), then walks the retrieved
sample's own squat and accelerating steps into its steady cycle. Following error = (person position -
robot position) - set distance along +X (the walking direction after ingest), the robot's position
being the simulated base link's real position, the person's the pelvis markers' centroid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline import verify
from pipeline.follow import splice
from pipeline.follow.controller import Decision, FollowConfig, FollowController
from pipeline.follow.online import OnlineGait, PersonStep
from pipeline.human.gait import GaitConfig
from pipeline.errors import UnreachableError
from pipeline.robot.model import SIDES, RobotModel
from pipeline.similarity import SimilarityConfig

Array = np.ndarray
# log.parquet's first columns; then robot_y_m, robot_z_m (base link frame) and the measured joint angles [rad]
# named as the URDF's joints, so a recording can animate the robot (pipeline.record.log_follow)
LOG_COLUMNS = ("time_s", "person_x_m", "robot_x_m", "error_mm", "sample_id", "event")


@dataclass
class FollowResult:
    """What a follow trial produced: the log rows, the summary, the decisions and the events."""

    log: pd.DataFrame
    summary: dict[str, Any]
    decisions: list[Decision] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)


# --------------------------------------------------------------------------------------------- sim
class _Sim:
    """The robot in its own PyBullet DIRECT client, set up as pipeline.verify.simulate does."""

    def __init__(self, robot: RobotModel, vcfg: verify.VerifyConfig, friction: float, q0: Array,
                 base_xy: tuple[float, float], time_step_s: float) -> None:
        pybullet = verify._pybullet()  # noqa: SLF001 - imported with its build-time banner silenced
        from pybullet_utils.bullet_client import BulletClient

        with verify._stdout_silenced():  # noqa: SLF001 - the DIRECT connect prints on fd 1
            c = BulletClient(connection_mode=pybullet.DIRECT)
        self.pb = pybullet
        self.c = c
        c.setGravity(0.0, 0.0, -verify.GRAVITY_MPS2)
        c.setTimeStep(time_step_s)
        c.setPhysicsEngineParameter(**verify.engine_parameters(vcfg))
        self.plane = c.createMultiBody(0, c.createCollisionShape(pybullet.GEOM_PLANE))
        c.changeDynamics(self.plane, -1, lateralFriction=1.0)
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE
        if vcfg.self_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        body = c.loadURDF(str(robot.urdf_path), [0.0, 0.0, 1.0], [0, 0, 0, 1], flags=flags)
        self.body = body
        link_index = {c.getJointInfo(body, i)[12].decode(): i for i in range(c.getNumJoints(body))}
        link_index[robot.base_link] = -1
        joint_index = {c.getJointInfo(body, i)[1].decode(): i for i in range(c.getNumJoints(body))}
        self.jidx = [joint_index[n] for n in robot.joint_names]
        if vcfg.self_collision:
            for a, b in (robot.contact.get("self_collision_exclude") or []):
                if a in link_index and b in link_index:
                    c.setCollisionFilterPair(body, body, link_index[a], link_index[b], 0)
        cp = verify.contact_parameters(vcfg, robot.total_mass_kg)
        feet = verify._foot_links(robot)  # noqa: SLF001 - the same feet as verify
        self.foot_links = {link_index[n] for s in SIDES for n in feet[s]}
        for i in self.foot_links:
            c.changeDynamics(body, i, lateralFriction=friction, contactStiffness=cp.stiffness_n_per_m,
                             contactDamping=cp.damping_n_s_per_m, frictionAnchor=int(vcfg.friction_anchor))
        for i, qv in zip(self.jidx, q0, strict=True):
            c.resetJointState(body, i, float(qv), 0.0)
        sole_idx = {s: link_index[robot.legs[s].sole_link] for s in SIDES}
        sole_off = {s: np.asarray(robot.legs[s].sole_link_offset_m) for s in SIDES}
        soles = []
        for s in SIDES:
            ls = c.getLinkState(body, sole_idx[s], computeForwardKinematics=True)
            rot = np.array(c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            soles.append(np.array(ls[4]) + rot @ sole_off[s])
        inertial0 = np.array(c.getBasePositionAndOrientation(body)[0])
        # the base link frame is the inertial frame less its local offset (orientation is identity here)
        self.inertial_offset = np.array(c.getDynamicsInfo(body, -1)[3])
        link0 = inertial0 - self.inertial_offset
        mid = (soles[0] + soles[1]) / 2.0
        z0 = min(soles[0][2], soles[1][2])
        # the base (link frame) over base_xy, soles on the floor
        shift = np.array([base_xy[0] - link0[0], base_xy[1] - link0[1], -z0])
        del mid
        base0 = inertial0 + shift
        c.resetBasePositionAndOrientation(body, base0.tolist(), [0, 0, 0, 1])
        self.base_h0 = float(base0[2])
        self.forces = [float(e) for e in robot.effort]
        self.kp = [verify.position_gain(vcfg, time_step_s)] * len(self.jidx)
        self.kd = [vcfg.velocity_gain] * len(self.jidx)
        self.vcfg = vcfg

    def step(self, q: list[float], qd: list[float]) -> None:
        self.c.setJointMotorControlArray(self.body, self.jidx, self.pb.POSITION_CONTROL, targetPositions=q,
                                         targetVelocities=qd, forces=self.forces, positionGains=self.kp,
                                         velocityGains=self.kd)
        self.c.stepSimulation()

    def base(self) -> tuple[Array, float, float]:
        """(base link position (3,), tilt [deg], inertial height [m])."""
        pos, orn = self.c.getBasePositionAndOrientation(self.body)
        rot = np.array(self.c.getMatrixFromQuaternion(orn)).reshape(3, 3)
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, rot[2, 2]))))
        return np.asarray(pos) - rot @ self.inertial_offset, tilt, float(pos[2])

    def joints(self) -> tuple[Array, Array]:
        st = self.c.getJointStates(self.body, self.jidx)
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def other_contact(self) -> bool:
        """A link other than a foot touches the ground (a fall)."""
        for cp in self.c.getContactPoints(bodyA=self.body, bodyB=self.plane):
            if cp[3] not in self.foot_links and cp[9] > 0.0:
                return True
        return False

    def close(self) -> None:
        self.c.disconnect()


# --------------------------------------------------------------------------------------------- plan
class _Plan:
    """The robot's joint trajectory, appended half a cycle at a time; ``k`` rows have been executed."""

    def __init__(self, q0: Array) -> None:
        self.q: list[Array] = [q0[None, :]]
        self.qd: list[Array] = [np.zeros((1, len(q0)))]
        self.flat_q: Array = q0[None, :]
        self.flat_qd: Array = np.zeros((1, len(q0)))
        self.dirty = False

    def append(self, q: Array, qd: Array) -> None:
        self.q.append(np.asarray(q, float))
        self.qd.append(np.asarray(qd, float))
        self.dirty = True

    def rows(self) -> tuple[Array, Array]:
        if self.dirty:
            self.flat_q = np.concatenate(self.q)
            self.flat_qd = np.concatenate(self.qd)
            self.q, self.qd = [self.flat_q], [self.flat_qd]
            self.dirty = False
        return self.flat_q, self.flat_qd

    def __len__(self) -> int:
        return sum(len(b) for b in self.q)


# --------------------------------------------------------------------------------------------- helpers
def person_stream(frame: pd.DataFrame, markers: list[str]) -> tuple[Array, Array]:
    """(times (F,) [s], rows (F, M, 3) [m]) of an ingested/tracks frame for :class:`OnlineGait`."""
    t = frame["time_s"].to_numpy(float)
    rows = np.stack([frame[[f"{m}_x", f"{m}_y", f"{m}_z"]].to_numpy(float) for m in markers], axis=1)
    return t, rows


def _settling_time(t: Array, err: Array, t_from: float, band: float) -> float | None:
    """Seconds from ``t_from`` until |err| stays within ``band`` to the end (None: never)."""
    sel = t >= t_from
    if not sel.any():
        return None
    ts, es = t[sel], np.abs(err[sel])
    out = np.flatnonzero(~(es <= band))
    if out.size == 0:
        return 0.0
    if out[-1] == len(es) - 1:
        return None
    return float(ts[out[-1] + 1] - t_from)


# --------------------------------------------------------------------------------------------- loop
def run_follow(
    person: pd.DataFrame,
    person_meta: Mapping[str, Any],
    tracks: Mapping[str, splice.Track],
    index: pd.DataFrame,
    robot: RobotModel,
    *,
    cfg: FollowConfig,
    vcfg: verify.VerifyConfig,
    scfg: SimilarityConfig,
    gait_cfg: GaitConfig,
    weights: tuple[float, float, float],
    tie_tolerance: float,
    body: Mapping[str, float] | None = None,
    body_fn: Any = None,
    max_duration_s: float | None = None,
) -> FollowResult:
    """Simulate the robot following the person of ``person`` (ingested marker tracks, world frame, +X forward).

    Args:
        person: the person's marker tracks (``time_s``, ``<marker>_x/_y/_z`` [m]).
        person_meta: their metadata (``rate_hz``, ``markers``).
        tracks: prepared library samples by id (:func:`pipeline.follow.splice.prepare_track`).
        index: the library index rows of those samples.
        robot: the robot of the library.
        cfg, vcfg, scfg, gait_cfg: ``[follow]``, ``[verify]``, ``[similarity]``, ``[kinematics.gait]``.
        weights, tie_tolerance: S_ret weights and tie tolerance of ``[library]``.
        body: the person's body features if known in advance; else ``body_fn(frames_so_far)`` is called once
            after the first gait cycle (it sees only the past) and may return {}.
        max_duration_s: stop the simulation here (tests); default: the person's capture plus what the robot
            needs to stop and stand.
    """
    idx = index[index["sample_id"].isin(list(tracks))].reset_index(drop=True).copy()
    # retrieval sees what the robot will walk: the played cycle's stride, period and speed (odometry),
    # which can differ by some per cent from the index's medians over the whole steady part
    for i, sid in enumerate(idx["sample_id"]):
        tr = tracks[sid]
        idx.loc[i, ["step_length_m", "period_s", "speed_mps"]] = [tr.cycle_advance_m, tr.cycle_len / tr.rate_hz,
                                                                  tr.speed_mps]
    ctrl = FollowController(idx, cfg, weights=weights, tie_tolerance=tie_tolerance)
    # the physics steps at the samples' rate (one row per step: splices, transitions and the log work in rows);
    # contact model, solver and servo are [verify]'s (the servo's time constant, not PyBullet's per-step gain)
    rates = np.array([tr.rate_hz for tr in tracks.values()], dtype=np.float64)
    if not (rates.size and np.all(rates > 0) and np.ptp(rates) <= 0.01 * rates.min()):
        raise ValueError(f"the library's samples have different row rates ({rates.min():g} to {rates.max():g} "
                         f"rows/s); the follow trial plays one row per physics step")
    dt = 1.0 / float(np.round(np.median(rates), 6))
    markers = list(person_meta.get("markers") or [c[:-2] for c in person.columns if c.endswith("_x")])
    t_p, rows_p = person_stream(person, markers)
    rate_p = float(person_meta.get("rate_hz") or 1.0 / np.median(np.diff(t_p)))
    online = OnlineGait(markers, rate_p, gait_cfg)
    w_qc = splice.qc_weights(scfg.qc_weights)
    jrange = robot.upper - robot.lower
    # the standing pose: the sample of median speed (the robot knows nothing of the person yet)
    ids_by_speed = sorted(tracks, key=lambda k: (tracks[k].speed_mps, k))
    stand_track = tracks[ids_by_speed[len(ids_by_speed) // 2]]
    q_stand = stand_track.q[0].copy()
    # place the robot set_distance_m behind the person's first pelvis position
    first = next(i for i in range(len(t_p)) if np.isfinite(rows_p[i, online._pelvis_idx, 0]).any())  # noqa: SLF001
    x_p0 = float(np.nanmean(rows_p[first, online._pelvis_idx, 0]))  # noqa: SLF001
    y_p0 = float(np.nanmean(rows_p[first, online._pelvis_idx, 1]))  # noqa: SLF001
    sim = _Sim(robot, vcfg, cfg.friction, q_stand, (x_p0 - cfg.set_distance_m, y_p0), dt)
    plan = _Plan(q_stand)
    events: list[tuple[float, str]] = []
    decisions: list[Decision] = []
    transitions: list[splice.TransitionCheck] = []
    n_rejected = 0
    t_end_person = float(t_p[-1])
    limit_s = max_duration_s if max_duration_s is not None else t_end_person + 120.0
    n_steps = int(limit_s / dt)
    log_every = max(1, round(1.0 / (cfg.log_rate_hz * dt)))
    log_rows: list[tuple[float, float, float, float, str, str]] = []
    log_pose: list[Array] = []   # per log row: base link y, z [m] and the measured joint angles [rad]
    pending_events: list[str] = []

    mode = "wait"   # wait -> lead -> walk (<-> paused) -> final
    paused: tuple[int, Array, int] | None = None  # (cycle row held, posture, ramp rows)
    current: splice.Track | None = None
    boundary = "r"  # the kind of landing the plan ends at
    d_ref = cfg.set_distance_m
    follow_start: float | None = None
    stop_time: float | None = None
    stop_target: float | None = None
    still_since: float | None = None
    person_body: dict[str, float] = dict(body or {})
    body_done = body is not None
    last_dec: tuple[float, float] | None = None
    err_acc = [0.0, 0.0]   # sum of the following error over the log rows since the last decision, and their count
    final_end: float | None = None
    fell_reason: str | None = None
    j_p = 0
    robot_x = float("nan")
    q_plan, qd_plan = plan.rows()

    def event(t: float, text: str) -> None:
        events.append((t, text))
        pending_events.append(text)

    def error_now(t: float) -> float:
        return (online.position_m - robot_x) - d_ref

    def scale_step(length: float) -> float:
        """The person's step length in the library's (robot-sized) terms, when target_scale = robot."""
        leg = person_body.get("leg_length_m")
        if cfg.target_scale == "robot" and leg and np.isfinite(leg) and leg > 0:
            return length * robot.legs["l"].leg_length_m / leg
        return length

    def surge_offset(cur: splice.Track) -> float:
        """Mean over the steady cycle of the base's position ahead of the straight line through its positions at
        the cycle's two right landings [m] (the robot is that much further on, on average, than at a landing)."""
        bx = cur.base_x[cur.cycle_start:cur.cycle_end + 1]
        line = np.linspace(bx[0], bx[-1], len(bx))
        return float(np.mean(bx - line))

    def warp_rows(cur: splice.Track, start: int, n: int, down: bool) -> tuple[Array, Array]:
        """n rows from cycle row ``start`` with the playback rate ramping 1 -> 0 (down) or 0 -> 1 (cosine):
        covers n / 2 cycle rows, so the robot comes to rest (or starts again) smoothly in double support."""
        tt = np.arange(n) / cur.rate_hz
        tr_s = n / cur.rate_hz
        if down:
            f = 0.5 * (1 + np.cos(np.pi * tt / tr_s))
            tau = tt / 2 + tr_s / (2 * np.pi) * np.sin(np.pi * tt / tr_s)
        else:
            f = 0.5 * (1 - np.cos(np.pi * tt / tr_s))
            tau = tt / 2 - tr_s / (2 * np.pi) * np.sin(np.pi * tt / tr_s)
        x = start + tau * cur.rate_hz
        grid = np.arange(len(cur.cycle_q))
        q = np.column_stack([np.interp(x, grid, cur.cycle_q[:, j]) for j in range(cur.cycle_q.shape[1])])
        qd = np.column_stack([np.interp(x, grid, cur.cycle_qd[:, j]) for j in range(cur.cycle_q.shape[1])])
        return q, qd * f[:, None]

    def switch_rows(cur: splice.Track, new: splice.Track, t: float, v_person: float) -> tuple[Array, Array] | None:
        """Rows from the present right-landing boundary to the new sample's left landing, or None.

        The splice pair is the smallest Q_c's (PAPER 5.3); with ``switch_qc_ratio`` > 1 the pairs within that
        ratio of the best Q_c (one per instant of the present window) are tried in the order of the following
        error they predict at the new sample's left landing (FK odometry of the very rows, the person walking
        on at ``v_person``): the transition's own travel (the pelvis moving from the present posture to the
        new one over the stance foot) then corrects the error instead of adding to it."""
        a0, a1 = cur.cycle_ds[0]
        b0, b1 = new.cycle_ds[0]
        step = max(1, int(round(cfg.splice_step_s / dt)))
        pairs = splice.find_splice(cur.cycle_q[a0:a1], new.cycle_q[b0:b1], weights=w_qc, joint_range=jrange,
                                   normalise=scfg.qc_normalise, step=step,
                                   top=10**9 if cfg.switch_qc_ratio > 1.0 else 5)
        cands = pairs[:5]
        if cfg.switch_qc_ratio > 1.0 and pairs and len(new.cycle_x) and len(cur.cycle_x):
            scored = []
            e_now = error_now(t)
            for i, j, qc in splice.near_best_pairs(pairs, cfg.switch_qc_ratio):
                i0, j0 = a0 + i, b0 + j
                trav = float(cur.cycle_x[i0] - cur.cycle_x[0]) + float(new.cycle_x[new.cycle_half] - new.cycle_x[j0])
                dur = (i0 + new.cycle_half - j0) / new.rate_hz
                scored.append((abs(e_now + v_person * dur - trav), i, j, qc))
            scored.sort()
            cands = [(i, j, qc) for _e, i, j, qc in scored[:cfg.stop_tries]] + pairs[:2]
        nonlocal n_rejected
        last = "no candidate"
        best_sw: tuple[float, Array, Array, splice.TransitionCheck] | None = None
        for i, j, _qc in cands:
            i0, j0 = a0 + i, b0 + j
            try:
                tq, tqd = splice.transition(robot, cur.cycle_q[i0 - 1], cur.cycle_q[i0],
                                            new.cycle_q[j0:new.cycle_half], new.rate_hz,
                                            support=new.support[new.cycle_start + j0:new.cycle_start
                                                                + new.cycle_half], stance="r")
            except UnreachableError as exc:
                last = str(exc)
                continue
            chk = splice.check_transition(robot, tq, tqd, new.support[new.cycle_start + j0:new.cycle_start +
                                                                       new.cycle_half],
                                          cur.cycle_q[i0] - new.cycle_q[j0], rate_hz=new.rate_hz,
                                          velocity_safety=cfg.velocity_safety,
                                          min_zmp_margin_m=cfg.min_zmp_margin_m, stance="r",
                                          max_jump_deg=cfg.max_jump_deg)
            if chk.ok:
                rows_q = np.concatenate([cur.cycle_q[:i0], tq])
                rows_qd = np.concatenate([cur.cycle_qd[:i0], tqd])
                if cfg.switch_qc_ratio <= 1.0:
                    transitions.append(chk)
                    return rows_q, rows_qd
                sup = np.concatenate([cur.support[cur.cycle_start:cur.cycle_start + i0],
                                      new.support[new.cycle_start + j0:new.cycle_start + new.cycle_half]])
                trav = float(splice.odometry(robot, rows_q, sup)[-1])
                cost = abs(error_now(t) + v_person * len(rows_q) / new.rate_hz - trav)
                if best_sw is None or cost < best_sw[0]:
                    best_sw = (cost, rows_q, rows_qd, chk)
                continue
            last = chk.reason
        if best_sw is not None:
            transitions.append(best_sw[3])
            return best_sw[1], best_sw[2]
        n_rejected += 1
        event(t, f"switch to {new.sample_id} rejected: {last}")
        return None

    def dipping(t: float, half_s: float | None = None, half_m: float = 0.0) -> bool:
        """The person's pelvis, over the last pause_short_window_s, is slower than (1 - pause_dip_margin) x
        its slowest such window over the stride before (a slow-down, seen before the 1 s speed shows it), and
        (with ``half_s``) at that speed the robot's next half cycle (half_s, half_m) would take it past its
        place: a person who only slows to a slower walk while the robot is behind does not stop the robot."""
        st = online.last_full_step
        if cfg.pause_dip_margin >= 1.0 or st is None:
            return False
        v_now, v_min = online.speed_dip(cfg.pause_short_window_s, st.stride_time_s)
        if not (np.isfinite(v_now) and np.isfinite(v_min) and v_now < (1.0 - cfg.pause_dip_margin) * v_min):
            return False
        return half_s is None or error_now(t) + v_now * half_s - half_m < 0.0

    def build_stop(cur: splice.Track, tr: splice.Track, side: str, win: tuple[int, int], i0: int, j0: int,
                   end: int, hold: tuple[int, Array] | None, extra_m: float
                   ) -> tuple[Array, Array, float, splice.TransitionCheck] | None:
        """The stop's rows: the robot's window up to row i0 (none when holding), the transition onto row j0 of
        ``tr`` (its swing lengthened by ``extra_m``), the rest of ``tr``; with the travel odometry predicts and
        the transition's check (with ``extra_m``, of every changed row). None = unreachable or outside the
        limits."""
        cs = cur.cycle_start

        def check(q: Array, qd: Array, sup: np.ndarray, jump: Array, stance: str) -> splice.TransitionCheck:
            return splice.check_transition(robot, q, qd, sup, jump, rate_hz=tr.rate_hz,
                                           velocity_safety=cfg.velocity_safety, min_zmp_margin_m=cfg.min_zmp_margin_m,
                                           stance=stance, max_jump_deg=cfg.max_jump_deg)

        q_prev, q_0 = (hold[1], hold[1]) if hold is not None else (cur.cycle_q[i0 - 1], cur.cycle_q[i0])
        try:
            tq, tqd = splice.transition(robot, q_prev, q_0, tr.q[j0:end], tr.rate_hz,
                                        support=tr.support[j0:end], stance=side)
        except UnreachableError:
            return None
        chk = check(tq, tqd, tr.support[j0:end], q_0 - tr.q[j0], side)
        if not chk.ok:
            return None
        new_q = np.concatenate([tq, tr.q[end:]])
        new_qd = np.concatenate([tqd, tr.qd[end:]])
        if extra_m:
            # the swing in the transition lands extra_m further and the next swing follows (check both: the
            # ZMP in the frame of the foot on the ground, the stance foot until the landing, then the other)
            sup_new = tr.support[j0:]
            try:
                new_q, new_qd, (_a, land, b) = splice.lengthen_stride(robot, new_q, new_qd, sup_new, side,
                                                                      extra_m, tr.rate_hz)
            except (UnreachableError, ValueError):
                return None
            parts = [(0, land, side, q_0 - tr.q[j0])]
            if b > land:
                parts.append((land, b, "r" if side == "l" else "l", np.zeros(len(q_0))))
            checks = [check(new_q[p0:p1], new_qd[p0:p1], sup_new[p0:p1], jmp, st) for p0, p1, st, jmp in parts]
            if not all(c.ok for c in checks):
                return None
            chk = splice.TransitionCheck(True, "ok", checks[0].max_jump_deg,
                                         max(c.max_velocity_ratio for c in checks),
                                         min(c.min_zmp_margin_m for c in checks))
        lead_q = cur.cycle_q[win[0]:i0] if hold is None else cur.cycle_q[:0]
        lead_qd = cur.cycle_qd[win[0]:i0] if hold is None else cur.cycle_qd[:0]
        q_rows = np.concatenate([lead_q, new_q])
        qd_rows = np.concatenate([lead_qd, new_qd])
        # predicted travel: odometry of exactly these rows (the transition's own travel included)
        sup = np.concatenate([cur.support[cs + win[0]:cs + i0]
                              if hold is None else np.array([], dtype=str), tr.support[j0:]])
        pred = float(splice.odometry(robot, q_rows, sup)[-1]) if len(sup) == len(q_rows) else \
            float(tr.base_x[-1] - tr.base_x[j0])
        return q_rows, qd_rows, pred, chk

    def stop_rows(cur: splice.Track, side: str, t: float, hold: tuple[int, Array] | None = None
                  ) -> tuple[Array, Array, str] | None:
        """Rows that splice into a library sample's decelerating steps and stand the robot up where the
        predicted travel (odometry) is nearest the remaining distance; None = walk on half a cycle."""
        nonlocal stop_target
        assert stop_target is not None
        stop_target = max(stop_target, online.position_m - d_ref)  # the person crept further
        remaining = stop_target - robot_x
        win = cur.cycle_ds[0] if side == "r" else cur.cycle_ds[1]
        if hold is not None:  # the robot stands still at row hold[0] of the window, posture hold[1]
            win = (hold[0], hold[0] + 1)
        half_adv = float(cur.base_x[cur.cycle_start + cur.cycle_half] - cur.base_x[cur.cycle_start]) \
            if side == "r" else cur.cycle_advance_m - float(cur.base_x[cur.cycle_start + cur.cycle_half]
                                                              - cur.base_x[cur.cycle_start])
        cs = cur.cycle_start
        # the robot's own travel from the window's start to a splice row i of the window (none when holding)
        lead_x = (cur.base_x[cs + win[0]:cs + win[1]] - cur.base_x[cs + win[0]]) if hold is None else np.zeros(1)
        options = []
        for tr in tracks.values():
            for a, b, s in tr.ds:
                if s != side or tr.phase[a] not in ("steady", "decelerate") or a < tr.cycle_start:
                    continue
                # splicing anywhere in the two DS windows: travel from (the rest of the sample after b) to
                # (after a, plus the robot's whole window)
                near = float(tr.base_x[-1] - tr.base_x[b - 1])
                far = float(tr.base_x[-1] - tr.base_x[a]) + float(lead_x[-1])
                options.append((near, far, tr, a, b))
        if not options:
            return None
        near = np.array([o[0] for o in options])
        far = np.array([o[1] for o in options])

        def gap(x: float) -> Array:
            return np.maximum.reduce([near - x, x - far, np.zeros(len(near))])

        # or halt here: the playback slows to rest inside this double support (as the pause does) and the robot
        # stands with its feet apart; the travel is the window's own, to the row where it comes to rest
        halt: tuple[float, int, int, float] | None = None   # (|error|, ramp start row, ramp rows, travel)
        if hold is not None:
            halt = (abs(remaining), -1, 0, 0.0)
            # resting in double support: it may also walk on a little inside the same window and halt again
            h_i = hold[0]
            w_end = next((b for a, b in cur.cycle_ds if a <= h_i < b), h_i + 1)
            n_full = (min(int(cfg.pause_ramp_s / dt), w_end - h_i - 2) // 2) * 2
            # the ramps' own travel is the least it can walk: shorter ramps (down to a quarter) reach nearer places
            for n_ramp in sorted({n_full, (n_full // 4) * 2, (n_full // 8) * 2}, reverse=True):
                if not (cfg.stop_halt and n_ramp >= 20):
                    continue
                ks = np.arange(h_i + n_ramp // 2, w_end - n_ramp // 2, max(1, int(round(cfg.splice_step_s / dt))))
                if ks.size:
                    trav = cur.base_x[cs + ks + n_ramp // 2] - cur.base_x[cs + h_i]
                    kb = int(np.argmin(np.abs(remaining - trav)))
                    if abs(remaining - trav[kb]) < halt[0]:
                        halt = (float(abs(remaining - trav[kb])), -2 - int(ks[kb]), n_ramp, float(trav[kb]))
        elif cfg.stop_halt:
            n_ramp = (min(int(cfg.pause_ramp_s / dt), win[1] - win[0] - 2) // 2) * 2
            if n_ramp >= 20:
                ks = np.arange(0, win[1] - win[0] - n_ramp, max(1, int(round(cfg.splice_step_s / dt))))
                if ks.size:
                    trav = cur.base_x[cs + win[0] + ks + n_ramp // 2] - cur.base_x[cs + win[0]]
                    kb = int(np.argmin(np.abs(remaining - trav)))
                    halt = (float(abs(remaining - trav[kb])), int(win[0] + ks[kb]), n_ramp, float(trav[kb]))
        now, later = float(gap(remaining).min()), float(gap(remaining - half_adv).min())
        if halt is not None:
            now = min(now, halt[0])
        if later < now and remaining - half_adv > float(near.min()) - 0.02:
            return None
        order = np.lexsort((np.abs(remaining - 0.5 * (near + far)), gap(remaining)))
        step = max(1, int(round(cfg.splice_step_s / dt)))
        best: tuple[float, Array, Array, str, float, splice.TransitionCheck] | None = None
        best_args: tuple[splice.Track, int, int, int] | None = None
        for k in order[:cfg.stop_options]:
            _n, _f, tr, a, b = options[int(k)]
            nxt = [d for d in tr.ds if d[0] > a]
            end = nxt[0][0] if nxt else len(tr.q)
            q_old = cur.cycle_q[win[0]:win[1]] if hold is None else hold[1][None, :]
            pairs = splice.find_splice(q_old, tr.q[a:b], weights=w_qc, joint_range=jrange,
                                       normalise=scfg.qc_normalise, step=step, top=10**9)
            # the stop trades some posture match (Q_c) for where the robot stands: among the pairs within
            # stop_qc_ratio x the best Q_c (each old row with its best new row), those whose predicted
            # travel is nearest the remaining distance are tried first
            cands = [(abs(remaining - float(lead_x[min(i, len(lead_x) - 1)]) - float(tr.base_x[-1] - tr.base_x[a + j])),
                      i, j) for i, j, _qc in splice.near_best_pairs(pairs, cfg.stop_qc_ratio)]
            cands.sort()
            for _err, i, j in cands[:cfg.stop_tries]:
                i0, j0 = win[0] + i, a + j
                built = build_stop(cur, tr, side, win, i0, j0, end, hold, 0.0)
                if built is None:
                    continue
                q_rows, qd_rows, pred, chk = built
                cost = abs(remaining - pred)
                if best is None or cost < best[0]:
                    best = (cost, q_rows, qd_rows, tr.sample_id, pred, chk)
                    best_args = (tr, i0, j0, end)
        if best is not None and best_args is not None and cfg.stop_adjust_max_m > 0 and best[0] > 1e-4:
            # the library's travels are discrete: lengthen or shorten the chosen stop's swing by what is left
            # (at most stop_adjust_max_m; odometry is not exactly linear in it, so a second pass corrects)
            tr, i0, j0, end = best_args
            extra = 0.0
            for _ in range(2):
                extra = float(np.clip(extra + remaining - best[4], -cfg.stop_adjust_max_m, cfg.stop_adjust_max_m))
                built = build_stop(cur, tr, side, win, i0, j0, end, hold, extra)
                if built is None or abs(remaining - built[2]) >= best[0]:
                    break
                best = (abs(remaining - built[2]), built[0], built[1], tr.sample_id, built[2], built[3])
        if halt is not None and (best is None or halt[0] <= best[0]):
            _e, k0, n_ramp, trav_h = halt
            if k0 == -1:
                q_rows, qd_rows = hold[1][None, :].copy(), np.zeros((1, len(hold[1])))  # type: ignore[index]
            elif k0 <= -2:  # from rest: ramp up, walk to row k, ramp down
                assert hold is not None
                k = -2 - k0
                uq, uqd = warp_rows(cur, hold[0], n_ramp, down=False)
                dq, dqd = warp_rows(cur, k, n_ramp, down=True)
                mid = slice(hold[0] + n_ramp // 2, k)
                q_rows = np.concatenate([uq, cur.cycle_q[mid], dq])
                qd_rows = np.concatenate([uqd, cur.cycle_qd[mid], dqd])
            else:
                rq, rqd = warp_rows(cur, k0, n_ramp, down=True)
                q_rows = np.concatenate([cur.cycle_q[win[0]:k0], rq])
                qd_rows = np.concatenate([cur.cycle_qd[win[0]:k0], rqd])
            event(t, f"stop: halt in double support with {cur.sample_id} (predicted travel {trav_h * 1000:.0f} mm "
                     f"of {remaining * 1000:.0f} mm remaining)")
            return q_rows, qd_rows, cur.sample_id
        if best is None:
            return None
        _c, q_rows, qd_rows, sid, pred, chk = best
        transitions.append(chk)
        event(t, f"stop: decelerate with {sid} (predicted travel {pred * 1000:.0f} mm of "
                 f"{remaining * 1000:.0f} mm remaining)")
        return q_rows, qd_rows, sid

    try:
        for k in range(n_steps):
            t = (k + 1) * dt
            # 1. the person's frames up to now
            while j_p < len(t_p) and t_p[j_p] <= t:
                online.push(float(t_p[j_p]), rows_p[j_p])
                j_p += 1
            # the person's stop: no foot in the air, pelvis still, for stop_hold_s
            if stop_time is None and online.steps and mode in ("walk", "paused", "final"):
                if j_p >= len(t_p):
                    stop_time, stop_target = t, online.position_m - d_ref
                    event(t, "capture ended: the person is taken as stopped")
                elif (pred := online.closing_position(cfg.closing_fraction, cfg.closing_gap_m,
                                                              cfg.step_speed_steps)) is not None:
                    stop_time, stop_target = t, max(pred, online.position_m) - d_ref
                    event(t, f"person closes the feet: predicted stop at x = {pred:.3f} m")
                elif online.walking() or not (abs(online.speed_now_mps) < cfg.stop_speed_mps):
                    still_since = None
                else:
                    still_since = t if still_since is None else still_since
                    if t - still_since >= cfg.stop_hold_s:
                        stop_time, stop_target = t, online.position_m - d_ref
                        event(t, "person stopped")
            # 2. plan more when the executed rows reach the plan's end
            if k >= len(q_plan) - 1:
                if mode == "wait":
                    # the first swing from standing covers half a stride: the first decision waits for a full one
                    step_p: PersonStep | None = online.last_full_step
                    if step_p is not None:
                        if not body_done:
                            body_done = True
                            if body_fn is not None:
                                person_body = dict(body_fn(person.iloc[:j_p]) or {})
                        v_first = step_p.speed_mps
                        if cfg.person_speed == "latest_step":  # as every later decision: the latest step's mean
                            v_s = online.speed_over(0.5 * step_p.stride_time_s)
                            v_first = v_s if np.isfinite(v_s) and v_s > 0 else v_first
                        dec = ctrl.decide(t, person_step_length_m=scale_step(step_p.step_length_m),
                                          person_speed_mps=v_first, error_m=0.0, error_rate_mps=0.0,
                                          current_id=None, body=person_body)
                        decisions.append(dec)
                        current = tracks[dec.chosen_id]
                        n_blend = int(cfg.stand_blend_s / dt)
                        q_now = q_plan[-1]
                        tq, tqd = splice.transition(robot, q_now, q_now, np.repeat(current.q[:1], n_blend, axis=0),
                                                    1.0 / dt)
                        plan.append(tq, tqd)
                        plan.append(current.q[:current.cycle_start], current.qd[:current.cycle_start])
                        mode, boundary = "lead", "r"
                        event(t, f"first cycle measured; start with {current.sample_id}")
                    else:
                        plan.append(np.repeat(q_plan[-1:], 100, axis=0), np.zeros((100, q_plan.shape[1])))
                elif mode in ("lead", "walk"):
                    assert current is not None
                    if mode == "lead":
                        mode = "walk"
                        follow_start = t
                        if cfg.distance_mode == "at_start":
                            # the distance now, at a right landing, less the robot base's mean lead over its
                            # cycle from where it is at the landing (it surges in double support): so the
                            # error's mean over the coming cycle starts at 0, not its value at this phase
                            d_ref = online.position_m - robot_x - surge_offset(current)
                        event(t, f"following starts (set distance {d_ref * 1000:.0f} mm)")
                    planned = False
                    win0 = current.cycle_ds[0] if boundary == "r" else current.cycle_ds[1]
                    n_ramp = (min(int(cfg.pause_ramp_s / dt), win0[1] - win0[0] - 2) // 2) * 2
                    last = online.last_step
                    first_half = float(current.base_x[current.cycle_start + current.cycle_half]
                                       - current.base_x[current.cycle_start])
                    half_adv = first_half if boundary == "r" else current.cycle_advance_m - first_half
                    half_rows = current.cycle_half if boundary == "r" else current.cycle_len - current.cycle_half
                    # wait only when the next half cycle could take the robot past its place (robot not far behind)
                    if (stop_time is None and cfg.pause_speed_ratio > 0 and last is not None and n_ramp >= 20
                            and (online.speed_now_mps < cfg.pause_speed_ratio * online.step_speed(cfg.step_speed_steps)
                                 or dipping(t, half_rows / current.rate_hz, half_adv))
                            and error_now(t) < half_adv):
                        rq, rqd = warp_rows(current, win0[0], n_ramp, down=True)
                        plan.append(rq, rqd)
                        paused = (win0[0] + n_ramp // 2, rq[-1].copy(), n_ramp)
                        mode, planned = "paused", True
                        event(t, "person slowing down: the robot waits in double support")
                    if not planned and stop_time is not None:
                        res = stop_rows(current, boundary, t)
                        if res is not None:
                            plan.append(res[0], res[1])
                            current = tracks[res[2]]
                            mode = "final"
                            planned = True
                    if not planned and boundary == "r" and stop_time is None:
                        e = error_now(t)
                        if cfg.error_estimate == "cycle_mean" and err_acc[1] == 0 and t == follow_start:
                            # following starts now: the set distance was taken so that the cycle mean is 0;
                            # the error at this landing is only the surge's phase
                            e = 0.0
                        elif cfg.error_estimate == "cycle_mean" and err_acc[1] > 0:
                            # the base surges in double support and idles in single support (+-20-40 mm within
                            # a slow cycle): the error at one landing carries that phase; its mean over the
                            # cycle just walked does not
                            e = err_acc[0] / err_acc[1]
                        err_acc[0] = err_acc[1] = 0.0
                        edot = 0.0 if last_dec is None else (e - last_dec[1]) / max(t - last_dec[0], dt)
                        last_dec = (t, e)
                        step_p = online.last_step
                        assert step_p is not None
                        # a person slowing down shows it in the pelvis before a slower step completes
                        v_h = step_p.speed_mps
                        if cfg.person_speed == "latest_step":
                            # the pelvis's mean over the last half stride (one step: the pelvis's own speed
                            # oscillates once per step, so the mean over one is free of it), ending now
                            v_s = online.speed_over(0.5 * step_p.stride_time_s)
                            if np.isfinite(v_s) and v_s > 0:
                                v_h = v_s
                        # (a clear slow-down only: the pelvis's 1 s speed also dips within every step)
                        if np.isfinite(online.speed_now_mps) and 0.0 <= online.speed_now_mps < \
                                (cfg.pause_speed_ratio if cfg.person_speed == "latest_step" else 1.0) * v_h:
                            v_h = max(online.speed_now_mps, cfg.min_target_speed_mps)
                        dec = ctrl.decide(t, person_step_length_m=scale_step(step_p.step_length_m),
                                          person_speed_mps=v_h,
                                          error_m=e, error_rate_mps=edot, current_id=current.sample_id,
                                          body=person_body)
                        decisions.append(dec)
                        if dec.saturated:
                            pending_events.append("saturated")
                        rows = None
                        if dec.switch and dec.chosen_id != current.sample_id:
                            # the chosen sample, then (if its transition is refused) the samples between the
                            # current one's speed and the target, nearest the target first: a step towards it
                            v_cur, v_tgt = current.speed_mps, dec.target_speed_mps
                            between = sorted((k for k, tr in tracks.items() if k not in (dec.chosen_id, current.sample_id)
                                              and abs(tr.speed_mps - v_tgt) < abs(v_cur - v_tgt)
                                              and (tr.speed_mps - v_cur) * (v_tgt - v_cur) > 0),
                                             key=lambda k: (abs(tracks[k].speed_mps - v_tgt), k))
                            for cand in [dec.chosen_id, *between[:cfg.switch_fallbacks]]:
                                rows = switch_rows(current, tracks[cand], t, v_h)
                                if rows is not None:
                                    event(t, f"switch {current.sample_id} -> {cand}")
                                    current = tracks[cand]
                                    plan.append(*rows)
                                    planned = True
                                    break
                        if not planned:
                            plan.append(current.cycle_q[:current.cycle_half], current.cycle_qd[:current.cycle_half])
                        boundary = "l"
                    elif not planned and boundary == "r":  # the person has stopped: walk on to the best stop
                        plan.append(current.cycle_q[:current.cycle_half], current.cycle_qd[:current.cycle_half])
                        boundary = "l"
                    elif not planned:
                        plan.append(current.cycle_q[current.cycle_half:], current.cycle_qd[current.cycle_half:])
                        boundary = "r"
                elif mode == "paused":
                    assert current is not None and paused is not None
                    hold_i, hold_q, n_ramp = paused
                    res = stop_rows(current, boundary, t, hold=(hold_i, hold_q)) if stop_time is not None else None
                    last = online.last_step
                    if res is not None:
                        plan.append(res[0], res[1])
                        current = tracks[res[2]]
                        mode, paused = "final", None
                    elif stop_time is not None or (
                            last is not None
                            and online.speed_now_mps >= cfg.pause_speed_ratio * min(
                                online.step_speed(cfg.step_speed_steps), last.speed_mps)
                            and not dipping(t)):
                        # the person has stopped (and standing here is not the best stop), or walks on at
                        # their latest step's pace, or the recent steps' if that is slower (a person who slowed
                        # to a slower walk is followed as soon as one slower cycle shows it), and no longer slows
                        rq, rqd = warp_rows(current, hold_i, n_ramp, down=False)
                        w_start = hold_i - n_ramp // 2
                        end = current.cycle_half if boundary == "r" else current.cycle_len
                        plan.append(rq, rqd)
                        plan.append(current.cycle_q[w_start + n_ramp:end], current.cycle_qd[w_start + n_ramp:end])
                        boundary = "l" if boundary == "r" else "r"
                        mode, paused = "walk", None
                        event(t, "robot walks on")
                    else:
                        plan.append(np.repeat(hold_q[None, :], 100, axis=0), np.zeros((100, len(hold_q))))
                elif mode == "final":
                    if final_end is None:
                        final_end = t
                        event(t, "robot stands")
                    plan.append(np.repeat(q_plan[-1:], 100, axis=0), np.zeros((100, q_plan.shape[1])))
                    if t - final_end >= cfg.tail_s:
                        break
                q_plan, qd_plan = plan.rows()
            # 3. one physics step
            sim.step(q_plan[k + 1].tolist(), qd_plan[k + 1].tolist())
            if (k + 1) % log_every == 0 or pending_events:
                pos, tilt, h = sim.base()
                robot_x = float(pos[0])
                if tilt > vcfg.fall_trunk_tilt_deg:
                    fell_reason = f"trunk tilt {tilt:.1f} deg > {vcfg.fall_trunk_tilt_deg:g} deg"
                elif h < vcfg.fall_base_height_ratio * sim.base_h0:
                    fell_reason = f"base height {h:.3f} m below {vcfg.fall_base_height_ratio:g} x start"
                elif sim.other_contact():
                    fell_reason = "a link other than a foot touched the ground"
                err = error_now(t) if mode in ("walk", "paused", "final") else float("nan")
                if mode == "walk" and err == err:
                    err_acc[0] += err
                    err_acc[1] += 1.0
                log_rows.append((t, online.position_m, robot_x, err * 1000.0,
                                 current.sample_id if current is not None else "", "; ".join(pending_events)))
                log_pose.append(np.concatenate([pos[1:3], sim.joints()[0]]))
                pending_events.clear()
                if fell_reason is not None:
                    events.append((t, f"fell: {fell_reason}"))
                    break
            elif (k + 1) % 10 == 0:
                robot_x = float(sim.base()[0][0])
    finally:
        sim.close()

    log = pd.DataFrame(log_rows, columns=list(LOG_COLUMNS))
    pose_cols = ["robot_y_m", "robot_z_m", *robot.joint_names]
    pose = np.vstack(log_pose) if log_pose else np.zeros((0, len(pose_cols)))
    log = pd.concat([log, pd.DataFrame(pose, columns=pose_cols)], axis=1)
    summary = summarise(log, decisions, transitions, events, cfg=cfg, follow_start=follow_start,
                        stop_time=stop_time, final_end=final_end, fell_reason=fell_reason, d_ref=d_ref,
                        n_rejected=n_rejected, ctrl=ctrl)
    return FollowResult(log, summary, decisions, events)


def summarise(log: pd.DataFrame, decisions: list[Decision], transitions: list[splice.TransitionCheck],
              events: list[tuple[float, str]], *, cfg: FollowConfig, follow_start: float | None,
              stop_time: float | None, final_end: float | None, fell_reason: str | None, d_ref: float,
              n_rejected: int, ctrl: FollowController) -> dict[str, Any]:
    """The summary.json keys of a follow trial (see the README's follow section)."""
    t = log["time_s"].to_numpy(float)
    e = log["error_mm"].to_numpy(float)
    t_stop = stop_time if stop_time is not None else (t[-1] if t.size else 0.0)
    fol = np.isfinite(e) & (t <= t_stop)
    if follow_start is not None:
        fol &= t >= follow_start
    tail = np.isfinite(e) & (t >= (final_end if final_end is not None else t_stop))
    final = float(np.mean(e[tail][-max(1, int(0.5 * cfg.log_rate_hz)):])) if tail.any() else None
    switches = sum(1 for _t, s in events if s.startswith("switch ") and "rejected" not in s)
    return {
        "max_following_error_mm": float(np.max(np.abs(e[fol]))) if fol.any() else None,
        "rms_following_error_mm": float(np.sqrt(np.mean(e[fol] ** 2))) if fol.any() else None,
        "final_error_mm": final,
        "settling_time_s": _settling_time(t[np.isfinite(e)], e[np.isfinite(e)], t_stop, cfg.final_band_mm)
        if stop_time is not None else None,
        "switches": switches,
        "switches_rejected": n_rejected,
        "fell": fell_reason is not None,
        "fall_reason": fell_reason,
        "largest_transition_jump_deg": max((c.max_jump_deg for c in transitions), default=0.0),
        "largest_transition_velocity_ratio": max((c.max_velocity_ratio for c in transitions), default=0.0),
        "smallest_transition_zmp_margin_mm": min((c.min_zmp_margin_m * 1000 for c in transitions), default=None),
        "transitions_inside_limits": all(c.ok for c in transitions),
        "saturated": any(d.saturated for d in decisions),
        "saturated_decisions": sum(1 for d in decisions if d.saturated),
        "saturated_high_decisions": sum(1 for d in decisions if d.saturation == "high"),
        "saturated_low_decisions": sum(1 for d in decisions if d.saturation == "low"),
        "n_decisions": len(decisions),
        "library_speed_range_mps": list(ctrl.speed_range_mps),
        "set_distance_m": d_ref,
        "distance_mode": cfg.distance_mode,
        "following_start_s": follow_start,
        "person_stop_s": stop_time,
        "robot_stand_s": final_end,
        "simulated_s": float(t[-1]) if t.size else 0.0,
        "decisions": [{"time_s": d.time_s, "person_speed_mps": d.person_speed_mps,
                       "person_step_length_m": d.person_step_length_m, "error_mm": d.error_m * 1000,
                       "target_speed_mps": d.target_speed_mps, "target_step_length_m": d.target_step_length_m,
                       "target_period_s": d.target_period_s, "best": d.best_id, "s_ret": d.best_s_ret,
                       "s_prev": d.s_prev, "chosen": d.chosen_id, "saturated": d.saturated,
                       "saturation": d.saturation} for d in decisions],
        "events": [{"time_s": a, "event": b} for a, b in events],
    }
