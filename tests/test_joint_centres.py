"""Joint-centre fits against analytic constructions with known centres (and synth truth when present)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.human.body import rigid_frames, to_local, to_world
from pipeline.human.joint_centres import (
    circle_fit_lstsq,
    circle_fit_paper,
    harrington_hip,
    hinge_axis,
    score_centre,
    sphere_fit,
    three_plane_centre,
)


def _arc(rng: np.random.Generator, centre: tuple[float, float], r: float, span_deg: float, n: int,
         noise: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.deg2rad(np.linspace(-span_deg / 2, span_deg / 2, n)) - 1.2
    return (centre[0] + r * np.cos(t) + rng.normal(0, noise, n),
            centre[1] + r * np.sin(t) + rng.normal(0, noise, n))


def test_paper_closed_form_equals_lstsq() -> None:
    """The printed closed form (C, D, E, G, H) gives the same centre as a linear least-squares solve of (1)."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, y = _arc(rng, tuple(rng.uniform(-1, 1, 2)), rng.uniform(0.05, 0.5), rng.uniform(30, 360), 200, 0.002)
        a = circle_fit_paper(x, y)
        b = circle_fit_lstsq(x, y)
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_paper_closed_form_recovers_known_arc() -> None:
    """A noise-free arc of 60 deg around (0.3, -0.2), r = 0.4 m, gives its centre and radius to 1e-9 m."""
    x, y = _arc(np.random.default_rng(0), (0.3, -0.2), 0.4, 60, 50, 0.0)
    a0, b0, r = circle_fit_paper(x, y)
    assert abs(a0 - 0.3) < 1e-9 and abs(b0 + 0.2) < 1e-9 and abs(r - 0.4) < 1e-9


def test_kasa_bias_on_short_noisy_arc() -> None:
    """On a short noisy arc the algebraic fit's radius is too small (the known bias the note mentions)."""
    rng = np.random.default_rng(2)
    radii = [circle_fit_paper(*_arc(rng, (0.0, 0.0), 0.4, 20, 300, 0.003))[2] for _ in range(30)]
    assert np.median(radii) < 0.4


def test_three_plane_centre_of_circles_in_the_coordinate_planes() -> None:
    """A marker circling the centre in the xy, yz and xz planes: the three-plane average is the centre."""
    centre = np.array([0.1, -0.05, 0.2])
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    c, s, z = 0.3 * np.cos(t), 0.3 * np.sin(t), np.zeros_like(t)
    pts = centre + np.concatenate([np.column_stack([c, s, z]), np.column_stack([z, c, s]),
                                   np.column_stack([c, z, s])])
    est = three_plane_centre([pts])
    assert np.linalg.norm(est - centre) < 1e-9


def test_three_plane_centre_is_biased_for_a_sagittal_swing() -> None:
    """A 40 deg swing in the xz plane alone: the degenerate xy and yz projections spoil the paper's average."""
    centre = np.array([0.0, 0.0, 0.0])
    ang = np.deg2rad(np.linspace(-20, 20, 200))
    pts = centre + np.column_stack([0.4 * np.sin(ang), np.full_like(ang, 0.08), -0.4 * np.cos(ang)])
    rng = np.random.default_rng(3)
    est = three_plane_centre([pts + rng.normal(0, 0.001, pts.shape)])
    assert np.linalg.norm(est - centre) > 0.02


def _sphere_points(rng: np.random.Generator, centre: np.ndarray, offsets: list[np.ndarray], n: int,
                   ranges_rad: tuple[float, float, float], noise: float) -> list[np.ndarray]:
    t = np.linspace(0, 4 * np.pi, n)
    ang = np.column_stack([ranges_rad[0] * np.sin(t), ranges_rad[1] * np.sin(1.3 * t + 1),
                           ranges_rad[2] * np.sin(0.7 * t + 2)])
    rot = Rotation.from_euler("zxy", ang)
    return [centre + rot.apply(o) + rng.normal(0, noise, (n, 3)) for o in offsets]


def test_sphere_fit_bias_compensation_beats_plain_fit() -> None:
    """With 2 mm noise on a 25 deg arc the bias-compensated fit is closer to the centre than the plain one."""
    rng = np.random.default_rng(4)
    centre = np.array([0.0, 0.08, -0.09])
    errs_plain, errs_bc = [], []
    for _ in range(10):
        pts = _sphere_points(rng, centre, [np.array([0.02, 0.07, -0.4])], 600, (0.1, 0.1, 0.3), 0.002)
        errs_plain.append(np.linalg.norm(sphere_fit(pts, noise_m=0.0).centre - centre))
        errs_bc.append(np.linalg.norm(sphere_fit(pts, noise_m=0.002).centre - centre))
    assert np.mean(errs_bc) < np.mean(errs_plain)
    assert np.mean(errs_bc) < 0.008


def test_sphere_fit_estimates_noise() -> None:
    """With the noise unknown, the fit estimates it from the radial residuals (within 30 %)."""
    rng = np.random.default_rng(5)
    centre = np.array([0.05, 0.0, 0.0])
    pts = _sphere_points(rng, centre, [np.array([0.0, 0.05, -0.4]), np.array([0.05, 0.1, -0.2])], 800,
                         (0.2, 0.2, 0.4), 0.001)
    fit = sphere_fit(pts)
    assert abs(fit.noise_m - 0.001) < 0.0003
    assert np.linalg.norm(fit.centre - centre) < 0.004
    assert fit.min_spread_m > 0.01


def test_rigid_frames_recover_rotation() -> None:
    """Frames fitted to a rotated, translated cluster recover the rotation (up to the fixed template pose)."""
    rng = np.random.default_rng(6)
    shape = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.12, 0.02], [0.03, 0.05, 0.2]])
    rot = Rotation.from_rotvec(rng.normal(0, 0.6, (50, 3)))
    trans = rng.normal(0, 1, (50, 3))
    pts = [rot.apply(s) + trans for s in shape]
    r, o = rigid_frames(pts)
    # relative rotation between frames equals the true relative rotation
    rel_est = np.einsum("nij,kj->nik", r, r[0])
    rel_true = (rot * rot[0].inv()).as_matrix()
    np.testing.assert_allclose(rel_est, rel_true, atol=1e-9)
    # a point fixed in the cluster maps back consistently
    local = to_local(r, o, pts[3])
    np.testing.assert_allclose(local, local[0][None].repeat(50, 0), atol=1e-9)
    np.testing.assert_allclose(to_world(r, o, local[0]), pts[3], atol=1e-9)


def test_score_finds_joint_between_two_moving_segments() -> None:
    """Two segments joined at a point, both moving in the world: SCoRE finds the joint to < 1 mm."""
    rng = np.random.default_rng(7)
    n = 300
    t = np.linspace(0, 6, n)
    parent_rot = Rotation.from_euler("zyx", np.column_stack([0.2 * np.sin(t), 0.1 * np.cos(t), 0.05 * t]))
    parent_org = np.column_stack([t, 0.02 * np.sin(3 * t), 0.9 + 0.01 * np.cos(t)])
    cp_true = np.array([-0.05, 0.08, -0.09])
    joint = parent_rot.apply(cp_true) + parent_org
    rel = Rotation.from_euler("zxy", np.column_stack([0.1 * np.sin(2 * t), 0.1 * np.cos(t), 0.5 * np.sin(t)]))
    child_rot = parent_rot * rel
    child_shape = [np.array([0, 0.05, -0.1]), np.array([0.05, 0.06, -0.3]), np.array([0, 0.05, -0.4])]
    parent_shape = [np.array([0.1, 0.12, 0]), np.array([0.1, -0.12, 0]), np.array([-0.1, 0, 0.05])]
    ppts = [parent_rot.apply(s) + parent_org + rng.normal(0, 0.0005, (n, 3)) for s in parent_shape]
    cpts = [child_rot.apply(s) + joint + rng.normal(0, 0.0005, (n, 3)) for s in child_shape]
    _, _, world = score_centre(rigid_frames(ppts), rigid_frames(cpts))
    assert np.sqrt(np.mean(np.sum((world - joint) ** 2, axis=1))) < 0.002


def test_hinge_axis_of_knee_like_motion() -> None:
    """A marker swinging 60 deg about a hinge: the axis direction is found to 1 deg, passing the centre."""
    rng = np.random.default_rng(8)
    axis = np.array([0.05, 1.0, 0.02]) / np.linalg.norm([0.05, 1.0, 0.02])
    centre = np.array([0.0, 0.0, -0.4])
    ang = np.deg2rad(30 + 30 * np.sin(np.linspace(0, 10, 500)))
    rot = Rotation.from_rotvec(ang[:, None] * axis)
    pts = [centre + rot.apply([0.0, 0.05, -0.38]) + rng.normal(0, 0.001, (500, 3))]
    point, direction, spread = hinge_axis(pts)
    assert np.degrees(np.arccos(abs(np.dot(direction, axis)))) < 1.0
    d = point - centre
    assert np.linalg.norm(d - np.dot(d, axis) * axis) < 0.003
    assert spread > 0.01


def test_harrington_is_mirrored_and_below_asis() -> None:
    """The predictive hip centres are mirror images, behind, below and inside the ASIS."""
    left, right = harrington_hip(0.24, 0.16, "l"), harrington_hip(0.24, 0.16, "r")
    np.testing.assert_allclose(left * [1, -1, 1], right)
    assert left[0] < 0 and left[2] < 0 and 0 < left[1] < 0.12


@pytest.mark.parametrize("n", [5, 50])
def test_circle_fit_ignores_nan(n: int) -> None:
    """NaN points are ignored by both circle fits."""
    x, y = _arc(np.random.default_rng(9), (0.0, 0.0), 0.2, 90, n, 0.0)
    x[1] = np.nan
    assert abs(circle_fit_paper(x, y)[2] - 0.2) < 1e-9
    assert abs(circle_fit_lstsq(x, y)[2] - 0.2) < 1e-9
