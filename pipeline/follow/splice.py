"""Library samples as gait cycles, the splice point and the transition between samples (PAPER.md 5.3).

- :func:`prepare_track` turns one library sample (its ``samples.parquet`` rows: joints, ``phase``,
  ``support``) into a :class:`Track`: its double-support (DS) instants, one steady gait cycle starting at
  a DS instant (the right foot's landing) made periodic in the soles' poses relative to the pelvis
  (then the leg IK), and the base travel of every row from the
  forward kinematics and the support column (:func:`odometry`).
- :func:`find_splice`: the splice point is the pair of instants (one in the current DS window of the
  robot's present trajectory, one in the new sample's matching DS window) of smallest Q_c
  (pipeline.similarity.q_c, weights and normalisation of ``[similarity]``).
- :func:`transition`: the new sample's rows from its splice instant on, with the soles (relative to the
  pelvis) offset by the difference of position and velocity at the splice, decaying to zero by the new
  sample's next landing along a quintic (zero acceleration at both ends), then the analytic leg IK:
  angles and velocities are continuous at both ends, the feet stay flat, the new gait shape is kept.
  (A joint-space quintic of the angles, :func:`quintic_offset` on q, bends a foot that is on the ground
  when the postures differ by the pelvis height: it made the robot fall.)
- :func:`check_transition`: inside the joint angle limits and ``velocity_safety`` x the velocity limits,
  and balance re-checked: the multi-body ZMP of the spliced rows (in the stance foot's frame) inside the
  support polygon of the feet in contact by ``min_zmp_margin_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline import similarity
from pipeline.retarget import balance
from pipeline.robot import kinematics as kin
from pipeline.robot.model import JOINT_TYPES, ROLES, RobotModel

Array = NDArray[np.float64]


# --------------------------------------------------------------------------------------------- tracks
def odometry(model: RobotModel, q: Array, support: NDArray[np.str_]) -> Array:
    """Forward base position x [m] (N,) of a joint trajectory walked on flat ground without slip.

    The feet in contact (``support``: ``double``, ``left``, ``right``) stay where they are in the world;
    the base is placed from the foot that has been in contact longest; a swinging foot is carried with the
    base. Starts at 0.
    """
    soles = kin.sole_poses(model, q)
    sx = {s: soles[s].pos[:, 0] for s in "lr"}
    contact_l = np.isin(support, ("left", "double"))
    contact_r = np.isin(support, ("right", "double"))
    base = np.zeros(len(q))
    foot_w = {"l": float(sx["l"][0]), "r": float(sx["r"][0])}
    since = {"l": 0, "r": 0}
    for i in range(len(q)):
        c = {"l": bool(contact_l[i]), "r": bool(contact_r[i])}
        for s in "lr":
            if not c[s]:
                since[s] = i + 1
        on = [s for s in "lr" if c[s]] or ["l", "r"]
        anchor = min(on, key=lambda s: since[s])
        base[i] = foot_w[anchor] - sx[anchor][i]
        for s in "lr":
            if not c[s]:
                foot_w[s] = base[i] + float(sx[s][i])
    return base


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    m = np.r_[False, np.asarray(mask, bool), False].astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


@dataclass(frozen=True)
class Track:
    """A library sample ready for following. Indices are rows of the sample (``rate_hz``)."""

    sample_id: str
    rate_hz: float
    q: Array                 # (N, 12) joint angles [rad], robot role order
    qd: Array                # (N, 12) joint velocities [rad/s]
    support: NDArray[np.str_]
    phase: NDArray[np.str_]
    base_x: Array            # (N,) odometry [m]
    ds: tuple[tuple[int, int, str], ...]   # DS windows (start, end, side that just landed), start > 0
    cycle_start: int         # the steady cycle: rows [cycle_start, cycle_end), starts at a right landing
    cycle_end: int
    cycle_q: Array           # (n, 12) the cycle made C1-periodic
    cycle_qd: Array
    cycle_half: int          # row of the cycle (relative) where the left foot lands
    cycle_ds: tuple[tuple[int, int], ...]  # the cycle's two DS windows (relative): right landing, left landing
    cycle_advance_m: float   # base travel over one cycle
    speed_mps: float         # cycle_advance_m / cycle duration
    cycle_x: Array = field(default_factory=lambda: np.zeros(0))  # (n,) odometry over the looped cycle [m], 0 at its start

    @property
    def cycle_len(self) -> int:
        return self.cycle_end - self.cycle_start


def prepare_track(sample_id: str, rows: pd.DataFrame, model: RobotModel) -> Track:
    """A :class:`Track` of one sample's library rows (``time_s``, joint columns, ``phase``, ``support``).

    The cycle: of the steady phase's right-landing DS instants, the consecutive pair whose joint angles
    and velocities differ least (the most periodic cycle); what is left of the mismatch is removed by a
    cubic Hermite offset that is zero (value and slope) at the cycle's start, so playing the lead-in and
    then the cycle again and again is C1.

    Raises:
        ValueError: the sample has no complete steady cycle.
    """
    t = rows["time_s"].to_numpy(float)
    rate = 1.0 / float(np.median(np.diff(t)))
    q = rows[list(model.joint_names)].to_numpy(float)
    qd = np.gradient(q, t, axis=0)
    support = rows["support"].astype(str).to_numpy()
    phase = rows["phase"].astype(str).to_numpy()
    ds = []
    for a, b in _runs(support == "double"):
        if a == 0:
            continue
        before = support[a - 1]
        ds.append((a, b, "r" if before == "left" else "l"))
    # right landings inside the steady part, and the one that ends it (the first of the deceleration)
    steady_r = [a for a, _b, s in ds if s == "r" and (phase[a] == "steady" or phase[a - 1] == "steady")]
    if len(steady_r) < 2:
        raise ValueError(f"sample {sample_id}: fewer than two right landings in its steady phase (no full cycle)")
    best, best_cost = (steady_r[0], steady_r[1]), np.inf
    for a, b in zip(steady_r[:-1], steady_r[1:], strict=True):
        cost = float(np.sum(np.abs(q[b] - q[a])))
        if cost < best_cost:
            best, best_cost = (a, b), cost
    c0, c1 = best
    period = (c1 - c0) / rate
    cq, cqd = periodic_cycle(model, q[c0:c1 + 1], rate)
    cycle_ds = []
    half = None
    for a, b, s in ds:
        if c0 <= a < c1:
            cycle_ds.append((a - c0, min(b, c1) - c0))
            if s == "l" and half is None:
                half = a - c0
    if half is None:
        raise ValueError(f"sample {sample_id}: no left landing inside its steady cycle")
    base_x = odometry(model, q, support)
    # the travel per cycle is that of the periodic cycle as it is played, looped (the second loop of three):
    # made periodic, a cycle whose two strides differ (a sample's first steady strides still catching up)
    # advances by another amount than the original rows did (p160_v005: 0.104 m there, 0.13 m looped)
    n_c = len(cq)
    sup_c = support[c0:c1]
    loop = odometry(model, np.vstack([cq, cq, cq, cq[:1]]), np.concatenate([sup_c, sup_c, sup_c, sup_c[:1]]))
    adv = float(loop[2 * n_c] - loop[n_c])
    cycle_x = loop[n_c:2 * n_c] - loop[n_c]
    return Track(sample_id, rate, q, qd, support, phase, base_x, tuple(ds), c0, c1, cq, cqd, half,
                 tuple(cycle_ds), adv, adv / period, cycle_x)


# --------------------------------------------------------------------------------------------- splice
def qc_weights(weights_by_type: tuple[float, ...]) -> Array:
    """(12,) w_ci per joint in role order from the six per-type weights of ``[similarity]``."""
    by = dict(zip(JOINT_TYPES, weights_by_type, strict=True))
    return np.array([by[r.rsplit("_", 1)[0]] for r in ROLES])


def find_splice(q_old: Array, q_new: Array, *, weights: Array, joint_range: Array, normalise: str = "range",
                step: int = 1, top: int = 5) -> list[tuple[int, int, float]]:
    """The ``top`` splice pairs (i old, j new, Q_c) of smallest Q_c, best first.

    Args:
        q_old: (A, 12) the candidate instants of the present trajectory (its DS window).
        q_new: (B, 12) the candidate instants of the new sample (its matching DS window).
        step: search every ``step``-th row of both.
    """
    ia = np.arange(0, len(q_old), step)
    ib = np.arange(0, len(q_new), step)
    diff = q_old[ia][:, None, :] - q_new[ib][None, :, :]
    qc = similarity.q_c(diff.reshape(-1, diff.shape[-1]) + 0.0, np.zeros(diff.shape[-1]), weights=weights,
                        joint_range=joint_range, normalise="range") if normalise == "range" else \
        similarity.q_c(np.repeat(q_old[ia], len(ib), axis=0), np.tile(q_new[ib], (len(ia), 1)), weights=weights,
                       normalise=normalise)
    order = np.argsort(qc, kind="stable")[:top]
    return [(int(ia[k // len(ib)]), int(ib[k % len(ib)]), float(qc[k])) for k in order]


def near_best_pairs(pairs: list[tuple[int, int, float]], qc_ratio: float) -> list[tuple[int, int, float]]:
    """Of ``pairs`` sorted by Q_c (:func:`find_splice`), those within ``qc_ratio`` x the best Q_c, one per old
    row ``i`` (its best new row), in Q_c order: the candidates when something else (where the robot will be)
    decides among near-equal splices."""
    if not pairs:
        return []
    qc_max = pairs[0][2] * qc_ratio + 1e-9
    seen: set[int] = set()
    out = []
    for i, j, qc in pairs:
        if qc > qc_max:
            break
        if i not in seen:
            seen.add(i)
            out.append((i, j, qc))
    return out


def quintic_offset(dq: Array, dqd: Array, n: int, rate_hz: float) -> tuple[Array, Array]:
    """(n, m) offset and its rate decaying from (dq, dqd) to 0 with zero acceleration at both ends."""
    dur = n / rate_hz
    u = np.arange(n) / n
    h0 = 1 - 10 * u**3 + 15 * u**4 - 6 * u**5
    h1 = u - 6 * u**3 + 8 * u**4 - 3 * u**5
    h0d = (-30 * u**2 + 60 * u**3 - 30 * u**4) / dur
    h1d = (1 - 18 * u**2 + 32 * u**3 - 15 * u**4) / dur
    return np.outer(h0, dq) + np.outer(h1, dqd * dur), np.outer(h0d, dq) + np.outer(h1d, dqd * dur)


def _rotvec(r: Array) -> Array:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_rotvec()


def _rot(rv: Array) -> Array:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(rv).as_matrix()


def relative_soles(model: RobotModel, q: Array) -> dict[str, kin.Pose]:
    """Sole poses in the base frame (pos (N, 3) [m], rot (N, 3, 3)) of joint rows ``q`` (N, 12)."""
    return kin.sole_poses(model, np.atleast_2d(q))


def with_sole_offsets(model: RobotModel, q: Array, off_pos: dict[str, Array], off_rotvec: dict[str, Array],
                      rate_hz: float) -> tuple[Array, Array]:
    """Joint rows whose soles (base frame) are those of ``q`` moved by per-row offsets, by the analytic leg IK.

    Offsets act on the feet relative to the pelvis, so a foot on the ground stays flat and, when both feet
    get the same offset, their distance is kept (the pelvis moves instead). Returns (q (N, 12), qdot).
    """
    s = relative_soles(model, q)
    pos = {k: s[k].pos + off_pos[k] for k in "lr"}
    rot = {k: np.einsum("nij,njk->nik", _rot(off_rotvec[k]), s[k].rot) for k in "lr"}
    out = kin.legs_ik(model, pos["l"], pos["r"], rot["l"], rot["r"])
    return out, np.gradient(out, 1.0 / rate_hz, axis=0)


def transition(model: RobotModel, q_prev: Array, q0: Array, q_new: Array, rate_hz: float, *,
               support: NDArray[np.str_] | None = None, stance: str | None = None) -> tuple[Array, Array]:
    """Rows from the present posture ``q0`` (``q_prev`` one row earlier) onto the new rows ``q_new`` (n, 12).

    The soles' positions (base frame) start at the present ones with the present velocities and join the new
    sample's along a quintic offset (zero acceleration at both ends); their orientations join along a
    quintic-weighted rotation; the leg IK turns them into joint angles. So angles and velocities are
    continuous at both ends (PAPER.md 5.3) and the feet stay flat on the ground in between.

    With ``support`` (n,) of ``q_new`` and the ``stance`` foot ("l"/"r": the one on the ground through the
    rows' single support), the offsets respect the contacts: the stance foot's offset (= the pelvis moving
    over it) decays over all n rows, and the other foot keeps the same offset as the stance foot while both
    are on the ground; the difference between the two (the change of the feet's spacing) is taken up only
    while that foot swings. Without it both feet's offsets decay independently, which in double support
    drags a foot along the floor when the two samples' feet are spaced differently. When the rows hold no
    swing of the other foot (a stop in the final double support) the spacing stays as it was.

    Raises:
        UnreachableError: a blended sole is out of the leg's reach.
    """
    n = len(q_new)
    old = relative_soles(model, np.stack([q_prev, q0]))
    new = relative_soles(model, q_new)
    off_p, off_r = {}, {}
    u = np.arange(n) / n
    h0 = 1 - 10 * u**3 + 15 * u**4 - 6 * u**5
    for k in "lr":
        v_old = (old[k].pos[1] - old[k].pos[0]) * rate_hz
        v_new = (new[k].pos[1] - new[k].pos[0]) * rate_hz if n > 1 else np.zeros(3)
        off_p[k] = quintic_offset(old[k].pos[1] - new[k].pos[0], v_old - v_new, n, rate_hz)[0]
        off_r[k] = np.outer(h0, _rotvec(old[k].rot[1] @ new[k].rot[0].T))
    if support is not None and stance in ("l", "r") and n > 0:
        sw = "l" if stance == "r" else "r"
        sup = np.asarray(support).astype(str)
        swing_label = "right" if sw == "l" else "left"   # the other foot is up while the stance foot alone supports
        up = np.flatnonzero(sup == swing_label)
        d_pos = old[sw].pos[1] - new[sw].pos[0] - (old[stance].pos[1] - new[stance].pos[0])
        d_rot = _rotvec(old[sw].rot[1] @ new[sw].rot[0].T) - _rotvec(old[stance].rot[1] @ new[stance].rot[0].T)
        g = np.ones(n)
        if up.size:
            a, b = int(up[0]), int(up[-1]) + 1
            w = (np.arange(b - a) + 0.5) / (b - a)
            g[a:b] = 1 - 10 * w**3 + 15 * w**4 - 6 * w**5
            g[b:] = 0.0
        off_p[sw] = off_p[stance] + np.outer(g, d_pos)
        off_r[sw] = off_r[stance] + np.outer(g, d_rot)
    return with_sole_offsets(model, q_new, off_p, off_r, rate_hz)


def lengthen_stride(model: RobotModel, q: Array, qd: Array, support: NDArray[np.str_], stance: str, extra_m: float,
                    rate_hz: float) -> tuple[Array, Array, tuple[int, int, int]]:
    """Rows ``q`` (n, 12; rates ``qd``) whose travel is ``extra_m`` longer (negative: shorter) along the base's x.

    ``stance`` is the foot on the ground at the rows' start. During the other foot's first swing the pelvis
    moves ``extra_m`` further over the stance foot (a quintic ramp, zero rate at both ends) and the swinging
    foot lands that much further on; during the stance foot's next swing it lands that much further too, so
    from there on the robot is ``q``'s, moved by ``extra_m``. Without that second swing (the rows end in double
    support) the pelvis stays ``extra_m`` ahead of the stance foot's planned place to the end. Nothing changes
    while both feet are down before the first swing; the feet stay flat (the leg IK keeps the soles' poses).

    Returns (q, qdot, (a, land, b)): the first swing starts at row a and lands at row ``land``; rows from b on
    are ``q``'s own (b = n when the offset is held to the end).

    Raises:
        ValueError: the rows hold no swing of the other foot.
        UnreachableError: a moved sole is out of the leg's reach.
    """
    n = len(q)
    sup = np.asarray(support).astype(str)
    own = "left" if stance == "l" else "right"     # the stance foot alone supports = the other foot swings
    other = "right" if stance == "l" else "left"
    first = _runs(sup == own)
    if not first:
        raise ValueError("the rows hold no swing of the other foot")
    a1, b1 = first[0]
    later = [r for r in _runs(sup == other) if r[0] >= b1]
    ramp = np.zeros(n)
    w = (np.arange(b1 - a1) + 0.5) / (b1 - a1)
    ramp[a1:b1] = 10 * w**3 - 15 * w**4 + 6 * w**5
    ramp[b1:] = 1.0
    b = n
    if later:
        a2, b2 = later[0]
        w2 = (np.arange(b2 - a2) + 0.5) / (b2 - a2)
        ramp[a2:b2] = 1 - (10 * w2**3 - 15 * w2**4 + 6 * w2**5)
        ramp[b2:] = 0.0
        b = b2
    zero = np.zeros((n, 3))
    off_p = {stance: -np.outer(ramp, [float(extra_m), 0.0, 0.0]), ("r" if stance == "l" else "l"): zero}
    out, outd = with_sole_offsets(model, q, off_p, {"l": zero, "r": zero}, rate_hz)
    q_out, qd_out = q.copy(), qd.copy()
    q_out[a1:b], qd_out[a1:b] = out[a1:b], outd[a1:b]
    return q_out, qd_out, (a1, b1, b)


def periodic_cycle(model: RobotModel, q: Array, rate_hz: float) -> tuple[Array, Array]:
    """Rows ``q`` (n + 1, 12) of one gait cycle (the last row = the next cycle's first) made periodic: the
    soles' end-of-cycle mismatch (base frame; position and velocity) is removed by a cubic Hermite offset
    that is zero at the cycle's start, orientations likewise; returns (n, 12) rows and their velocities."""
    n = len(q) - 1
    s = relative_soles(model, q)
    u = np.arange(n + 1) / n
    period = n / rate_hz
    h = 3 * u**2 - 2 * u**3
    g = (u**3 - u**2) * period
    off_p, off_r = {}, {}
    for k in "lr":
        p = s[k].pos
        v = np.gradient(p, 1.0 / rate_hz, axis=0)
        off_p[k] = -(np.outer(h, p[-1] - p[0]) + np.outer(g, v[-1] - v[0]))
        off_r[k] = -np.outer(h, _rotvec(s[k].rot[-1] @ s[k].rot[0].T))
    out, outd = with_sole_offsets(model, q, off_p, off_r, rate_hz)
    return out[:-1], outd[:-1]


@dataclass(frozen=True)
class TransitionCheck:
    ok: bool
    reason: str
    max_jump_deg: float       # largest |q_old - q_new| at the splice (what the transition absorbs)
    max_velocity_ratio: float  # largest |qdot| / limit over the transition
    min_zmp_margin_m: float


def check_transition(model: RobotModel, q: Array, qd: Array, support: NDArray[np.str_], jump: Array, *,
                     rate_hz: float, velocity_safety: float, min_zmp_margin_m: float,
                     stance: str, max_jump_deg: float = 180.0) -> TransitionCheck:
    """Joint angle and velocity limits, and the multi-body ZMP margin of the transition rows (PAPER.md 5.3).

    Args:
        q, qd: (n, 12) the transition rows; support: (n,) their support labels.
        jump: (12,) the posture difference at the splice [rad].
        stance: the foot on the ground throughout ("l" / "r"): the frame the ZMP is computed in.
        max_jump_deg: a larger posture difference at the splice is refused (the kinematic ZMP check
            passed transitions of 11.7 deg after which the simulated robot fell).
    """
    tol = 1e-6
    jump_deg = float(np.degrees(np.max(np.abs(jump))))
    over = (q < model.lower - tol) | (q > model.upper + tol)
    ratio = float(np.max(np.abs(qd) / model.velocity))
    if over.any():
        j = int(np.flatnonzero(over.any(axis=0))[0])
        return TransitionCheck(False, f"{ROLES[j]} leaves its angle limits", jump_deg, ratio, float("nan"))
    if ratio > velocity_safety:
        return TransitionCheck(False, f"velocity {ratio:.2f} x limit > {velocity_safety:g}", jump_deg, ratio,
                               float("nan"))
    if jump_deg > max_jump_deg:
        return TransitionCheck(False, f"posture jump {jump_deg:.1f} deg > {max_jump_deg:g} deg", jump_deg, ratio,
                               float("nan"))
    margin = zmp_margin(model, q, support, rate_hz=rate_hz, stance=stance)
    if margin < min_zmp_margin_m:
        return TransitionCheck(False, f"ZMP margin {margin * 1000:.1f} mm < {min_zmp_margin_m * 1000:g} mm",
                               jump_deg, ratio, margin)
    return TransitionCheck(True, "ok", jump_deg, ratio, margin)


def zmp_margin(model: RobotModel, q: Array, support: NDArray[np.str_], *, rate_hz: float, stance: str,
               edge_s: float = 0.02) -> float:
    """Smallest margin [m] of the multi-body ZMP of rows ``q`` to the support polygon, in the frame of the
    ``stance`` sole (held fixed on the ground); the first and last ``edge_s`` are left out (the numerical
    second derivative needs neighbours)."""
    n = len(q)
    if n < 8:
        return float("inf")
    t = np.arange(n) / rate_hz
    soles = kin.sole_poses(model, q)
    ref = soles[stance].pos
    frames = kin.link_transforms(model, q)
    coms = np.stack([lk.com_m for lk in model.links])
    link_com = np.einsum("nlij,lj->nli", frames[..., :3, :3], coms) + frames[..., :3, 3] - ref[:, None, :]
    masses = np.array([lk.mass_kg for lk in model.links])
    zmp = balance.multibody_zmp(t, link_com, masses)
    rel = {s: kin.Pose(soles[s].pos - ref, soles[s].rot) for s in "lr"}
    contact = {"l": np.isin(support, ("left", "double")), "r": np.isin(support, ("right", "double"))}
    m = balance.support_margins_of_soles(zmp, rel, contact, model.foot_length_m, model.foot_width_m)
    k = max(1, int(edge_s * rate_hz))
    inner = m[k:-k] if n > 2 * k + 1 else m
    inner = inner[np.isfinite(inner)]
    return float(inner.min()) if inner.size else float("inf")
