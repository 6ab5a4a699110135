"""Tests of pipeline.retarget.balance: ZMP models, ZMP reference, preview control, support margins, pelvis
correction and the whole balance plan on straight walks of both robots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from pipeline.config import load_section
from pipeline.errors import ConfigError
from pipeline.retarget import balance as B
from pipeline.robot import kinematics as K
from pipeline.robot.model import RobotModel, load_robot

G = 9.81


def _straight_walk(*, dt: float = 0.005, n_steps: int = 6, step_m: float = 0.2, single_s: float = 0.8,
                   double_s: float = 0.2, width_m: float = 0.125, stand_s: float = 2.0, lift_m: float = 0.03):
    """A footstep timeline: stand, n_steps steps (right foot first, half a step first), stand.

    Returns t (N,), sole_l (N, 3), sole_r (N, 3), support (N,) labels.
    """
    segs: list[tuple[float, str, str | None]] = [(stand_s, "double", None)]
    swing = "r"
    for _ in range(n_steps):
        segs.append((single_s, "left" if swing == "r" else "right", swing))
        segs.append((double_s, "double", None))
        swing = "l" if swing == "r" else "r"
    segs[-1] = (stand_s, "double", None)
    t = np.arange(0.0, sum(s[0] for s in segs) + 1e-9, dt)
    feet = {"l": np.array([0.0, width_m / 2]), "r": np.array([0.0, -width_m / 2])}
    soles = {s: np.zeros((t.size, 3)) for s in "lr"}
    support = np.empty(t.size, dtype=object)
    t0, k = 0.0, 0
    for dur, sup, sw in segs:
        sel = (t >= t0 - 1e-9) & (t < t0 + dur - 1e-9)
        if t0 + dur >= t[-1]:
            sel |= t >= t0 - 1e-9
        support[sel] = sup
        for s in "lr":
            soles[s][sel, :2] = feet[s]
        if sw is not None:
            adv = step_m / 2 if k in (0, n_steps - 1) else step_m
            k += 1
            start, end = feet[sw].copy(), feet[sw] + [adv, 0.0]
            u = (t[sel] - t0) / dur
            soles[sw][sel, 0] = start[0] + (end[0] - start[0]) * B.shift_profile(u)
            soles[sw][sel, 2] = lift_m * np.sin(np.pi * u) ** 2
            feet[sw] = end
        t0 += dur
    return t, soles["l"], soles["r"], support


# ------------------------------------------------------------------------------------------- ZMP


def test_cart_table_zmp_constant_acceleration() -> None:
    """A CoM accelerating at a constant 0.5 m/s^2 at height 0.45 m has its ZMP 0.45/9.81*0.5 m behind it."""
    t = np.arange(0.0, 1.0, 0.01)
    com = np.stack([0.25 * t**2, 0.1 + 0 * t, 0.45 + 0 * t], axis=1)
    zmp = B.cart_table_zmp(t, com)
    np.testing.assert_allclose(zmp[:, 0], com[:, 0] - 0.45 / G * 0.5, atol=1e-9)
    np.testing.assert_allclose(zmp[:, 1], 0.1, atol=1e-12)


def test_cart_table_zmp_with_vertical_acceleration() -> None:
    """With a vertical acceleration a_z the cart-table ZMP uses g + a_z in the denominator."""
    t = np.arange(0.0, 1.0, 0.01)
    com = np.stack([0.25 * t**2, 0 * t, 0.45 + 0.5 * t**2], axis=1)  # a_x = 0.5, a_z = 1.0
    zmp = B.cart_table_zmp(t, com)
    np.testing.assert_allclose(zmp[:, 0], com[:, 0] - com[:, 2] * 0.5 / (G + 1.0), atol=1e-9)


def test_multibody_zmp_of_one_mass_is_the_cart_table() -> None:
    """A single point mass has the cart-table ZMP; two masses moving oppositely cancel."""
    t = np.arange(0.0, 2.0, 0.005)
    com = np.stack([0.1 * np.sin(3 * t), 0.05 * np.cos(2 * t), 0.4 + 0.02 * np.sin(t)], axis=1)
    np.testing.assert_allclose(B.multibody_zmp(t, com[:, None, :], np.array([3.0])), B.cart_table_zmp(t, com),
                               atol=1e-12)
    a = np.stack([0.1 * np.sin(3 * t), 0 * t, 0.4 + 0 * t], axis=1)
    b = a * [-1.0, 1.0, 1.0]
    np.testing.assert_allclose(B.multibody_zmp(t, np.stack([a, b], axis=1), np.array([1.0, 1.0])), 0.0, atol=1e-12)


def test_robot_zmp_standing_still_is_the_com() -> None:
    """The multi-body ZMP of the robot standing still is the ground projection of its CoM."""
    m = load_robot("gorobot2")
    t = np.arange(0.0, 0.1, 0.005)
    q = np.tile(np.radians([0, 2, -20, 40, -20, -2] * 2), (t.size, 1))
    base = np.tile([0.1, 0.02, 0.45], (t.size, 1))
    zmp = B.robot_zmp(m, t, q, base)
    np.testing.assert_allclose(zmp, K.centre_of_mass(m, q, base)[:, :2], atol=1e-12)


# ------------------------------------------------------------------------------------ ZMP reference


def test_zmp_reference_follows_the_footsteps() -> None:
    """Single support: the stance sole centre; double support: a continuous shift; standing: the mid-point."""
    t, sl, sr, sup = _straight_walk()
    ref = B.zmp_reference(t, sl[:, :2], sr[:, :2], sup)
    left, right = sup == "left", sup == "right"
    np.testing.assert_allclose(ref[left], sl[left, :2], atol=1e-12)
    np.testing.assert_allclose(ref[right], sr[right, :2], atol=1e-12)
    np.testing.assert_allclose(ref[0], (sl[0, :2] + sr[0, :2]) / 2, atol=1e-12)
    np.testing.assert_allclose(ref[-1], (sl[-1, :2] + sr[-1, :2]) / 2, atol=1e-12)
    # standing still before the first shift (edge_shift_s = 1 s of the 2 s stand)
    assert np.abs(ref[t < 0.99] - ref[0]).max() < 1e-12
    # continuous: no jump larger than the fastest shift allows
    assert np.abs(np.diff(ref, axis=0)).max() < 0.01


@pytest.mark.parametrize("shape", ["quintic", "cosine", "linear"])
def test_shift_profiles(shape: str) -> None:
    """Every shift shape goes from 0 to 1, monotonically; quintic and cosine start and end at rest."""
    u = np.linspace(0.0, 1.0, 1001)
    w = B.shift_profile(u, shape)
    assert w[0] == 0.0 and w[-1] == pytest.approx(1.0) and np.all(np.diff(w) >= 0)
    if shape != "linear":
        assert np.diff(w)[0] < 1e-5 and np.diff(w)[-1] < 1e-5


# --------------------------------------------------------------------------------- preview control


def test_preview_tracks_a_straight_walk() -> None:
    """On a straight walk, preview control's cart-table ZMP stays within 3 mm of the reference and the CoM
    ends at rest over the final mid-point."""
    t, sl, sr, sup = _straight_walk()
    ref = B.zmp_reference(t, sl[:, :2], sr[:, :2], sup)
    res = B.preview_control(t, ref, 0.44)
    assert np.abs(res.zmp - ref).max() < 0.003
    np.testing.assert_allclose(res.zmp, res.com - 0.44 / G * res.com_acc, atol=1e-12)
    np.testing.assert_allclose(res.com[-1], ref[-1], atol=1e-3)
    assert np.abs(res.com_vel[-1]).max() < 1e-3
    np.testing.assert_allclose(res.com[0], ref[0], atol=1e-12)


def test_preview_corrects_a_varying_height() -> None:
    """With a CoM height that changes while walking, the height iterations bring the true ZMP back onto the
    reference (better than one run with the mean height)."""
    t, sl, sr, sup = _straight_walk()
    ref = B.zmp_reference(t, sl[:, :2], sr[:, :2], sup)
    z = 0.44 + 0.02 * np.sin(2 * np.pi * t / 2.0)
    once = B.preview_control(t, ref, z, B.BalanceConfig(height_iterations=0))
    fixed = B.preview_control(t, ref, z, B.BalanceConfig(height_iterations=3))
    e_once, e_fixed = np.abs(once.zmp - ref).max(axis=1), np.abs(fixed.zmp - ref).max(axis=1)
    assert e_fixed.max() < 0.003
    # (the largest error of both is the start-up, where the height hardly matters; compare the rest)
    assert np.percentile(e_fixed, 99) < 0.3 * np.percentile(e_once, 99)


def test_preview_gains_have_unit_static_gain() -> None:
    """At rest over a constant reference the control is zero: the preview gains sum to the position gain."""
    g = B.preview_gains(0.005, 0.44, B.BalanceConfig(preview_horizon_s=3.0))
    assert g.gd.sum() == pytest.approx(g.gx[0], rel=1e-4)
    assert abs(g.gd[-1]) < 1e-3 * np.abs(g.gd).max()  # the preview has decayed within the horizon


# --------------------------------------------------------------------------------- support polygon


def test_margin_of_a_square() -> None:
    """Unit square: inside = distance to the nearest edge, outside = minus the distance to the square."""
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert B.polygon_margin(np.array([0.5, 0.5]), sq) == pytest.approx(0.5)
    assert B.polygon_margin(np.array([0.9, 0.3]), sq) == pytest.approx(0.1)
    assert B.polygon_margin(np.array([1.5, 0.5]), sq) == pytest.approx(-0.5)
    assert B.polygon_margin(np.array([2.0, 2.0]), sq) == pytest.approx(-np.sqrt(2))  # nearest: a corner
    assert B.polygon_margin(np.array([1.0, 0.5]), sq) == pytest.approx(0.0, abs=1e-12)
    # vertex order and duplicated / interior points do not matter
    shuffled = np.array([[1, 1], [0, 0], [0.5, 0.5], [0, 1], [1, 0], [1, 1]], dtype=float)
    assert B.polygon_margin(np.array([0.9, 0.3]), shuffled) == pytest.approx(0.1)


def test_margin_matches_convex_hull_on_random_polygons() -> None:
    """On random point sets, inside margins equal scipy ConvexHull's half-plane distances."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        pts = rng.normal(size=(8, 2))
        hull = ConvexHull(pts)
        p = rng.normal(size=(20, 2)) * 0.7
        d = -(p @ hull.equations[:, :2].T + hull.equations[:, 2]).max(axis=1)
        got = B.support_margin(p, np.broadcast_to(pts, (20, 8, 2)))
        inside = d > 0
        np.testing.assert_allclose(got[inside], d[inside], atol=1e-12)
        # outside: minus the distance to the hull's boundary segments
        v = pts[hull.vertices]
        w = np.roll(v, -1, axis=0)
        e = w - v
        u = np.clip(np.einsum("pvi,vi->pv", p[:, None, :] - v, e) / (e**2).sum(axis=1), 0, 1)
        dist = np.linalg.norm(p[:, None, :] - v - u[..., None] * e, axis=2).min(axis=1)
        np.testing.assert_allclose(got[~inside], -dist[~inside], atol=1e-12)


def test_margin_of_degenerate_supports() -> None:
    """A single point or a segment has no area: the margin is minus the distance to it."""
    seg = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]])
    assert B.support_margin(np.array([[0.5, 0.2]]), seg)[0] == pytest.approx(-0.2)
    pt = np.array([[[1.0, 1.0], [5.0, 5.0]]])
    got = B.support_margin(np.array([[1.0, 2.0]]), pt, np.array([[True, False]]))
    assert got[0] == pytest.approx(-1.0)


def test_support_margin_of_two_feet() -> None:
    """Double support spans both feet; single support only the stance foot; no foot down gives -inf."""
    n = 3
    sl = np.tile([0.0, 0.0625, 0.0], (n, 1))
    sr = np.tile([0.0, -0.0625, 0.0], (n, 1))
    contact = {"l": np.array([True, True, False]), "r": np.array([True, False, False])}
    mid = np.zeros((n, 2))
    m = B.support_margins_of_soles(mid, {"l": sl, "r": sr}, contact, 0.16, 0.10)
    assert m[0] == pytest.approx(0.08)  # between the feet: 80 mm to the front / back edges
    assert m[1] == pytest.approx(-(0.0625 - 0.05))  # 12.5 mm outside the left foot
    assert m[2] == -np.inf


def test_foot_corners_rotate_with_the_sole() -> None:
    """A sole turned 90 deg about z has its long side along y."""
    c = B.foot_corners(np.zeros((1, 3)), K.rot_z(np.pi / 2)[None], 0.16, 0.10)[0]
    assert np.ptp(c[:, 0]) == pytest.approx(0.10) and np.ptp(c[:, 1]) == pytest.approx(0.16)


# -------------------------------------------------------------------------------- pelvis correction


@pytest.fixture(scope="module", params=["gorobot2", "minibot"])
def robot(request: pytest.FixtureRequest) -> RobotModel:
    return load_robot(request.param)


def test_pelvis_correction_converges(robot: RobotModel) -> None:
    """Pelvis += plan - CoM converges: the whole-body CoM ends within 1e-6 m of a planned CoM path."""
    n = 200
    s = np.linspace(0, 1, n)
    hip = robot.legs["l"].hip_m
    z = hip[2] * 0 + robot.legs["l"].leg_length_m * 0.92
    soles = {"l": np.tile([0.0, hip[1], 0.0], (n, 1)), "r": np.tile([0.05, -hip[1], 0.0], (n, 1))}
    plan = np.stack([0.02 * np.sin(2 * np.pi * s), 0.03 * np.sin(4 * np.pi * s)], axis=1)
    pelvis = np.zeros((n, 3))
    pelvis[:, 2] = z - hip[2]
    res = B.correct_pelvis(robot, plan, pelvis, soles)
    assert res.residual_m < 1e-6 and res.iterations <= 8
    np.testing.assert_allclose(res.com[:, :2], plan, atol=1e-6)
    np.testing.assert_allclose(res.pelvis_pos[:, 2], pelvis[:, 2])  # the height is kept
    # the soles are where they were asked to be
    so = K.sole_poses(robot, res.q, res.pelvis_pos)
    np.testing.assert_allclose(so["l"].pos, soles["l"], atol=1e-9)
    # a leaning pelvis too (the IK and the CoM use its orientation)
    rot = K.pelvis_rotation(0.05 * s, 0.03 * np.sin(2 * np.pi * s), 0.08 + 0 * s)
    res = B.correct_pelvis(robot, plan, pelvis, soles, pelvis_rot=rot)
    assert res.residual_m < 1e-6
    so = K.sole_poses(robot, res.q, res.pelvis_pos, rot)
    np.testing.assert_allclose(so["r"].pos, soles["r"], atol=1e-9)
    np.testing.assert_allclose(so["r"].rot, np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-9)


# ----------------------------------------------------------------------------------- the whole plan


@pytest.mark.parametrize(("name", "step_m", "width_m", "pelvis_z"),
                         [("gorobot2", 0.20, 0.125, 0.44), ("minibot", 0.12, 0.09, 0.42)])
def test_plan_balance_keeps_the_zmp_inside(name: str, step_m: float, width_m: float, pelvis_z: float) -> None:
    """A straight walk: the multi-body ZMP follows the reference within 5 mm and stays at least
    min_margin_m inside the support polygon; the whole-body CoM is where preview control planned it."""
    m = load_robot(name)
    t, sl, sr, sup = _straight_walk(step_m=step_m, width_m=width_m, n_steps=4)
    cfg = B.BalanceConfig()
    plan = B.plan_balance(m, t, {"l": sl, "r": sr}, sup, pelvis_z, cfg=cfg)
    assert np.abs(plan.zmp_multibody - plan.zmp_ref).max() < 0.005
    assert plan.margin_multibody.min() >= cfg.min_margin_m
    assert plan.margin.min() >= cfg.min_margin_m
    np.testing.assert_allclose(plan.com[:, :2], plan.com_plan[:, :2], atol=1e-5)
    so = K.sole_poses(m, plan.q, plan.pelvis_pos)
    np.testing.assert_allclose(so["l"].pos, sl, atol=1e-9)
    np.testing.assert_allclose(so["r"].pos, sr, atol=1e-9)


def test_dynamics_filter_improves_the_multibody_zmp() -> None:
    """The multi-body passes bring the multi-body ZMP closer to the reference than the cart-table plan."""
    m = load_robot("gorobot2")
    t, sl, sr, sup = _straight_walk(n_steps=4)
    err = []
    for passes in (0, 2):
        plan = B.plan_balance(m, t, {"l": sl, "r": sr}, sup, 0.44, cfg=B.BalanceConfig(multibody_passes=passes))
        err.append(np.percentile(np.abs(plan.zmp_multibody - plan.zmp_ref).max(axis=1), 99))
    assert err[1] < 0.5 * err[0]


# ------------------------------------------------------------------------------------------ config


def test_config_table_loads(config_path: Path) -> None:
    """[retarget.balance] of configs/pipeline.toml reads into BalanceConfig with Kajita's defaults."""
    cfg = load_section(config_path, "retarget.balance", B.BalanceConfig)
    assert cfg.preview_horizon_s == 1.6 and cfg.jerk_weight == 1e-6 and cfg.min_margin_m == 0.010


def test_config_rejects_unknown_keys(tmp_path: Path) -> None:
    """A misspelt key in [retarget.balance] is a ConfigError naming it."""
    p = tmp_path / "c.toml"
    p.write_text("[retarget.balance]\npreview_horizon = 1.6\n")
    with pytest.raises(ConfigError, match="retarget.balance.preview_horizon"):
        load_section(p, "retarget.balance", B.BalanceConfig)


def test_fast_closed_loop_equals_the_step_by_step_loop() -> None:
    """The FFT-convolution run of the preview loop equals the textbook step-by-step recursion."""
    rng = np.random.default_rng(7)
    dt = 0.005
    n = 600
    ref = np.cumsum(rng.normal(scale=0.002, size=(n, 2)), axis=0)
    g = B.preview_gains(dt, 0.44, B.BalanceConfig())
    x0 = np.array([[ref[0, 0], ref[0, 1]], [0.01, -0.02], [0.0, 0.0]])
    got = B._run_preview(g, ref, x0)
    padded = np.concatenate([ref, np.repeat(ref[-1:], g.gd.size, axis=0)])
    x = x0.copy()
    s = np.zeros(2)
    for k in range(n):
        np.testing.assert_allclose(got[k], x, atol=1e-9)
        s += g.c @ x - ref[k]
        u = -g.gi * s - g.gx @ x + g.gd @ padded[k + 1:k + 1 + g.gd.size]
        x = g.a @ x + np.outer(g.b, u)


def test_multibody_zmp_spin_momentum() -> None:
    """A body spinning up about y (L_y = I alpha t) shifts the ZMP by -I alpha / (m g); about x by +."""
    t = np.arange(0.0, 1.0, 0.01)
    pos = np.tile([0.1, 0.0, 0.4], (t.size, 1))[:, None, :]
    i_alpha = 0.5  # N m
    spin = np.stack([0 * t, i_alpha * t, 0 * t], axis=1)
    zmp = B.multibody_zmp(t, pos, np.array([2.0]), spin_momentum=spin)
    np.testing.assert_allclose(zmp[:, 0], 0.1 - i_alpha / (2.0 * G), atol=1e-12)
    zmp = B.multibody_zmp(t, pos, np.array([2.0]), spin_momentum=spin[:, [1, 0, 2]])
    np.testing.assert_allclose(zmp[:, 1], i_alpha / (2.0 * G), atol=1e-12)


def test_spin_momentum_of_a_turning_trunk() -> None:
    """The robot turning about z at a constant rate has spin momentum sum(I_zz) * rate about z."""
    m = load_robot("gorobot2")
    t = np.arange(0.0, 0.5, 0.005)
    rate = 0.4
    rot = K.rot_z(rate * t)
    spin = B.spin_momentum(m, t, np.zeros((t.size, 12)), np.zeros((t.size, 3)), rot)
    # about the vertical axis through each link's own CoM: the sum of the links' I_zz
    izz = sum(lk.inertia_kg_m2[2, 2] for lk in m.links)
    np.testing.assert_allclose(spin[:, 2], izz * rate, rtol=1e-4)
    np.testing.assert_allclose(spin[:, :2], 0.0, atol=1e-12)
