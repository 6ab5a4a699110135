"""Unit tests of the retarget steps: scaling, composition, limits, flat-foot shares, fits."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.retarget import compose, fit, flatfoot, limits, scale
from pipeline.retarget.example import example_kinematics

HUMAN = scale.Geometry(leg_length_m=0.90, ankle_height_m=0.07, hip_spacing_m=0.18, ankle_spacing_m=0.20)
ROBOT = scale.Geometry(leg_length_m=0.49, ankle_height_m=0.086, hip_spacing_m=0.125, ankle_spacing_m=0.125)


# ------------------------------------------------------------------------------------------------ scale


def test_scale_points_translates_then_scales() -> None:
    """Points are moved by the ankle-marker origin first, then multiplied by diag(k)."""
    p = np.array([[1.0, 0.5, 0.2], [2.0, -0.5, 0.0]])
    out = scale.scale_points(p, origin=np.array([1.0, 0.0, 0.0]), k=(0.5, 2.0, 3.0))
    np.testing.assert_allclose(out, [[0.0, 1.0, 0.6], [0.5, -1.0, 0.0]])


def test_default_ratios_follow_the_geometry() -> None:
    """k_i1 = step ratio, k_12 hip spacing, k_22 ankle spacing, k_13 leg length, k_23 ankle height ratios."""
    r = scale.default_ratios(HUMAN, ROBOT, human_step_length_m=1.3, robot_step_length_m=0.2)
    assert r.hip == pytest.approx((0.2 / 1.3, 0.125 / 0.18, 0.49 / 0.90))
    assert r.ankle == pytest.approx((0.2 / 1.3, 0.125 / 0.20, 0.086 / 0.07))
    o = scale.override_ratios(r, {"k_hip_vertical": 0.6, "k_ankle_lateral": 0.0})
    assert o.hip[2] == 0.6 and o.ankle[1] == r.ankle[1]


def test_robot_step_length_is_capped() -> None:
    """The robot's step is the person's scaled by leg length, never above the configured maximum."""
    assert scale.robot_step_length(0.3, HUMAN, ROBOT, max_step_length_m=0.2) == pytest.approx(0.3 * 0.49 / 0.9)
    assert scale.robot_step_length(1.3, HUMAN, ROBOT, max_step_length_m=0.2) == 0.2


def test_froude_time_scaling_and_speed_cap() -> None:
    """Froude gives sqrt(L_R/L_H); a fast person is stretched until speed and period are within limits."""
    ts = scale.time_scaling(method="froude", human_period_s=1.1, robot_step_length_m=0.2, human=HUMAN, robot=ROBOT,
                            max_speed_mps=0.1, min_period_s=1.0)
    assert ts.base_factor == pytest.approx(np.sqrt(0.49 / 0.90))
    period = 1.1 * ts.factor
    assert 0.2 / period == pytest.approx(0.1) and ts.stretch > 1 and "speed" in ts.reason
    slow = scale.time_scaling(method="fixed", fixed_factor=1.0, human_period_s=7.2, robot_step_length_m=0.2,
                              human=HUMAN, robot=ROBOT, max_speed_mps=0.1, min_period_s=2.0)
    assert slow.factor == 1.0 and slow.reason == ""


# ---------------------------------------------------------------------------------------------- compose


def _steady() -> list[compose.SteadyStep]:
    return [compose.SteadyStep("l" if i % 2 == 0 else "r", 0.1, 0.0625 if i % 2 == 0 else -0.0625, 0.8, 0.3, 0.03)
            for i in range(4)]


def test_human_swings_and_steady_part() -> None:
    """Every swing of the example walk is found; the steady part alternates sides in whole cycles."""
    df, _ = example_kinematics(n_cycles=3, rate_hz=100.0)
    soles = {s: df[[f"sole_{s}_x", f"sole_{s}_y", f"sole_{s}_z"]].to_numpy() for s in "lr"}
    contact = {s: df[f"contact_{s}"].to_numpy() for s in "lr"}
    sw = compose.human_swings(df["time_s"].to_numpy(), soles, contact)
    assert len(sw) == 8
    steady = compose.steady_swings(sw, trim=1)
    assert len(steady) == 6 and all(a.side != b.side for a, b in zip(steady, steady[1:]))
    assert all(abs((w.end[0] - w.start[0]) - 1.3) < 0.02 for w in steady)
    assert all(abs(w.height_m - 0.08) < 0.005 for w in steady)


def test_compose_plan_phases_feet_and_zmp() -> None:
    """Squat .. stand spans tile the timeline; feet end side by side; soles flat on the floor in contact;
    the ZMP reference sits on the stance sole in single support."""
    plan = compose.compose_plan(_steady(), half_width_m=0.0625, hold_s=0.5, squat_s=1.0, shift_s=1.0, n_accel=2,
                                n_decel=2, transition_height_m=0.02, min_half_width_m=0.06)
    spans = [plan.phase_spans[p] for p in compose.PHASES]
    assert spans[0][0] == 0.0 and spans[-1][1] == pytest.approx(plan.duration_s)
    assert all(a[1] == pytest.approx(b[0]) for a, b in zip(spans, spans[1:]))
    sides = [s.side for s in plan.steps]
    assert all(a != b for a, b in zip(sides, sides[1:]))
    last = {s.side: s.end for s in plan.steps}
    assert last["l"][0] == pytest.approx(last["r"][0])
    tl = compose.sample_plan(plan, 200.0)
    for s in "lr":
        assert np.all(tl.soles[s][tl.contact[s], 2] == 0.0)
        assert tl.soles[s][:, 2].max() == pytest.approx(max(st.height_m for st in plan.steps if st.side == s), rel=1e-3)
    zmp = compose.zmp_reference(plan, tl.t)
    single = tl.support == "left"
    np.testing.assert_allclose(zmp[single], tl.soles["l"][single, :2], atol=1e-9)
    assert np.abs(np.diff(zmp, axis=0)).max() < 0.01  # continuous


def test_compose_plan_keeps_each_foot_on_its_side() -> None:
    """A person's foot landing across the midline (OpenCap walkingTS1: the right foot 2 mm left of it) is
    placed min_half_width_m out on its own side, so the robot's feet never cross; a foot on its own side but
    too close keeps its side too, one far enough out keeps its y."""
    steps = _steady()
    steps[1] = compose.SteadyStep("r", 0.1, +0.002, 0.8, 0.3, 0.03)   # across the midline
    steps[2] = compose.SteadyStep("l", 0.1, 0.01, 0.8, 0.3, 0.03)     # own side, too close
    plan = compose.compose_plan(steps, half_width_m=0.0625, hold_s=0.5, squat_s=1.0, shift_s=1.0, n_accel=2,
                                n_decel=2, transition_height_m=0.02, min_half_width_m=0.06)
    steady = [st for st in plan.steps if st.phase == "steady"]
    assert [st.side for st in steady] == ["l", "r", "l", "r"]
    assert [st.end[1] for st in steady] == pytest.approx([0.0625, -0.06, 0.06, -0.0625])
    assert all((st.end[1] > 0) == (st.side == "l") for st in plan.steps)


def test_swing_profile_leaves_and_lands_at_rest() -> None:
    """Swing progress and lift have zero velocity at lift-off and landing, even with a person's shape."""
    u = np.linspace(0, 1, 101)
    st = compose.RobotStep("l", 0.0, 1.0, (0.0, 0.06), (0.1, 0.06), 0.03, "steady",
                           progress=u**0.7, lift=np.sin(np.pi * u) ** 0.5)
    uu = np.array([0.0, 1e-4, 1 - 1e-4, 1.0])
    prog, lift = compose.swing_profile(st, uu)
    assert prog[0] == pytest.approx(0.0) and prog[-1] == pytest.approx(1.0)
    assert abs(prog[1] - prog[0]) / 1e-4 < 1e-2 and abs(prog[3] - prog[2]) / 1e-4 < 1e-2
    assert lift[0] == pytest.approx(0.0, abs=1e-12) and abs(lift[1]) / 1e-4 < 1e-2


# ----------------------------------------------------------------------------------------------- limits


def test_quintic_matches_its_boundary_conditions() -> None:
    """The quintic matches position, velocity and acceleration at both ends."""
    c = limits.quintic_coefficients(1.0, 3.0, (0.1, 0.5, -1.0), (0.4, 0.0, 2.0))
    poly = np.polynomial.Polynomial(c)
    for order, (x, want) in enumerate([(0.0, 0.1), (0.0, 0.5), (0.0, -1.0)]):
        assert poly.deriv(order)(x) == pytest.approx(want)
    for order, want in enumerate((0.4, 0.0, 2.0)):
        assert poly.deriv(order)(2.0) == pytest.approx(want)


def test_replan_quintic_keeps_joint_inside_and_continuous() -> None:
    """Re-planning brings the peak inside the limit, keeps angle and velocity continuous, and leaves the
    trajectory outside [t1 - ts, t3 + ts] unchanged."""
    t = np.linspace(0, 4, 4001)
    q = 0.4 * np.sin(2 * np.pi * t / 4)
    out = limits.replan_quintic(t, q, -1.0, 0.3, ts_s=0.3, margin=0.01)
    assert out.max() <= 0.3 + 1e-9
    v = np.gradient(out, t)
    assert np.abs(np.diff(v)).max() < 5e-3  # no velocity jumps
    vs = limits.violations(q[:, None], np.array([-1.0]), np.array([0.3]))
    t1, t3 = t[vs[0].start], t[vs[0].end]
    outside = (t < t1 - 0.3 * 1.5**5) | (t > t3 + 0.3 * 1.5**5)
    np.testing.assert_array_equal(out[outside], q[outside])


def test_com_shift_fixes_an_angle_limit() -> None:
    """A horizontal pelvis shift brings a joint that depends on it inside its range, smoothly."""
    t = np.linspace(0, 4, 2001)
    pelvis = np.zeros((t.size, 3))
    pelvis[:, 0] = 0.05 * np.sin(2 * np.pi * t / 4)

    def ik(p: np.ndarray, index: np.ndarray | None) -> np.ndarray:
        return np.column_stack([10.0 * p[:, 0], p[:, 1]])  # joint 0 grows with the forward position

    lo, hi = np.array([-1.0, -1.0]), np.array([0.4, 1.0])
    new, q, rep = limits.enforce_angle_limits(t, pelvis, ik, lo, hi, pitch_joints=np.array([True, False]),
                                              ts_s=0.3, margin_rad=0.01, max_shift_m=0.05)
    assert not rep.unresolved and rep.shifts and rep.shifts[0]["axis"] == "x"
    assert q[:, 0].max() <= 0.4
    assert np.abs(np.diff(np.gradient(new[:, 0], t))).max() < 5e-3  # continuous velocity (ramp accel < 2.5 m/s^2)


def test_time_stretch_brings_velocity_under_the_limit() -> None:
    """Local time stretching, then re-interpolation, leaves every velocity under the limit and the
    visited positions (the CoM height profile) unchanged."""
    t = np.linspace(0, 2, 2001)
    q = np.column_stack([np.sin(2 * np.pi * t), 0.1 * t])
    vmax = np.array([4.0, 10.0])
    tau, worst = limits.time_stretch(t, q, vmax, safety=0.9)
    assert worst > 1.5
    grid, q2 = limits.resample_uniform(tau, q, 1000.0)
    v2 = np.gradient(q2, grid, axis=0)
    assert np.all(np.abs(v2).max(axis=0) <= vmax * 0.95)
    assert q2[:, 0].max() == pytest.approx(1.0, abs=1e-4) and grid[-1] > t[-1]


# --------------------------------------------------------------------------------------------- flatfoot


@pytest.mark.parametrize("delta", [0.05, -0.08])
def test_margin_shares_remove_the_tilt_within_limits(delta: float) -> None:
    """Margin-proportional shares sum to -theta_Delta and keep every joint inside its range."""
    q = np.array([[-0.4, 0.8, -0.38]])
    lo, hi = np.array([-1.7, 0.0, -1.31]), np.array([0.52, 2.27, 0.35])
    d = flatfoot.shares(q, np.array([delta]), lo, hi, rule="margin")
    assert d.sum() == pytest.approx(-delta)
    assert np.all(q + d >= lo) and np.all(q + d <= hi)
    margins = np.where(-delta > 0, hi - q[0], q[0] - lo)
    np.testing.assert_allclose(d[0] / d[0].sum(), margins / margins.sum())


def test_printed_rule_moves_the_joint_nearest_its_limit_most() -> None:
    """The printed w_i (inverse margins) gives the largest share to the joint closest to a limit."""
    q = np.array([[-0.4, 0.05, -0.38]])
    lo, hi = np.array([-1.7, 0.0, -1.31]), np.array([0.52, 2.27, 0.35])
    d = flatfoot.shares(q, np.array([-0.05]), lo, hi, rule="printed")
    assert d.sum() == pytest.approx(0.05) and np.argmax(np.abs(d[0])) == 1


# -------------------------------------------------------------------------------------------------- fit


def test_moving_average_matches_eq_2() -> None:
    """The moving average is the mean of 2n+1 neighbours and leaves a constant unchanged."""
    x = np.arange(20, dtype=float) ** 2
    out = fit.moving_average(x, half_width=2)
    assert out[10] == pytest.approx(np.mean(x[8:13]))
    np.testing.assert_allclose(fit.moving_average(np.full(9, 3.0), half_width=3), 3.0)


def test_fits_recover_their_own_families() -> None:
    """Each family recovers a signal of its own form (R^2 > 0.9999); SSE, R^2 and RMSE agree."""
    t = np.linspace(0, 2, 201)
    sines = 0.3 * np.sin(2.1 * t + 0.4) + 0.1 * np.sin(6.5 * t + 1.0) - 0.05 * np.sin(0.3 * t + 1.2)
    f = fit.fit_sum_of_sines(t, sines, n_terms=8)
    assert f.r2 > 0.9999
    four = 0.2 + 0.3 * np.cos(np.pi * t) - 0.1 * np.sin(3 * np.pi * t)
    assert fit.fit_fourier(t, four, n_terms=4).r2 > 0.99999
    gauss = 0.5 * np.exp(-((t - 0.7) / 0.2) ** 2) - 0.2 * np.exp(-((t - 1.4) / 0.3) ** 2)
    g = fit.fit_gaussian(t, gauss, n_terms=4)
    assert g.r2 > 0.9999
    sse, r2, rmse = fit.quality(gauss, g(t))
    assert sse == pytest.approx(g.sse) and rmse == pytest.approx(np.sqrt(sse / t.size))
    assert np.allclose(f(t), fit.evaluate("sines", np.array(f.params), t - t[0]))


def test_fit_segments_blend_continuously() -> None:
    """Segment fits are cross-faded: the whole fitted trajectory has no jumps in angle or velocity."""
    t = np.linspace(0, 6, 3001)
    q = np.column_stack([np.sin(2 * np.pi * t / 3) + 0.1 * t, np.cos(2 * np.pi * t / 2)])
    res = fit.fit_segments(t, q, [2.0, 4.0], joints=["a", "b"], families=("sines", "fourier"), chosen="sines",
                           n_terms=8, fit_rate_hz=50.0, blend_s=0.3)
    assert len(res.segments) == 3 and set(res.table["a"]) == {"sines", "fourier"}
    for fam in ("sines", "fourier"):
        y = res.trajectories[fam]
        assert np.abs(y - q).max() < 0.01
        v = np.gradient(y, t, axis=0)
        assert np.abs(v - np.gradient(q, t, axis=0)).max() < 0.05  # a jump at a boundary would be far larger


def test_flat_sole_constraint_signs_from_fk() -> None:
    """With every pitch axis along +y the sole pitch is the sum of hip, knee and ankle pitch: s_i = +1;
    a tilted stance foot is made flat (FK pitch 0) by the margin shares, inside the limits."""
    from pipeline.retarget.checks import sole_tilt
    from pipeline.robot import kinematics as kin
    from pipeline.robot.model import ROLES, load_robot

    m = load_robot("gorobot2")
    q = kin.legs_ik(m, np.array([0.05, 0.0625, -0.37]), np.array([-0.05, -0.0625, -0.37]))
    cols = [ROLES.index(r) for r in ("hip_pitch_l", "knee_pitch_l", "ankle_pitch_l")]

    def pitch(qq: np.ndarray) -> np.ndarray:
        return sole_tilt(kin.sole_poses(m, qq)["l"].rot)[0]

    signs = flatfoot.constraint_signs(pitch, q, cols)
    np.testing.assert_array_equal(signs, [1.0, 1.0, 1.0])
    tilted = np.tile(q, (3, 1))
    tilted[:, cols[2]] += np.array([0.02, -0.03, 0.01])
    fixed, n = flatfoot.compensate(tilted, pitch(tilted), np.ones(3, bool), m.lower, m.upper, columns=cols,
                                   signs=signs)
    assert n == 3 and np.abs(pitch(fixed)).max() < 1e-9
    assert np.all(fixed >= m.lower) and np.all(fixed <= m.upper)
