"""Tests of pipeline.follow.splice: odometry, Q_c splice search, the quintic transition and its checks."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.follow import splice
from pipeline.robot import kinematics as kin
from pipeline.robot.model import ROLES, load_robot


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return load_robot("gorobot2")


def _step(model, n: int = 400):  # type: ignore[no-untyped-def]
    """One right swing over a planted left foot: pelvis 0 -> 0.05 m, right sole -0.05 -> 0.15 m, then standing."""
    u = np.linspace(0.0, 1.0, n)
    s = 3 * u**2 - 2 * u**3
    pel = np.column_stack([0.05 * s, np.zeros(n), np.full(n, 0.44)])
    left = np.column_stack([np.zeros(n), np.full(n, 0.0625), np.zeros(n)])
    right = np.column_stack([-0.05 + 0.2 * s, np.full(n, -0.0625), 0.02 * np.sin(np.pi * u)])
    q = kin.legs_ik(model, left, right, pelvis_pos=pel)
    hold = np.repeat(q[-1:], 100, axis=0)
    support = np.array(["left"] * n + ["double"] * 100)
    return np.vstack([q, hold]), support


def test_odometry_recovers_base_travel(model) -> None:  # type: ignore[no-untyped-def]
    """Base travel from FK and the support column equals the pelvis travel the IK was given (0.05 m)."""
    q, support = _step(model)
    x = splice.odometry(model, q, support)
    assert x[0] == 0.0
    assert x[-1] == pytest.approx(0.05, abs=1e-6)
    assert np.all(np.diff(x) >= -1e-9)


def test_odometry_standing_is_zero(model) -> None:  # type: ignore[no-untyped-def]
    """A robot standing in double support does not move."""
    q, _ = _step(model)
    x = splice.odometry(model, np.repeat(q[:1], 50, axis=0), np.array(["double"] * 50))
    np.testing.assert_allclose(x, 0.0, atol=1e-12)


def test_quintic_offset_boundary_conditions() -> None:
    """The offset starts at (dq, dqd) and ends at zero value, rate (and acceleration)."""
    dq, dqd = np.array([0.1, -0.2]), np.array([0.5, 0.0])
    rate = 1000.0
    off, offd = splice.quintic_offset(dq, dqd, 800, rate)
    np.testing.assert_allclose(off[0], dq)
    np.testing.assert_allclose(offd[0], dqd)
    assert np.abs(off[-1]).max() < 1e-6 and np.abs(offd[-1]).max() < 1e-3
    # the rate is the derivative of the offset
    np.testing.assert_allclose(np.gradient(off, 1 / rate, axis=0)[5:-5], offd[5:-5], atol=2e-3)


def test_transition_continuous_at_both_ends(model) -> None:  # type: ignore[no-untyped-def]
    """The spliced rows start at the present posture (velocity continuous) and end on the new sample's; the
    planted foot stays flat throughout."""
    q, _ = _step(model)
    rate = 1000.0
    q_new = q[100:400]
    q_prev, q0 = q[39], q[40]  # a different posture: 60 rows earlier in the swing
    tq, tqd = splice.transition(model, q_prev, q0, q_new, rate)
    np.testing.assert_allclose(tq[0], q0, atol=1e-9)
    np.testing.assert_allclose(tqd[0], (q0 - q_prev) * rate, atol=0.05)
    np.testing.assert_allclose(tq[-1], q_new[-1], atol=1e-4)
    np.testing.assert_allclose(tqd[-5], np.gradient(q_new, 1 / rate, axis=0)[-5], atol=0.02)
    left = kin.sole_poses(model, tq)["l"]
    np.testing.assert_allclose(left.rot, np.broadcast_to(np.eye(3), left.rot.shape), atol=1e-9)


def test_periodic_cycle_wraps(model) -> None:  # type: ignore[no-untyped-def]
    """A cycle made periodic starts as the original and its end joins its start (angle and velocity)."""
    q, _ = _step(model)
    rows = q[:301]
    cq, cqd = splice.periodic_cycle(model, rows, 1000.0)
    np.testing.assert_allclose(cq[0], rows[0], atol=1e-9)
    assert len(cq) == 300
    # the next row after the last is the first again
    assert np.abs(cq[-1] + cqd[-1] / 1000.0 - cq[0]).max() < 2e-3


def test_find_splice_picks_smallest_qc() -> None:
    """The splice pair is where the two trajectories' postures are closest (identical rows give Q_c = 0)."""
    a = (np.arange(50) / 50)[:, None] * np.ones((1, 12))
    b = ((np.arange(50) + 25) / 50)[:, None] * np.ones((1, 12))
    best = splice.find_splice(a, b, weights=np.ones(12), joint_range=np.ones(12), top=3)
    i, j, qc = best[0]
    assert qc == pytest.approx(0.0, abs=1e-12)
    assert a[i, 0] == pytest.approx(b[j, 0])
    assert [c[2] for c in best] == sorted(c[2] for c in best)


def test_qc_weights_by_joint_type() -> None:
    """Six per-type weights expand to the 12 joints of both legs in role order."""
    w = splice.qc_weights((1.0, 0.5, 1.0, 1.0, 1.0, 0.0))
    assert w.shape == (12,) and w[ROLES.index("hip_roll_r")] == 0.5 and w[ROLES.index("ankle_roll_l")] == 0.0


def test_check_transition_limits_and_balance(model) -> None:  # type: ignore[no-untyped-def]
    """A standing transition passes (ZMP inside the feet); one beyond an angle or velocity limit fails."""
    q, support = _step(model)
    hold = np.repeat(q[-1:], 300, axis=0)
    sup = np.array(["double"] * 300)
    ok = splice.check_transition(model, hold, np.zeros_like(hold), sup, np.zeros(12), rate_hz=1000.0,
                                 velocity_safety=0.95, min_zmp_margin_m=0.0, stance="r")
    assert ok.ok and ok.min_zmp_margin_m > 0.01
    bad = hold.copy()
    bad[:, ROLES.index("knee_pitch_l")] = model.upper[ROLES.index("knee_pitch_l")] + 0.01
    res = splice.check_transition(model, bad, np.zeros_like(bad), sup, np.zeros(12), rate_hz=1000.0,
                                  velocity_safety=0.95, min_zmp_margin_m=0.0, stance="r")
    assert not res.ok and "knee_pitch_l" in res.reason
    fast = np.zeros_like(hold)
    fast[:, 0] = model.velocity[0]
    res = splice.check_transition(model, hold, fast, sup, np.zeros(12), rate_hz=1000.0, velocity_safety=0.95,
                                  min_zmp_margin_m=0.0, stance="r")
    assert not res.ok and "velocity" in res.reason


def test_check_transition_refuses_large_jump(model) -> None:  # type: ignore[no-untyped-def]
    """A splice whose postures differ by more than max_jump_deg is refused before the ZMP check."""
    q, _ = _step(model)
    hold = np.repeat(q[-1:], 100, axis=0)
    jump = np.zeros(12)
    jump[ROLES.index("knee_pitch_r")] = np.radians(12.0)
    res = splice.check_transition(model, hold, np.zeros_like(hold), np.array(["double"] * 100), jump,
                                  rate_hz=1000.0, velocity_safety=0.95, min_zmp_margin_m=0.0, stance="r",
                                  max_jump_deg=10.0)
    assert not res.ok and "jump" in res.reason and res.max_jump_deg == pytest.approx(12.0)


def _ds_then_swing(model, spacing_m: float, n_ds: int = 200, n_sw: int = 300):  # type: ignore[no-untyped-def]
    """Double support with the right foot spacing_m ahead of the left, then a left swing to 0.05 m past the
    right (right foot planted throughout); rows and support labels."""
    u = np.linspace(0.0, 1.0, n_sw)
    s = 3 * u**2 - 2 * u**3
    n = n_ds + n_sw
    right = np.column_stack([np.full(n, spacing_m), np.full(n, -0.0625), np.zeros(n)])
    lx = np.r_[np.zeros(n_ds), (spacing_m + 0.05) * s]
    lz = np.r_[np.zeros(n_ds), 0.02 * np.sin(np.pi * u)]
    left = np.column_stack([lx, np.full(n, 0.0625), lz])
    pel = np.column_stack([np.linspace(0.3 * spacing_m, spacing_m, n), np.zeros(n), np.full(n, 0.44)])
    q = kin.legs_ik(model, left, right, pelvis_pos=pel)
    return q, np.array(["double"] * n_ds + ["right"] * n_sw)


def test_contact_transition_keeps_feet_spacing_in_double_support(model) -> None:  # type: ignore[no-untyped-def]
    """With the support given, a splice between postures whose feet are spaced 60 and 20 mm apart keeps the
    present 60 mm while both feet are down (no foot dragged), takes up the change in the swing, and ends on
    the new rows; without it the spacing drifts during double support."""
    rate = 1000.0
    q_old, _ = _ds_then_swing(model, 0.06)
    q_new, sup = _ds_then_swing(model, 0.02)
    tq, _ = splice.transition(model, q_old[9], q_old[10], q_new[10:], rate, support=sup[10:], stance="r")
    soles = kin.sole_poses(model, tq)
    gap = soles["r"].pos[:, 0] - soles["l"].pos[:, 0]
    ds = slice(0, 190)
    np.testing.assert_allclose(gap[ds], 0.06, atol=1e-4)
    np.testing.assert_allclose(tq[-1], q_new[-1], atol=1e-4)
    # the swing foot lands where the new rows put it
    end_new = kin.sole_poses(model, q_new[-1:])
    np.testing.assert_allclose(soles["l"].pos[-1] - soles["r"].pos[-1], end_new["l"].pos[0] - end_new["r"].pos[0],
                               atol=1e-4)
    tq_free, _ = splice.transition(model, q_old[9], q_old[10], q_new[10:], rate)
    s_free = kin.sole_poses(model, tq_free)
    drift = np.ptp(s_free["r"].pos[ds, 0] - s_free["l"].pos[ds, 0])
    assert drift > 0.01  # the old behaviour this replaces: the feet slide 10+ mm relative to each other


def test_near_best_pairs_one_per_row_within_ratio() -> None:
    """Pairs within the Q_c ratio of the best, each old row once (with its best new row), in Q_c order."""
    pairs = [(3, 1, 0.10), (3, 2, 0.12), (5, 0, 0.15), (7, 4, 0.29), (8, 1, 0.31)]
    assert splice.near_best_pairs(pairs, 3.0) == [(3, 1, 0.10), (5, 0, 0.15), (7, 4, 0.29)]
    assert splice.near_best_pairs(pairs, 1.0) == [(3, 1, 0.10)]
    assert splice.near_best_pairs([], 3.0) == []


def _two_steps(model, n_ds: int = 150, n_sw: int = 300):  # type: ignore[no-untyped-def]
    """Double support (right foot 0.1 m ahead), a left swing 0 -> 0.2 m, double support, a right swing
    0.1 -> 0.3 m, double support; the pelvis moves 0.05 -> 0.25 m. Rows, rates and support labels."""
    rate = 1000.0
    u = np.linspace(0.0, 1.0, n_sw)
    s = 3 * u**2 - 2 * u**3
    arc = 0.02 * np.sin(np.pi * u)
    seg = [n_ds, n_sw, n_ds, n_sw, n_ds]
    n = sum(seg)
    lx = np.concatenate([np.zeros(n_ds), 0.2 * s, np.full(n_ds + n_sw + n_ds, 0.2)])
    lz = np.concatenate([np.zeros(n_ds), arc, np.zeros(n_ds + n_sw + n_ds)])
    rx = np.concatenate([np.full(n_ds + n_sw + n_ds, 0.1), 0.1 + 0.2 * s, np.full(n_ds, 0.3)])
    rz = np.concatenate([np.zeros(n_ds + n_sw + n_ds), arc, np.zeros(n_ds)])
    pel = np.column_stack([np.linspace(0.05, 0.25, n), np.zeros(n), np.full(n, 0.44)])
    q = kin.legs_ik(model, np.column_stack([lx, np.full(n, 0.0625), lz]),
                    np.column_stack([rx, np.full(n, -0.0625), rz]), pelvis_pos=pel)
    sup = np.array(["double"] * n_ds + ["right"] * n_sw + ["double"] * n_ds + ["left"] * n_sw + ["double"] * n_ds)
    return q, np.gradient(q, 1.0 / rate, axis=0), sup, rate


@pytest.mark.parametrize("extra", [0.012, -0.015])
def test_lengthen_stride_moves_the_robot_by_extra(model, extra: float) -> None:  # type: ignore[no-untyped-def]
    """The travel changes by extra_m; nothing changes before the first swing or after the second; the first
    swing lands extra_m further (the feet's spacing in the double support between grows by it) and the
    rows stay smooth (no step in angle or rate larger than the walk's own)."""
    q, qd, sup, rate = _two_steps(model)
    q2, qd2, (a, land, b) = splice.lengthen_stride(model, q, qd, sup, "r", extra, rate)
    assert (a, land, b) == (150, 450, 900)
    x0, x1 = splice.odometry(model, q, sup), splice.odometry(model, q2, sup)
    assert x1[-1] - x0[-1] == pytest.approx(extra, abs=2e-4)
    np.testing.assert_array_equal(q2[:a], q[:a])
    np.testing.assert_array_equal(q2[b:], q[b:])
    s0, s1 = kin.sole_poses(model, q), kin.sole_poses(model, q2)
    gap0 = s0["l"].pos[land:600, 0] - s0["r"].pos[land:600, 0]
    gap1 = s1["l"].pos[land:600, 0] - s1["r"].pos[land:600, 0]
    np.testing.assert_allclose(gap1 - gap0, extra, atol=1e-6)
    # the planted right foot stays flat during the first swing: only its x relative to the pelvis changes
    np.testing.assert_allclose(s1["r"].pos[a:land, 1:], s0["r"].pos[a:land, 1:], atol=1e-6)
    assert np.abs(np.diff(q2, axis=0)).max() <= np.abs(np.diff(q, axis=0)).max() * 1.5 + 1e-9
    np.testing.assert_allclose(qd2, np.gradient(q2, 1.0 / rate, axis=0), atol=0.05)


def test_lengthen_stride_holds_without_a_second_swing_and_needs_a_swing(model) -> None:  # type: ignore[no-untyped-def]
    """Rows that end after the first swing keep the pelvis extra_m ahead to their end; rows without a swing
    of the other foot are refused."""
    q, qd, sup, rate = _two_steps(model)
    cut = 600
    q2, _, (_a, _land, b) = splice.lengthen_stride(model, q[:cut], qd[:cut], sup[:cut], "r", 0.01, rate)
    assert b == cut
    x0, x1 = splice.odometry(model, q[:cut], sup[:cut]), splice.odometry(model, q2, sup[:cut])
    assert x1[-1] - x0[-1] == pytest.approx(0.01, abs=2e-4)
    with pytest.raises(ValueError, match="no swing"):
        splice.lengthen_stride(model, q[:150], qd[:150], sup[:150], "r", 0.01, rate)
