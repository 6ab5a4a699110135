"""Balance by design: a ZMP reference from the footsteps, preview control of the CoM (Kajita 2003), the
support polygon and the ZMP's margin to it, and the pelvis correction that makes the whole-body CoM follow
the plan.

API (pure functions, arrays in and out; time is the first axis; SI units, floor at z = 0):
    BalanceConfig                         ``[retarget.balance]`` of configs/pipeline.toml (frozen)
    cart_table_zmp(t, com) -> (N, 2)       ZMP of a CoM trajectory (N, 3) [m], with its vertical acceleration
    multibody_zmp(t, link_com, masses, *, spin_momentum=None) -> (N, 2)   ZMP of bodies (N, L, 3) [m], (L,) [kg]
    spin_momentum(model, t, q, base_pos, base_rot=None) -> (N, 3)  links' angular momentum about their CoMs
    robot_zmp(model, t, q, base_pos, base_rot=None, *, rotational=True) -> (N, 2)  multi-body ZMP from the FK
    zmp_reference(t, sole_l_xy, sole_r_xy, support, *, shape="quintic", edge_shift_s=1.0) -> (N, 2)
                                          stance sole centre in single support, smooth shift in double
    shift_profile(u, shape) -> (N,)        0 -> 1 shift shapes (quintic, cosine, linear)
    preview_gains(dt, com_height_m, cfg) -> PreviewGains         LQ preview gains (DARE, scipy)
    preview_control(t, zmp_ref, com_height_m, cfg) -> PreviewResult
                                          CoM (N, 2) + velocity + acceleration + cart-table ZMP (N, 2)
    foot_corners(sole_pos, sole_rot, length_m, width_m) -> (N, 4, 2)
    polygon_margin(points, polygon) -> (N,)     signed distance [m] to a convex polygon, > 0 inside
    support_margin(point, corners, valid) -> (N,) signed distance to the convex hull of the corners in contact
    support_margins_of_soles(point, soles, contact, length_m, width_m) -> (N,)
    correct_pelvis(model, com_plan, pelvis_pos, soles, *, pelvis_rot=None, cfg) -> PelvisCorrection
                                          pelvis xy += planned CoM - whole-body CoM (IK of both legs), iterated
    plan_balance(model, t, soles, support, pelvis_z, *, pelvis_rot=None, pelvis_xy0=None, zmp_ref=None,
                 cfg) -> BalancePlan      all of it: reference -> preview -> pelvis correction ->
                                          multi-body ZMP (dynamics-filter passes) -> margins

The cart-table model (Kajita et al. 2003, "Biped walking pattern generation by using preview control of
zero-moment point"): with CoM height z_c, ``zmp = x - z_c / g * x_ddot``. Preview control discretises it
with the CoM jerk as input (x = [c, c_dot, c_ddot], period dt), augments it with the integrated ZMP error
(Katayama's form), solves the discrete Riccati equation (``scipy.linalg.solve_discrete_are``) for the
gains and previews the reference ``preview_horizon_s`` ahead; past the end it holds the last value (the
robot stands still). The gains use one CoM height; when the planned height varies (the squat), the
reference is corrected and the controller re-run ``height_iterations`` times so that the ZMP with the true
height, ``x - z(t) x_ddot / (g + z_ddot)``, follows the reference. The multi-body ZMP (every link's
mass, acceleration and inertia) is what the cart-table neglects; plan_balance re-plans with the reference
shifted by their difference (Kajita's "dynamics filter") so the multi-body ZMP follows the reference too.
Preview control needs the reference to start (and end) at rest for about the horizon: the robot standing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.fft
import scipy.linalg
import scipy.signal

from pipeline.config import param
from pipeline.robot import kinematics as kin
from pipeline.robot.model import SIDES, RobotModel

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class BalanceConfig:
    """Every tunable number of the balance step, ``[retarget.balance]``."""

    preview_horizon_s: float = param(1.6, unit="s", min=0.05, max=10.0,
                                     doc="how far ahead preview control looks at the ZMP reference")
    zmp_error_weight: float = param(1.0, min=1e-12, doc="Q_e: weight on the ZMP error (Kajita: 1)")
    state_weight: float = param(0.0, min=0.0, doc="Q_x: weight on the CoM state increments (Kajita: 0)")
    jerk_weight: float = param(1e-6, min=1e-15, doc="R: weight on the CoM jerk increment (Kajita: 1e-6)")
    height_iterations: int = param(3, min=0, max=20,
                                   doc="re-runs of preview control that correct for a varying CoM height")
    min_margin_m: float = param(0.010, unit="m", min=0.0, max=0.1,
                                doc="the ZMP must stay at least this far inside the support polygon")
    shift_shape: str = param("quintic", choices=("quintic", "cosine", "linear"),
                             doc="shape of the ZMP shift between the feet in double support")
    edge_shift_s: float = param(1.0, unit="s", min=0.05, max=10.0,
                                doc="the first and last ZMP shifts (standing <-> first/last stance) last at most this")
    com_iterations: int = param(8, min=0, max=100, doc="pelvis correction iterations (pelvis += plan - CoM)")
    com_tolerance_m: float = param(1e-6, unit="m", min=0.0, max=0.01,
                                   doc="the pelvis correction stops when |plan - CoM| is below this")
    multibody_passes: int = param(2, min=0, max=10,
                                  doc="dynamics-filter passes: re-plan with the reference shifted by the "
                                      "multi-body ZMP's error (Kajita 2003, section IV); 0 = cart-table only")
    gravity_mps2: float = param(GRAVITY_MPS2, unit="m/s^2", min=1.0, max=30.0, doc="gravity")


# --------------------------------------------------------------------------------------------- ZMP


def _dt(t: np.ndarray) -> float:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 3:
        raise ValueError(f"t must be (N,) with N >= 3 [s], found shape {t.shape}")
    d = np.diff(t)
    dt = float(np.median(d))
    if not dt > 0 or np.abs(d - dt).max() > 1e-6 * dt + 1e-12:
        raise ValueError("t must be a uniform, increasing time grid [s]")
    return dt


def cart_table_zmp(t: np.ndarray, com: np.ndarray, *, gravity_mps2: float = GRAVITY_MPS2) -> np.ndarray:
    """ZMP (N, 2) [m] of a CoM trajectory com (N, 3) [m] on the uniform grid t (N,) [s].

    ``zmp = c_xy - c_z * c_ddot_xy / (g + c_ddot_z)`` (the cart-table with its vertical acceleration);
    accelerations by second-order central differences (one-sided at the ends).
    """
    dt = _dt(t)
    com = np.asarray(com, dtype=float)
    acc = np.gradient(np.gradient(com, dt, axis=0, edge_order=2), dt, axis=0, edge_order=2)
    return com[:, :2] - com[:, 2:3] * acc[:, :2] / (gravity_mps2 + acc[:, 2:3])


def multibody_zmp(t: np.ndarray, link_com: np.ndarray, masses: np.ndarray, *,
                  spin_momentum: np.ndarray | None = None, gravity_mps2: float = GRAVITY_MPS2) -> np.ndarray:
    """ZMP (N, 2) [m] of a set of bodies: link CoMs (N, L, 3) [m], masses (L,) [kg].

    ``zmp_x = (sum m (x (z_ddot + g) - z x_ddot) - Ldot_y) / sum m (z_ddot + g)``,
    ``zmp_y = (sum m (y (z_ddot + g) - z y_ddot) + Ldot_x) / sum m (z_ddot + g)``, with L (N, 3) [kg m^2/s]
    the bodies' angular momentum about their own CoMs (``spin_momentum``; None = point masses).
    Derivatives by second-order central differences.
    """
    dt = _dt(t)
    p = np.asarray(link_com, dtype=float)
    m = np.asarray(masses, dtype=float)
    acc = np.gradient(np.gradient(p, dt, axis=0, edge_order=2), dt, axis=0, edge_order=2)
    fz = (acc[..., 2] + gravity_mps2) * m  # (N, L)
    num = (p[..., :2] * fz[..., None] - p[..., 2:3] * acc[..., :2] * m[:, None]).sum(axis=1)
    if spin_momentum is not None:
        ldot = np.gradient(np.asarray(spin_momentum, dtype=float), dt, axis=0, edge_order=2)
        num[:, 0] -= ldot[:, 1]
        num[:, 1] += ldot[:, 0]
    return num / fz.sum(axis=1)[:, None]


def spin_momentum(model: RobotModel, t: np.ndarray, q: np.ndarray, base_pos: np.ndarray,
                  base_rot: np.ndarray | None = None) -> np.ndarray:
    """Sum over links of the angular momentum about each link's own CoM, (N, 3) [kg m^2/s].

    ``L_i = R_i I_i R_i^T omega_i`` with omega_i from the finite-difference rotation rate
    (``omega^ = R_dot R^T``); the orbital part (m c x c_dot) is in multibody_zmp's point-mass terms.
    """
    dt = _dt(t)
    frames = kin.link_transforms(model, q, base_pos, base_rot)
    rot = frames[..., :3, :3]  # (N, L, 3, 3)
    rdot = np.gradient(rot, dt, axis=0, edge_order=2)

    def w(i: int, j: int) -> np.ndarray:  # (R_dot R^T)_ij, (N, L)
        return (rdot[..., i, :] * rot[..., j, :]).sum(axis=-1)

    omega = [0.5 * (w(2, 1) - w(1, 2)), 0.5 * (w(0, 2) - w(2, 0)), 0.5 * (w(1, 0) - w(0, 1))]
    inertia = np.stack([lk.inertia_kg_m2 for lk in model.links])  # (L, 3, 3), link axes
    # L = R I R^T omega, entry-wise over (N, L) (batched 3x3 products are slow in numpy)
    body = [sum(rot[..., i, j] * omega[i] for i in range(3)) for j in range(3)]
    ib = [sum(inertia[:, j, k] * body[k] for k in range(3)) for j in range(3)]
    spin = np.stack([sum(rot[..., i, j] * ib[j] for j in range(3)) for i in range(3)], axis=-1)  # (N, L, 3)
    return spin.sum(axis=1)


def robot_zmp(model: RobotModel, t: np.ndarray, q: np.ndarray, base_pos: np.ndarray,
              base_rot: np.ndarray | None = None, *, rotational: bool = True,
              gravity_mps2: float = GRAVITY_MPS2) -> np.ndarray:
    """Multi-body ZMP (N, 2) [m] of the robot: joint angles q (N, 12) [rad], base pose in the world.

    Every link's mass and acceleration, and (``rotational``) its inertia's spin momentum rate.
    """
    link_com = kin.link_coms(model, q, base_pos, base_rot)
    masses = np.array([lk.mass_kg for lk in model.links])
    spin = spin_momentum(model, t, q, base_pos, base_rot) if rotational else None
    return multibody_zmp(t, link_com, masses, spin_momentum=spin, gravity_mps2=gravity_mps2)


# ------------------------------------------------------------------------------------- ZMP reference


def shift_profile(u: np.ndarray, shape: str = "quintic") -> np.ndarray:
    """0 -> 1 over u in [0, 1]: quintic (zero velocity and acceleration at the ends), cosine, linear."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    if shape == "quintic":
        return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    if shape == "cosine":
        return 0.5 - 0.5 * np.cos(np.pi * u)
    if shape == "linear":
        return u
    raise ValueError(f"shape must be quintic, cosine or linear, found {shape!r}")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index runs where mask is True."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def zmp_reference(t: np.ndarray, sole_l_xy: np.ndarray, sole_r_xy: np.ndarray, support: np.ndarray, *,
                  shape: str = "quintic", edge_shift_s: float | None = 1.0) -> np.ndarray:
    """ZMP reference (N, 2) [m] from the footstep timeline.

    t (N,) [s]; sole_l_xy, sole_r_xy (N, 2) [m] sole centres; support (N,) of "double" / "left" / "right".
    Single support: the stance sole centre. Each double-support run shifts from the previous stance sole
    (or, before the first single support, the mid-point of the feet) to the next (after the last, the
    mid-point), with ``shape``; all double support: the mid-point. The first and the last shift take at
    most ``edge_shift_s`` [s] at the end (start) of their run: the ZMP rests at the mid-point before
    (after), so that preview control can start (end) with the CoM at rest; None: the whole run.
    """
    t = np.asarray(t, dtype=float)
    sl, sr = np.asarray(sole_l_xy, dtype=float)[:, :2], np.asarray(sole_r_xy, dtype=float)[:, :2]
    support = np.asarray(support).astype(str)
    bad = ~np.isin(support, ("double", "left", "right"))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"support[{i}] is {support[i]!r}; expected double, left or right")
    mid = (sl + sr) / 2.0
    ref = np.where((support == "left")[:, None], sl, np.where((support == "right")[:, None], sr, mid))
    n = t.size
    for a, b in _runs(support == "double"):
        start = ref[a - 1] if a > 0 else mid[a]
        end = ref[b] if b < n else mid[b - 1]
        t0 = t[a - 1] if a > 0 else t[a]
        t1 = t[b] if b < n else t[b - 1]
        if a == 0 and b == n:
            continue
        if edge_shift_s is not None and a == 0:
            t0 = max(t0, t1 - edge_shift_s)
        if edge_shift_s is not None and b == n:
            t1 = min(t1, t0 + edge_shift_s)
        w = shift_profile((t[a:b] - t0) / max(t1 - t0, 1e-12), shape)[:, None]
        ref[a:b] = start + (end - start) * w
    return ref


# ---------------------------------------------------------------------------------- preview control


class PreviewGains(NamedTuple):
    """Kajita's preview controller for one period and CoM height: u = -gi sum(e) - gx x + sum gd ref(k+j)."""

    a: np.ndarray  # (3, 3)
    b: np.ndarray  # (3,)
    c: np.ndarray  # (3,)
    gi: float
    gx: np.ndarray  # (3,)
    gd: np.ndarray  # (H,) preview gains for ref(k+1) .. ref(k+H)


def preview_gains(dt: float, com_height_m: float, cfg: BalanceConfig = BalanceConfig()) -> PreviewGains:
    """LQ preview gains of the cart-table model (period dt [s], CoM height [m]) from the discrete Riccati
    equation of the error-integral augmented system (Katayama et al. 1985, as used by Kajita 2003)."""
    a = np.array([[1.0, dt, dt**2 / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    b = np.array([dt**3 / 6.0, dt**2 / 2.0, dt])
    c = np.array([1.0, 0.0, -com_height_m / cfg.gravity_mps2])
    aa = np.zeros((4, 4))
    aa[0, 0] = 1.0
    aa[0, 1:] = c @ a
    aa[1:, 1:] = a
    bb = np.concatenate([[c @ b], b])[:, None]
    qq = np.diag([cfg.zmp_error_weight] + [cfg.state_weight] * 3)
    rr = np.array([[cfg.jerk_weight]])
    p = scipy.linalg.solve_discrete_are(aa, bb, qq, rr)
    inv = 1.0 / float(rr[0, 0] + (bb.T @ p @ bb)[0, 0])
    k = inv * (bb.T @ p @ aa)  # (1, 4)
    gi, gx = float(k[0, 0]), k[0, 1:].copy()
    ac = aa - bb @ k
    horizon = max(1, int(round(cfg.preview_horizon_s / dt)))
    gd = np.empty(horizon)
    x = -ac.T @ p @ np.array([1.0, 0.0, 0.0, 0.0])
    gd[0] = gi
    for j in range(1, horizon):
        gd[j] = -inv * float(bb[:, 0] @ x)
        x = ac.T @ x
    return PreviewGains(a, b, c, gi, gx, gd)


class PreviewResult(NamedTuple):
    """Preview control output on the grid t: CoM xy (N, 2) [m], velocity [m/s], acceleration [m/s^2], and
    the ZMP (N, 2) [m] those give with the true CoM height (cart-table with vertical acceleration)."""

    com: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray
    zmp: np.ndarray


def _closed_loop(g: PreviewGains) -> tuple[np.ndarray, np.ndarray]:
    """The preview-controlled cart-table as one LTI system xi(k+1) = M xi(k) + N w(k).

    xi = (c, c_dot, c_ddot, sum of ZMP errors up to k-1), w = (ref(k), f(k)) with f the preview term.
    """
    a, b, c, gi, gx = g.a, g.b, g.c, g.gi, g.gx
    m = np.zeros((4, 4))
    m[:3, :3] = a
    # u = -gi (s_prev + c.x - ref) - gx.x + f
    m[:3, :] += np.outer(b, [-(gi * c[0] + gx[0]), -gx[1], -(gi * c[2] + gx[2]), -gi])
    m[3, :] = [c[0], c[1], c[2], 1.0]
    nn = np.zeros((4, 2))
    nn[:3, 0] = b * gi
    nn[:3, 1] = b
    nn[3, 0] = -1.0
    return m, nn


def _run_preview(g: PreviewGains, ref: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Closed loop over the reference (N, D); returns the state (N, 3, D) (position, velocity, acceleration).

    The loop is linear and time-invariant and its slowest pole decays (|lambda| ~ 0.995 at 1 ms), so the
    response is the free response plus a convolution with the impulse response truncated where it has
    decayed below 1e-16: FFT convolutions instead of an N-step Python loop (same result to ~1e-13 m).
    """
    n, d = ref.shape
    h = g.gd.size
    padded = np.concatenate([ref, np.repeat(ref[-1:], h, axis=0)])
    # preview term f(k) = sum_j gd[j-1] ref(k+j), all k at once (a correlation along time)
    f = np.stack([scipy.signal.correlate(padded[1:, i], g.gd, mode="valid")[:n] for i in range(d)], axis=1)
    m, nn = _closed_loop(g)
    rho = float(np.abs(np.linalg.eigvals(m)).max())
    if not rho < 1.0:
        raise ValueError(f"preview control loop is unstable (spectral radius {rho}); check the weights")
    length = min(n, int(np.ceil(np.log(1e-16) / np.log(rho))) + 1)
    xi0 = np.zeros((4, d))
    xi0[:3] = x0
    # impulse responses M^k N and free response M^k xi0, k = 0 .. length-1, by doubling:
    # resp[2^j : 2^(j+1)] = M^(2^j) resp[0 : 2^j]
    resp = np.empty((length, 4, 2 + d))
    resp[0] = np.concatenate([nn, xi0], axis=1)
    filled, power = 1, m.copy()
    while filled < length:
        take = min(filled, length - filled)
        resp[filled:filled + take] = power @ resp[:take]
        filled += take
        power = power @ power
    states = np.zeros((n, 3, d))
    states[:length] += resp[:, :3, 2:]
    size = scipy.fft.next_fast_len(n + length - 1, real=True)
    hf = scipy.fft.rfft(resp[:, :3, :2], size, axis=0)  # (F, 3, 2)
    for i in range(d):
        wf = scipy.fft.rfft(np.stack([ref[:, i], f[:, i]], axis=1), size, axis=0)  # (F, 2)
        states[1:, :, i] += scipy.fft.irfft(np.einsum("frq,fq->fr", hf, wf), size, axis=0)[: n - 1]
    return states


def preview_control(t: np.ndarray, zmp_ref: np.ndarray, com_height_m: np.ndarray | float,
                    cfg: BalanceConfig = BalanceConfig(), *, com0: np.ndarray | None = None) -> PreviewResult:
    """CoM trajectory whose cart-table ZMP tracks zmp_ref (N, 2) [m] on the uniform grid t (N,) [s].

    com_height_m: scalar or (N,) CoM height above the floor [m] (the gains use its mean; a varying height is
    corrected by ``cfg.height_iterations`` re-runs). The CoM starts at rest at com0 (2,) (default: the
    first reference point).
    """
    dt = _dt(t)
    ref = np.asarray(zmp_ref, dtype=float)
    if ref.ndim != 2 or ref.shape[0] != t.size:
        raise ValueError(f"zmp_ref must be (N, 2) with N = {t.size}, found {ref.shape}")
    z = np.broadcast_to(np.asarray(com_height_m, dtype=float), t.shape)
    if not np.all(z > 0):
        raise ValueError("com_height_m must be > 0 m")
    g = preview_gains(dt, float(z.mean()), cfg)
    x0 = np.zeros((3, ref.shape[1]))
    x0[0] = ref[0] if com0 is None else np.asarray(com0, dtype=float)
    zdd = np.gradient(np.gradient(z, dt, edge_order=2), dt, edge_order=2)
    target = ref.copy()
    varying = float(np.ptp(z)) > 1e-9
    for it in range(cfg.height_iterations + 1):
        st = _run_preview(g, target, x0)
        zmp = st[:, 0] - z[:, None] * st[:, 2] / (cfg.gravity_mps2 + zdd[:, None])
        if not varying or it == cfg.height_iterations:
            break
        # the controller makes its model's ZMP, c - z_mean/g c_ddot, follow `target`; shift the target by
        # what the true height changes, so that the true ZMP follows ref (a contraction: |z - z_mean| << z)
        model_zmp = st[:, 0] + g.c[2] * st[:, 2]
        target = ref - (zmp - model_zmp)
    return PreviewResult(st[:, 0], st[:, 1], st[:, 2], zmp)


# ---------------------------------------------------------------------------------- support polygon


def foot_corners(sole_pos: np.ndarray, sole_rot: np.ndarray | None, length_m: float, width_m: float) -> np.ndarray:
    """(N, 4, 2) xy of a foot box's bottom corners, counter-clockwise, around sole centres (N, 3) [m]."""
    pos = np.atleast_2d(np.asarray(sole_pos, dtype=float))
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float) * [length_m / 2.0, width_m / 2.0]
    local3 = np.concatenate([local, np.zeros((4, 1))], axis=1)
    if sole_rot is None:
        world = local3[None] + pos[:, None, :]
    else:
        rot = np.broadcast_to(np.asarray(sole_rot, dtype=float), (pos.shape[0], 3, 3))
        world = np.einsum("nij,kj->nki", rot, local3) + pos[:, None, :]
    return world[..., :2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _support_margin_chunk(p: np.ndarray, c: np.ndarray, v: np.ndarray) -> np.ndarray:
    """support_margin for one chunk of frames: p (M, 2), c (M, K, 2), v (M, K)."""
    m, k = v.shape
    any_valid = v.any(axis=1)
    first = np.argmax(v, axis=1)
    c = np.where(v[..., None], c, c[np.arange(m), first][:, None, :])  # unused corners -> a used one
    ii, jj = np.triu_indices(k, 1)
    a, b = c[:, ii], c[:, jj]  # (M, E, 2): every unordered corner pair
    e = b - a
    length = np.hypot(e[..., 0], e[..., 1])
    eps = 1e-12 * max(1.0, float(np.abs(c).max(initial=0.0)))
    ok = length > eps
    safe = np.where(ok, length, 1.0)
    # side of every corner w.r.t. the line of each pair, as a distance [m]
    side = _cross(e[:, :, None, :], c[:, None, :, :] - a[:, :, None, :]) / safe[..., None]  # (M, E, K)
    left = (side >= -eps).all(axis=2) & ok  # every corner left of a -> b: a counter-clockwise hull edge
    right = (side <= eps).all(axis=2) & ok  # every corner right: the hull edge is b -> a
    edge = left | right
    sign = np.where(left, 1.0, -1.0)
    rel = p[:, None, :] - a
    line = sign * _cross(e, rel) / safe  # > 0 on the hull's inner side of each edge line
    inside_d = np.where(edge, line, np.inf).min(axis=1)
    u = np.clip(np.einsum("mei,mei->me", rel, e) / safe**2, 0.0, 1.0)
    seg = np.hypot(rel[..., 0] - u * e[..., 0], rel[..., 1] - u * e[..., 1])
    n_edges = edge.sum(axis=1)
    # with area (>= 3 hull edges): inside -> distance to the nearest edge line, outside -> minus the
    # distance to the boundary; without (one point, a segment): minus the distance to it
    to_boundary = np.where(edge, seg, np.inf).min(axis=1)
    to_points = np.hypot(*(c - p[:, None, :]).transpose(2, 0, 1)).min(axis=1)
    to_any_segment = np.where(ok, seg, np.inf).min(axis=1)
    degenerate = -np.minimum(to_points, to_any_segment)
    out = np.where(inside_d >= 0, inside_d, -to_boundary)
    out = np.where(n_edges >= 3, out, degenerate)
    return np.where(any_valid, out, -np.inf)


def support_margin(point: np.ndarray, corners: np.ndarray, valid: np.ndarray | None = None, *,
                   chunk: int = 4096) -> np.ndarray:
    """Signed distance (N,) [m] of points (N, 2) to the convex hull of corners (N, K, 2); > 0 inside.

    valid (N, K) bool marks the corners that count (the feet in contact); a frame without any gives -inf.
    Inside: the distance to the nearest hull edge; outside: minus the distance to the hull; no area
    (one point, a segment): minus the distance to it. The hull edges are found among all corner pairs (a
    pair is an edge when every corner lies on one side of it), so every frame may have its own polygon and
    the work is vectorised (in chunks of ``chunk`` frames to bound memory).
    """
    p = np.atleast_2d(np.asarray(point, dtype=float))
    c = np.asarray(corners, dtype=float)
    if c.ndim == 2:
        c = np.broadcast_to(c, (p.shape[0],) + c.shape)
    n, k = c.shape[:2]
    v = np.ones((n, k), dtype=bool) if valid is None else np.broadcast_to(np.asarray(valid, bool), (n, k))
    out = np.empty(n)
    for i in range(0, n, chunk):
        sl = slice(i, min(n, i + chunk))
        out[sl] = _support_margin_chunk(p[sl], c[sl], v[sl])
    return out


def polygon_margin(point: np.ndarray, polygon: np.ndarray) -> np.ndarray | float:
    """Signed distance [m] of point(s) (2,) or (N, 2) to a convex polygon (M, 2) (any vertex order)."""
    p = np.asarray(point, dtype=float)
    out = support_margin(np.atleast_2d(p), np.asarray(polygon, dtype=float))
    return float(out[0]) if p.ndim == 1 else out


def support_margins_of_soles(point: np.ndarray, soles: dict[str, kin.Pose] | dict[str, np.ndarray],
                             contact: dict[str, np.ndarray], length_m: float, width_m: float) -> np.ndarray:
    """Signed margin (N,) [m] of points (N, 2) to the support polygon of the feet in contact.

    soles: per side a Pose (pos (N, 3), rot (N, 3, 3)) or just positions (N, 3) (feet flat, facing +x);
    contact: per side (N,) bool.
    """
    corners, valid = [], []
    for s in SIDES:
        so = soles[s]
        pos, rot = (so.pos, so.rot) if isinstance(so, kin.Pose) else (np.asarray(so), None)
        corners.append(foot_corners(pos, rot, length_m, width_m))
        valid.append(np.repeat(np.asarray(contact[s], bool)[:, None], 4, axis=1))
    return support_margin(point, np.concatenate(corners, axis=1), np.concatenate(valid, axis=1))


# --------------------------------------------------------------------------------- pelvis correction


class PelvisCorrection(NamedTuple):
    """Pelvis positions (N, 3) [m], joint angles (N, 12) [rad], whole-body CoM (N, 3) [m], iterations
    done, and the final largest horizontal |planned - actual CoM| [m]."""

    pelvis_pos: np.ndarray
    q: np.ndarray
    com: np.ndarray
    iterations: int
    residual_m: float


def correct_pelvis(model: RobotModel, com_plan_xy: np.ndarray, pelvis_pos: np.ndarray,
                   soles: dict[str, kin.Pose] | dict[str, np.ndarray], *, pelvis_rot: np.ndarray | None = None,
                   cfg: BalanceConfig = BalanceConfig()) -> PelvisCorrection:
    """Move the pelvis horizontally until the whole-body CoM is at com_plan_xy (N, 2) [m].

    pelvis_pos (N, 3) [m] is the first guess (its z is kept); soles: world sole poses per side (Pose, or
    positions (N, 3) for flat feet facing +x); pelvis_rot (N, 3, 3) (default upright). Each iteration
    solves both legs' IK for the soles from the current pelvis, computes the CoM from the URDF masses and
    moves the pelvis by (plan - CoM): a contraction, since moving the pelvis with the feet fixed moves the
    CoM by the trunk's and part of the legs' share (about 0.8 of the move for GOROBOT-II).
    Raises UnreachableError if a pelvis position puts a sole out of reach.
    """
    plan = np.asarray(com_plan_xy, dtype=float)[:, :2]
    pelvis = np.array(pelvis_pos, dtype=float, copy=True)

    def sole_args(s: str) -> tuple[np.ndarray, np.ndarray | None]:
        so = soles[s]
        return (so.pos, so.rot) if isinstance(so, kin.Pose) else (np.asarray(so, dtype=float), None)

    (pl, rl), (pr, rr) = sole_args("l"), sole_args("r")
    it = 0
    while True:
        q = kin.legs_ik(model, pl, pr, rl, rr, pelvis_pos=pelvis, pelvis_rot=pelvis_rot)
        com = kin.centre_of_mass(model, q, pelvis, pelvis_rot)
        err = plan - com[:, :2]
        residual = float(np.abs(err).max()) if err.size else 0.0
        if residual <= cfg.com_tolerance_m or it >= cfg.com_iterations:
            return PelvisCorrection(pelvis, q, com, it, residual)
        pelvis[:, :2] += err
        it += 1


# --------------------------------------------------------------------------------------- all of it


class BalancePlan(NamedTuple):
    """What plan_balance gives: the ZMP reference (N, 2), the planned CoM (N, 3) (xy by preview control, z
    the whole-body CoM's), the pelvis (N, 3), joint angles (N, 12), the whole-body CoM (N, 3), its
    cart-table ZMP (N, 2), the multi-body ZMP (N, 2), and their margins (N,) to the support polygon [m]."""

    zmp_ref: np.ndarray
    com_plan: np.ndarray
    pelvis_pos: np.ndarray
    q: np.ndarray
    com: np.ndarray
    zmp: np.ndarray
    zmp_multibody: np.ndarray
    margin: np.ndarray
    margin_multibody: np.ndarray
    iterations: int
    residual_m: float


def plan_balance(model: RobotModel, t: np.ndarray, soles: dict[str, kin.Pose] | dict[str, np.ndarray],
                 support: np.ndarray, pelvis_z: np.ndarray | float, *, pelvis_rot: np.ndarray | None = None,
                 pelvis_xy0: np.ndarray | None = None, zmp_ref: np.ndarray | None = None,
                 cfg: BalanceConfig = BalanceConfig()) -> BalancePlan:
    """The balance step: the pelvis horizontal trajectory that puts the ZMP on its reference.

    t (N,) [s] uniform; soles: world sole poses (Pose per side, or (N, 3) positions for flat feet);
    support (N,) "double" / "left" / "right"; pelvis_z scalar or (N,) [m]; pelvis_rot (N, 3, 3) optional;
    pelvis_xy0 (N, 2) first guess of the pelvis (default: the ZMP reference); zmp_ref (N, 2) to use
    instead of :func:`zmp_reference` (it should start and end at rest).

    Steps: ZMP reference -> whole-body CoM height of the first guess -> preview control (cart-table with
    that height) -> pelvis correction (the whole-body CoM follows the preview CoM) -> the multi-body ZMP
    of the result; then ``cfg.multibody_passes`` times: shift the preview target by the model error
    (multi-body minus cart-table ZMP of the same motion) and re-plan (Kajita's dynamics filter: the
    swinging legs' own dynamics get compensated). Each pass also uses the CoM height of the latest
    posture. The margins are reported, not enforced: compare them with ``cfg.min_margin_m``.
    """
    t = np.asarray(t, dtype=float)
    n = t.size
    pos = {s: (soles[s].pos if isinstance(soles[s], kin.Pose) else np.asarray(soles[s], dtype=float)) for s in SIDES}
    rot = {s: (soles[s].rot if isinstance(soles[s], kin.Pose) else None) for s in SIDES}
    support = np.asarray(support).astype(str)
    if zmp_ref is None:
        ref = zmp_reference(t, pos["l"], pos["r"], support, shape=cfg.shift_shape, edge_shift_s=cfg.edge_shift_s)
    else:
        ref = np.asarray(zmp_ref, dtype=float)
    pelvis = np.zeros((n, 3))
    pelvis[:, 2] = np.broadcast_to(np.asarray(pelvis_z, dtype=float), (n,))
    pelvis[:, :2] = ref if pelvis_xy0 is None else np.asarray(pelvis_xy0, dtype=float)
    q0 = kin.legs_ik(model, pos["l"], pos["r"], rot["l"], rot["r"], pelvis_pos=pelvis, pelvis_rot=pelvis_rot)
    com = kin.centre_of_mass(model, q0, pelvis, pelvis_rot)
    target = ref.copy()
    for k in range(cfg.multibody_passes + 1):
        pre = preview_control(t, target, com[:, 2], cfg, com0=ref[0])
        corr = correct_pelvis(model, pre.com, pelvis, soles, pelvis_rot=pelvis_rot, cfg=cfg)
        pelvis, com = corr.pelvis_pos, corr.com
        zmp_mb = robot_zmp(model, t, corr.q, pelvis, pelvis_rot, gravity_mps2=cfg.gravity_mps2)
        if k < cfg.multibody_passes:
            # compensate the model error only (multi-body minus cart-table ZMP of the same motion), not the
            # preview's own tracking error: that one it cannot remove (e.g. at a start from rest)
            target = ref - (zmp_mb - cart_table_zmp(t, com, gravity_mps2=cfg.gravity_mps2))
    com_plan = np.concatenate([pre.com, com[:, 2:3]], axis=1)
    contact = {"l": np.isin(support, ("double", "left")), "r": np.isin(support, ("double", "right"))}
    zmp = cart_table_zmp(t, com, gravity_mps2=cfg.gravity_mps2)
    margin = support_margins_of_soles(zmp, soles, contact, model.foot_length_m, model.foot_width_m)
    margin_mb = support_margins_of_soles(zmp_mb, soles, contact, model.foot_length_m, model.foot_width_m)
    return BalancePlan(ref, com_plan, pelvis, corr.q, com, zmp, zmp_mb, margin, margin_mb, corr.iterations,
                       corr.residual_m)
