"""Smoothing and fitting of joint trajectories (PAPER.md 3.4).

Moving average (eq. 2), then one of three families per joint and per segment (a steady gait cycle, or a
phase segment of the composed sample), so that 8 terms are meaningful:

- sum of sines (eq. 3): ``f(t) = sum_i a_i sin(b_i t + c_i)``
- Gaussian (eq. 4): ``f(t) = sum_i a_i exp(-((t - b_i) / c_i)^2)``
- Fourier (eq. 5, with the ``i`` the printed text drops): ``f(t) = a0 + sum_i a_i cos(i w t) + b_i sin(i w t)``

The nonlinear fits (sines, Gaussian) use Levenberg-Marquardt with analytic Jacobians, batched over the
joints of a segment (one numpy solve per iteration for all of them), with initial guesses from an FFT of
the segment (sines) or from evenly spaced bumps (Gaussian); the Fourier fit is linear for a given base
frequency, which a bounded scalar search finds (variable projection). Time inside a fit is local to the segment (starts at 0)
so the phases ``c_i`` stay well conditioned. Quality figures: SSE, R^2 = 1 - SSE/SST, RMSE.

Fitting whole samples: :func:`fit_segments` fits every segment on a slightly extended window and
cross-fades neighbouring fits over the overlap with a C2 blend, so the stored trajectory stays continuous
in angle, velocity and acceleration at segment boundaries.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.optimize import minimize_scalar

FAMILIES = ("sines", "fourier", "gaussian")
MAX_NFEV = 100  # Levenberg-Marquardt iterations of the nonlinear fits (analytic Jacobians)


def moving_average(x: np.ndarray, /, *, half_width: int) -> np.ndarray:
    """Centred moving average of eq. (2) over 2n+1 samples along axis 0.

    Args:
        x: (N,) or (N, M) samples on a uniform grid.
        half_width: n of eq. (2) [samples]; 0 returns a copy.
    Ends use the nearest sample (the composed samples start and end at rest, so this adds no drift).
    """
    x = np.asarray(x, dtype=float)
    if half_width <= 0:
        return x.copy()
    return uniform_filter1d(x, size=2 * half_width + 1, axis=0, mode="nearest")


@dataclass(frozen=True)
class Fit:
    """One fitted function on one segment: family, parameters, quality and the local time origin."""

    family: str
    params: tuple[float, ...]
    t0_s: float
    sse: float
    r2: float
    rmse: float
    n_terms: int

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Evaluate at absolute times ``t`` [s]."""
        return evaluate(self.family, np.asarray(self.params), np.asarray(t, dtype=float) - self.t0_s)


def _sines(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    a, b, c = p[0::3], p[1::3], p[2::3]
    return np.sin(np.outer(x, b) + c) @ a


def _gauss(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    a, b, c = p[0::3], p[1::3], p[2::3]
    return np.exp(-(((x[:, None] - b) / c) ** 2)) @ a


def _fourier_basis(x: np.ndarray, w: float, n: int) -> np.ndarray:
    k = np.arange(1, n + 1)
    arg = np.outer(x, k) * w
    return np.hstack([np.ones((x.size, 1)), np.cos(arg), np.sin(arg)])


def _fourier(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    n = (p.size - 2) // 2
    w = p[-1]
    return _fourier_basis(x, w, n) @ p[:-1]


def evaluate(family: str, params: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Evaluate a family at local times ``x`` [s] (parameter layouts as the fit functions return them)."""
    if family == "sines":
        return _sines(params, x)
    if family == "gaussian":
        return _gauss(params, x)
    if family == "fourier":
        return _fourier(params, x)
    raise ValueError(f"unknown fit family {family!r}; expected one of {', '.join(FAMILIES)}")


def quality(y: np.ndarray, yhat: np.ndarray) -> tuple[float, float, float]:
    """(SSE, R^2, RMSE) of a fit; R^2 is 1 for a constant signal fitted exactly."""
    y = np.asarray(y, dtype=float)
    resid = y - np.asarray(yhat, dtype=float)
    sse = float(resid @ resid)
    sst = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - sse / sst if sst > 1e-300 else (1.0 if sse < 1e-24 else 0.0)
    return sse, r2, float(np.sqrt(sse / max(y.size, 1)))


def _fft_peaks(x: np.ndarray, y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Amplitude, angular frequency [rad/s] and phase of the ``n`` largest FFT bins of a segment.

    The sine form a sin(b x + c) with b = 0 cannot hold a mean, so the mean goes to a slow term
    (period 4 x segment length, phase pi/2: nearly constant over the segment).
    """
    span = x[-1] - x[0]
    dx = span / max(x.size - 1, 1)
    mean = float(y.mean())
    spec = np.fft.rfft(y - mean)
    freqs = np.fft.rfftfreq(y.size, dx) * 2 * np.pi
    order = np.argsort(-np.abs(spec[1:]))[: max(n - 1, 0)] + 1
    amps = [mean]
    ws = [np.pi / (2 * 4 * span) if span > 0 else 1.0]
    phases = [np.pi / 2]
    for k in order:
        amps.append(2 * np.abs(spec[k]) / y.size)
        ws.append(freqs[k])
        # rfft of A sin(w x + c) has angle c - pi/2 (x measured from the segment start)
        phases.append(np.angle(spec[k]) + np.pi / 2)
    while len(amps) < n:
        amps.append(0.0)
        ws.append(ws[-1] * 1.5 + 1.0)
        phases.append(0.0)
    return np.asarray(amps), np.asarray(ws), np.asarray(phases)


def _batched_lm(
    model: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    p0: np.ndarray,
    y: np.ndarray,
    *,
    n_iter: int,
    lam0: float = 1e-3,
) -> np.ndarray:
    """Levenberg-Marquardt over a batch of independent problems sharing the abscissa.

    Args:
        model: p (B, P) -> (f (B, N), jacobian (B, N, P)).
        p0: (B, P) start; y: (B, N) data.
    Returns: (B, P) parameters (each problem keeps its best point; steps that do not lower the SSE are
    refused and the damping raised, Marquardt's diagonal scaling).
    """
    p = np.array(p0, dtype=float)
    f, jac = model(p)
    r = f - y
    cost = (r * r).sum(axis=1)
    lam = np.full(p.shape[0], lam0)
    eye = np.eye(p.shape[1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(n_iter):
            jt = np.swapaxes(jac, 1, 2)
            a = jt @ jac
            g = np.einsum("bpn,bn->bp", jt, r)
            diag = np.einsum("bpp->bp", a) + 1e-12
            lhs = a + lam[:, None, None] * diag[:, :, None] * eye
            try:
                step = -np.linalg.solve(lhs, g[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = -np.einsum("bpq,bq->bp", np.linalg.pinv(lhs), g)
            p_new = p + step
            f_new, jac_new = model(p_new)
            r_new = f_new - y
            cost_new = (r_new * r_new).sum(axis=1)
            ok = np.isfinite(cost_new) & (cost_new < cost)
            p[ok], r[ok], jac[ok], cost[ok] = p_new[ok], r_new[ok], jac_new[ok], cost_new[ok]
            lam = np.where(ok, np.maximum(lam / 3.0, 1e-12), np.minimum(lam * 4.0, 1e12))
            if np.all(lam >= 1e12):
                break
    return p


def _sines_batch(x: np.ndarray, beta_p: np.ndarray, omega_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Sum of sines with bounded frequencies b = omega_max (1 - cos beta) / 2, for LM: (f, jacobian)."""
    a, beta, c = beta_p[:, 0::3], beta_p[:, 1::3], beta_p[:, 2::3]
    b = omega_max * (1 - np.cos(beta)) / 2
    arg = x[None, :, None] * b[:, None, :] + c[:, None, :]  # (B, N, n)
    sn, cs = np.sin(arg), np.cos(arg)
    f = np.einsum("bnk,bk->bn", sn, a)
    jac = np.empty(arg.shape[:2] + (beta_p.shape[1],))
    jac[:, :, 0::3] = sn
    jac[:, :, 1::3] = cs * (a * omega_max * np.sin(beta) / 2)[:, None, :] * x[None, :, None]
    jac[:, :, 2::3] = cs * a[:, None, :]
    return f, jac


def _gauss_batch(x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b, c = p[:, 0::3], p[:, 1::3], p[:, 2::3]
    u = (x[None, :, None] - b[:, None, :]) / c[:, None, :]
    e = np.exp(-(u**2))
    f = np.einsum("bnk,bk->bn", e, a)
    jac = np.empty(u.shape[:2] + (p.shape[1],))
    jac[:, :, 0::3] = e
    jac[:, :, 1::3] = a[:, None, :] * e * 2 * u / c[:, None, :]
    jac[:, :, 2::3] = a[:, None, :] * e * 2 * u**2 / c[:, None, :]
    return f, jac


def _max_omega(x: np.ndarray, max_omega: float | None) -> float:
    dx = (x[-1] - x[0]) / max(x.size - 1, 1)
    nyquist_half = np.pi / dx / 2 if dx > 0 else 1e3
    return float(nyquist_half if max_omega is None else min(max_omega, nyquist_half))


def fit_sines_batch(t: np.ndarray, ys: np.ndarray, /, *, n_terms: int = 8,
                    max_omega: float | None = None) -> list[Fit]:
    """Fit eq. (3) to every row of ``ys`` (B, N) on the common times ``t`` (N,) [s].

    Frequencies are free within [0, max_omega] [rad/s] (by the smooth map b = max (1 - cos beta) / 2, so
    Levenberg-Marquardt needs no bounds); the default bound is half the Nyquist frequency of ``t``, so a
    fit cannot oscillate between the samples it was fitted to. Two starts, the better kept: the FFT's
    largest bins, and the Fourier fit with n - 1 harmonics written as sines (so the sum of sines is never
    worse than that Fourier form).
    """
    t = np.asarray(t, dtype=float)
    ys = np.atleast_2d(np.asarray(ys, dtype=float))
    x = t - t[0]
    om = _max_omega(x, max_omega)
    span = max(float(x[-1]), 1e-9)

    def to_beta(a: np.ndarray, w: np.ndarray, c: np.ndarray) -> np.ndarray:
        w = np.clip(w, om * 1e-4, om * 0.999)
        return np.column_stack([a, np.arccos(1 - 2 * w / om), c]).ravel()

    p0 = [to_beta(*_fft_peaks(x, y, n_terms)) for y in ys]  # start 1: the FFT's largest bins
    k = max(n_terms - 1, 1)
    for y in ys:
        # start 2: the Fourier fit with n - 1 harmonics written as sines (a harmonic is one sine with a
        # phase; the mean goes to a slow term), so the sines can only improve on that Fourier form
        fo = fit_fourier(t, y, n_terms=k, max_omega=om)
        coef, w = np.asarray(fo.params[:-1]), fo.params[-1]
        ca, sa = coef[1:k + 1], coef[k + 1:]
        amp = np.concatenate([[coef[0]], np.hypot(ca, sa)])[:n_terms]
        ws = np.concatenate([[np.pi / (8 * span)], w * np.arange(1, k + 1)])[:n_terms]
        ph = np.concatenate([[np.pi / 2], np.arctan2(ca, sa)])[:n_terms]
        p0.append(to_beta(amp, ws, ph))
    b = ys.shape[0]
    y2 = np.concatenate([ys, ys])
    scale = np.maximum(np.abs(y2).max(axis=1, keepdims=True), 1e-9)

    def model(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, j = _sines_batch(x, q, om)
        return f / scale, j / scale[:, :, None]

    both = _batched_lm(model, np.stack(p0), y2 / scale, n_iter=MAX_NFEV)
    sse = (((model(both)[0] - y2 / scale) * scale) ** 2).sum(axis=1)
    p = np.where((sse[:b] <= sse[b:])[:, None], both[:b], both[b:])
    out = []
    for row, y in zip(p, ys, strict=True):
        a, beta, c = row[0::3], row[1::3], row[2::3]
        params = np.column_stack([a, om * (1 - np.cos(beta)) / 2, c]).ravel()
        sse, r2, rmse = quality(y, _sines(params, x))
        out.append(Fit("sines", tuple(map(float, params)), float(t[0]), sse, r2, rmse, n_terms))
    return out


def fit_gaussian_batch(t: np.ndarray, ys: np.ndarray, /, *, n_terms: int = 8) -> list[Fit]:
    """Fit eq. (4) to every row of ``ys`` (B, N): centres start evenly spaced, widths the spacing,
    amplitudes by a linear solve."""
    t = np.asarray(t, dtype=float)
    ys = np.atleast_2d(np.asarray(ys, dtype=float))
    x = t - t[0]
    span = max(x[-1], 1e-9)
    b0 = np.linspace(0.0, span, n_terms)
    c0 = np.full(n_terms, span / max(n_terms - 1, 1) * 1.2)
    basis = np.exp(-(((x[:, None] - b0) / c0) ** 2))
    a0, *_ = np.linalg.lstsq(basis, ys.T, rcond=None)  # (n, B)
    p0 = np.stack([np.column_stack([a0[:, i], b0, c0]).ravel() for i in range(ys.shape[0])])
    scale = np.maximum(np.abs(ys).max(axis=1, keepdims=True), 1e-9)

    def model(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, j = _gauss_batch(x, q)
        return f / scale, j / scale[:, :, None]

    p = _batched_lm(model, p0, ys / scale, n_iter=MAX_NFEV)
    out = []
    for row, y in zip(p, ys, strict=True):
        row = row.copy()
        row[2::3] = np.abs(row[2::3])  # only c^2 matters
        sse, r2, rmse = quality(y, _gauss(row, x))
        out.append(Fit("gaussian", tuple(map(float, row)), float(t[0]), sse, r2, rmse, n_terms))
    return out


def fit_sum_of_sines(t: np.ndarray, y: np.ndarray, /, *, n_terms: int = 8, max_omega: float | None = None) -> Fit:
    """Fit eq. (3) with ``n_terms`` terms to one signal (see :func:`fit_sines_batch`)."""
    return fit_sines_batch(t, np.asarray(y, dtype=float)[None, :], n_terms=n_terms, max_omega=max_omega)[0]


def fit_gaussian(t: np.ndarray, y: np.ndarray, /, *, n_terms: int = 8) -> Fit:
    """Fit eq. (4) with ``n_terms`` Gaussians to one signal (see :func:`fit_gaussian_batch`)."""
    return fit_gaussian_batch(t, np.asarray(y, dtype=float)[None, :], n_terms=n_terms)[0]


def fit_fourier(t: np.ndarray, y: np.ndarray, /, *, n_terms: int = 8, max_omega: float | None = None) -> Fit:
    """Fit eq. (5) with ``n_terms`` harmonics; ``w`` is free (variable projection: linear in the rest).

    The base angular frequency is searched around 2 pi / segment length (a gait cycle is one period),
    with every harmonic below ``max_omega`` [rad/s].
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    x = t - t[0]
    span = max(x[-1], 1e-9)
    om = _max_omega(x, max_omega)
    w0 = 2 * np.pi / span
    w_hi = max(min(w0 * 1.5, om / n_terms), w0 * 0.5 + 1e-9)
    w_lo = min(w0 * 0.5, w_hi * 0.99)

    def sse_of(w: float) -> float:
        basis = _fourier_basis(x, w, n_terms)
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        r = basis @ coef - y
        return float(r @ r)

    res = minimize_scalar(sse_of, bounds=(w_lo, w_hi), method="bounded", options={"xatol": 1e-6 * w0})
    start = min(w0, w_hi)
    w = float(res.x) if res.fun < sse_of(start) else start
    basis = _fourier_basis(x, w, n_terms)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    p = np.append(coef, w)
    sse, r2, rmse = quality(y, _fourier(p, x))
    return Fit("fourier", tuple(map(float, p)), float(t[0]), sse, r2, rmse, n_terms)


def fit_batch(family: str, t: np.ndarray, ys: np.ndarray, /, *, n_terms: int = 8,
              max_omega: float | None = None) -> list[Fit]:
    """Fit one family to every row of ``ys`` (B, N)."""
    if family == "sines":
        return fit_sines_batch(t, ys, n_terms=n_terms, max_omega=max_omega)
    if family == "gaussian":
        return fit_gaussian_batch(t, ys, n_terms=n_terms)
    if family == "fourier":
        return [fit_fourier(t, y, n_terms=n_terms, max_omega=max_omega) for y in np.atleast_2d(ys)]
    raise ValueError(f"unknown fit family {family!r}; expected one of {', '.join(FAMILIES)}")


FITTERS: dict[str, Callable[..., Fit]] = {
    "sines": fit_sum_of_sines,
    "fourier": fit_fourier,
    "gaussian": fit_gaussian,
}


def fit_family(family: str, t: np.ndarray, y: np.ndarray, /, *, n_terms: int = 8,
               max_omega: float | None = None) -> Fit:
    """Fit one family by name (``sines``, ``fourier``, ``gaussian``)."""
    if family not in FITTERS:
        raise ValueError(f"unknown fit family {family!r}; expected one of {', '.join(FAMILIES)}")
    if family == "gaussian":
        return fit_gaussian(t, y, n_terms=n_terms)
    return FITTERS[family](t, y, n_terms=n_terms, max_omega=max_omega)


def smootherstep(u: np.ndarray) -> np.ndarray:
    """C2 blend 0 -> 1 on u in [0, 1] (6u^5 - 15u^4 + 10u^3), clipped outside."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6 * u - 15) + 10)


@dataclass
class SegmentFits:
    """Fits of every joint over every segment, the blended trajectories and the quality table."""

    chosen: str
    trajectories: dict[str, np.ndarray]          # family -> (N, J) blended fitted trajectory
    table: dict[str, dict[str, dict[str, float]]]  # joint -> family -> {sse, r2, rmse}
    segments: list[tuple[float, float]] = field(default_factory=list)


def fit_segments(
    t: np.ndarray,
    q: np.ndarray,
    boundaries_s: Sequence[float],
    /,
    *,
    joints: Sequence[str],
    families: Sequence[str] = FAMILIES,
    chosen: str = "sines",
    n_terms: int = 8,
    fit_rate_hz: float = 100.0,
    blend_s: float = 0.2,
    max_frequency_hz: float | None = None,
) -> SegmentFits:
    """Fit every joint on every segment with each family; blend segments into whole trajectories.

    Args:
        t: (N,) uniform times [s]; q: (N, J) joint angles [rad] (already smoothed).
        boundaries_s: interior segment boundaries [s] (best in double support, where motion is slow).
        joints: J joint names (keys of the quality table).
        fit_rate_hz: the fit uses the samples decimated to about this rate; the fits are evaluated on
            the full grid. Frequencies are bounded below a quarter of this rate.
        blend_s: width of the cross-fade between neighbouring segment fits [s]; each segment is fitted
            on its span extended by half of it on each side.
        max_frequency_hz: bound on the frequencies of the sines and Fourier harmonics [Hz] (default:
            a quarter of ``fit_rate_hz``). Keeps small fast ripples out: a 0.1 mm ripple at 12 Hz moves the
            ZMP by centimetres.
    Returns: blended (N, J) trajectories per family and the per-joint table of SSE, R^2 and RMSE
        (summed SSE over segments; R^2 and RMSE over the whole trajectory).
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[0] != t.size or q.shape[1] != len(joints):
        raise ValueError(f"q must be (N, {len(joints)}) with N = {t.size}; found {q.shape}")
    if chosen not in families:
        raise ValueError(f"chosen family {chosen!r} is not among the fitted families {list(families)}")
    # segments need enough samples for 3 parameters per term, and room for the blends
    min_len = max(2.0 * blend_s, 3.5 * n_terms / fit_rate_hz)
    edges = [float(t[0])]
    for b in sorted(float(b) for b in boundaries_s if t[0] < b < t[-1]):
        if b - edges[-1] >= min_len and t[-1] - b >= min_len:
            edges.append(b)
    edges.append(float(t[-1]))
    segs = list(zip(edges[:-1], edges[1:], strict=True))
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    step = max(1, int(round(1.0 / (fit_rate_hz * dt))))
    max_omega = 2 * np.pi * (fit_rate_hz / 4 if max_frequency_hz is None else min(max_frequency_hz, fit_rate_hz / 4))
    half = blend_s / 2
    out = {fam: np.zeros_like(q) for fam in families}
    weight_sum = np.zeros(t.size)
    weights = []
    for k, (a, b) in enumerate(segs):
        # C2 partition of unity: rises over [a - half, a + half], falls over [b - half, b + half]
        w = np.ones(t.size)
        if k > 0:
            w *= smootherstep((t - (a - half)) / max(blend_s, 1e-12))
        if k < len(segs) - 1:
            w *= 1.0 - smootherstep((t - (b - half)) / max(blend_s, 1e-12))
        w[(t < a - half) | (t > b + half)] = 0.0
        weights.append(w)
        weight_sum += w
    for k, (a, b) in enumerate(segs):
        sel_full = (t >= a - half) & (t <= b + half)
        idx = np.flatnonzero(sel_full)
        fit_idx = idx[::step]
        if fit_idx[-1] != idx[-1]:
            fit_idx = np.append(fit_idx, idx[-1])
        w = weights[k][idx] / weight_sum[idx]
        for fam in families:
            fits = fit_batch(fam, t[fit_idx], q[fit_idx].T, n_terms=n_terms, max_omega=max_omega)
            for j, f in enumerate(fits):
                out[fam][idx, j] += w * f(t[idx])
    table: dict[str, dict[str, dict[str, float]]] = {}
    for j, name in enumerate(joints):
        table[name] = {}
        for fam in families:
            sse, r2, rmse = quality(q[:, j], out[fam][:, j])
            table[name][fam] = {"sse": sse, "r2": r2, "rmse": rmse}
    return SegmentFits(chosen=chosen, trajectories=out, table=table, segments=segs)
