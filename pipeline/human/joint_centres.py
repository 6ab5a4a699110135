"""Joint centres from marker tracks (PAPER.md 2.1): the paper's circle fit and better methods beside it.

Every fit works on marker positions expressed in the *parent* segment's technical frame (a thigh marker
in the pelvis frame, a shank marker in the thigh frame): only there does a marker circle the joint centre;
in the world frame the joint moves forward while walking (PAPER.md note to 2.1).

Fits (pure functions over ``(N, 3)`` arrays [m]):
- :func:`circle_fit_paper` the closed form (C, D, E, G, H) of eq. (1) exactly as printed, and
  :func:`circle_fit_lstsq` the same algebraic (Kasa) fit as a direct linear least-squares solve;
- :func:`three_plane_centre` the paper's centre: circle fits on the xy, yz and xz projections, averaged;
- :func:`sphere_fit` a sphere fit of one or more markers around one centre, bias-compensated for marker
  noise (Halvorsen 2003);
- :func:`score_centre` SCoRE (Ehrig et al. 2006): the point fixed in both segments' frames;
- :func:`hinge_axis` a hinge's axis in the parent frame (plane + circle of the child markers);
- :func:`harrington_hip` the predictive hip centre from pelvis geometry (Harrington et al. 2007).

:func:`locate_joint_centres` applies the configured method per joint and records which one produced each
centre (a fit falls back to the predictive/marker method when the range of motion is too small).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.config import param
from pipeline.human.body import (
    Array,
    frame_from_y,
    pelvis_points,
    pelvis_marker_frame,
    rigid_frames,
    to_local,
    to_world,
    unit,
)

HIP_METHODS = ("sphere", "score", "circle3", "predictive")
KNEE_METHODS = ("markers", "axis", "circle3", "sphere")
ANKLE_METHODS = ("markers", "axis", "circle3", "sphere")

# markers riding on each segment (canonical names, per side)
SEGMENT_MARKERS = {
    "thigh": ("hip", "thigh", "knee_lat", "knee_med"),
    "shank": ("shank", "ankle_lat", "ankle_med"),
    "foot": ("heel", "toe", "meta5"),
}


@dataclass(frozen=True)
class JointCentreConfig:
    """How each joint centre is found (``[kinematics.centres]``)."""

    hip_method: str = param("sphere", choices=HIP_METHODS,
                            doc="sphere (bias-compensated), score, circle3 (the paper's), predictive (Harrington)")
    knee_method: str = param("markers", choices=KNEE_METHODS,
                             doc="markers (medial/lateral mid-point or lateral marker + offset), axis, circle3, sphere")
    ankle_method: str = param("markers", choices=ANKLE_METHODS, doc="as knee_method")
    ankle_axis: str = param("knee", choices=("knee", "functional"),
                            doc="the ankle's lateral axis for the lateral-marker offset: the knee's flexion axis, "
                                "or the ankle's own plane fit (poor: the ankle turns about two axes)")
    knee_offset_m: float = param(0.06, unit="m", min=0.0, max=0.2,
                                 doc="lateral knee marker to knee centre along the knee axis (half knee width + "
                                     "marker base) for a person of offset_height_m")
    ankle_offset_m: float = param(0.045, unit="m", min=0.0, max=0.2,
                                  doc="lateral ankle marker to ankle centre along the ankle axis, same person")
    offset_height_m: float = param(1.75, unit="m", min=0.5, max=2.5,
                                   doc="body height the offsets are given for")
    scale_offsets: bool = param(True, doc="scale the offsets by the person's height (estimated from the "
                                          "hip centre to lateral knee marker distance, thigh = 0.245 H)")
    sphere_noise_m: float = param(0.0, unit="m", min=0.0, max=0.02,
                                  doc="marker noise for the sphere fit's bias compensation; 0 = estimate from residuals")
    min_spread_m: float = param(0.005, unit="m", min=0.0, max=0.5,
                                doc="a fit needs the markers to spread at least this much (RMS) in its weakest direction")
    min_hinge_spread_m: float = param(0.0015, unit="m", min=0.0, max=0.5,
                                      doc="the functional (hinge) axis needs the child markers' arcs to bulge this "
                                          "much (RMS, the arc's narrow direction)")
    max_fit_error_m: float = param(0.03, unit="m", min=0.001, max=0.5,
                                   doc="a fit whose centre is further than this from the fallback (predictive hip, "
                                       "marker-based knee and ankle) is rejected")


# --------------------------------------------------------------------------------------------------
# circle fits: eq. (1)


def circle_fit_paper(x: Array, y: Array) -> tuple[float, float, float]:
    """Centre (A0, B0) and radius R of points ``(x, y)`` by the paper's closed form of eq. (1).

    C = n sum x^2 - (sum x)^2, D = n sum xy - sum x sum y, E = n (sum x^3 + sum x y^2) - sum (x^2 + y^2)
    sum x, G = n sum y^2 - (sum y)^2, H = n (sum y^3 + sum x^2 y) - sum (x^2 + y^2) sum y;
    A0 = -(H D - E G) / (C G - D^2) / 2, B0 = -(H C - E D) / (D^2 - C G) / 2.
    Coordinates are centred first (the fit is translation-equivariant; centring only avoids the
    cancellation of large sums), then shifted back. NaN points are ignored.
    """
    ok = np.isfinite(x) & np.isfinite(y)
    x0, y0 = float(np.mean(x[ok])), float(np.mean(y[ok]))
    xs, ys = x[ok] - x0, y[ok] - y0
    n = xs.size
    sx, sy = xs.sum(), ys.sum()
    s2 = (xs**2 + ys**2).sum()
    c = n * (xs**2).sum() - sx**2
    d = n * (xs * ys).sum() - sx * sy
    e = n * ((xs**3).sum() + (xs * ys**2).sum()) - s2 * sx
    g = n * (ys**2).sum() - sy**2
    h = n * ((ys**3).sum() + (xs**2 * ys).sum()) - s2 * sy
    with np.errstate(invalid="ignore", divide="ignore"):
        a0 = -(h * d - e * g) / (c * g - d**2) / 2
        b0 = -(h * c - e * d) / (d**2 - c * g) / 2
    r = float(np.sqrt(np.mean((xs - a0) ** 2 + (ys - b0) ** 2)))
    return float(a0 + x0), float(b0 + y0), r


def circle_fit_lstsq(x: Array, y: Array) -> tuple[float, float, float]:
    """The same algebraic fit as a direct linear least-squares solve: x^2 + y^2 = 2 A x + 2 B y + c."""
    ok = np.isfinite(x) & np.isfinite(y)
    xs, ys = x[ok], y[ok]
    a = np.column_stack([2 * xs, 2 * ys, np.ones_like(xs)])
    sol, *_ = np.linalg.lstsq(a, xs**2 + ys**2, rcond=None)
    a0, b0, c = sol
    return float(a0), float(b0), float(np.sqrt(c + a0**2 + b0**2))


def three_plane_centre(points: Sequence[Array]) -> Array:
    """The paper's joint centre: circle fits of each marker's xy, yz and xz projections, averaged.

    Each coordinate is estimated by the two planes that contain it; the estimates of all markers are
    averaged. ``points``: marker trajectories ``(N, 3)`` [m] in the parent segment's frame. Returns ``(3,)``.
    """
    est = []
    for p in points:
        ok = np.isfinite(p).all(axis=1)
        if ok.sum() < 3:
            continue
        q = p[ok]
        axy = circle_fit_paper(q[:, 0], q[:, 1])
        ayz = circle_fit_paper(q[:, 1], q[:, 2])
        axz = circle_fit_paper(q[:, 0], q[:, 2])
        est.append([(axy[0] + axz[0]) / 2, (axy[1] + ayz[0]) / 2, (ayz[1] + axz[1]) / 2])
    if not est:
        return np.full(3, np.nan)
    return np.mean(np.asarray(est), axis=0)


# --------------------------------------------------------------------------------------------------
# sphere fit, SCoRE, hinge axis


@dataclass(frozen=True)
class SphereFit:
    """Result of :func:`sphere_fit`: centre ``(3,)`` [m], radii per marker [m], RMS radial residual [m],
    the markers' RMS spread in the fit's weakest direction [m] and the noise used for compensation [m]."""

    centre: Array
    radii: tuple[float, ...]
    rms_m: float
    min_spread_m: float
    noise_m: float


def sphere_fit(points: Sequence[Array], *, noise_m: float | None = None, iterations: int = 3) -> SphereFit:
    """Least-squares centre of markers moving on spheres around one point, bias-compensated.

    The linear (algebraic) sphere fit is biased by marker noise (the covariance of noisy positions is the
    true one plus sigma^2 I); Halvorsen's bias-compensated least squares removes it:
    ``c = (C - s^2 I)^-1 (b - s^2 mean(p))`` with ``C`` the positions' covariance and ``b`` the mean of
    ``(p - mean p) |p|^2 / 2``. With ``noise_m`` None, sigma is estimated from the radial residuals of the
    previous iterate. Several markers share the centre, each with its own radius.

    Args:
        points: marker trajectories ``(N, 3)`` [m] in the parent segment's frame.
        noise_m: marker noise sigma [m] (per coordinate), or None to estimate it.
    """
    clouds = [p[np.isfinite(p).all(axis=1)] for p in points]
    clouds = [q for q in clouds if len(q) >= 4]
    if not clouds:
        nan3 = np.full(3, np.nan)
        return SphereFit(nan3, (), float("nan"), 0.0, float("nan"))
    cov = np.zeros((3, 3))
    rhs = np.zeros(3)
    msum = np.zeros(3)
    ntot = 0
    for q in clouds:
        m = q.mean(axis=0)
        dq = q - m
        cov += dq.T @ dq
        rhs += 0.5 * dq.T @ (q**2).sum(axis=1)
        msum += len(q) * m
        ntot += len(q)
    evals = np.linalg.eigvalsh(cov / ntot)
    spread = float(np.sqrt(max(evals[0], 0.0)))
    sigma2 = 0.0 if noise_m is None else noise_m**2
    centre = np.linalg.solve(cov - ntot * sigma2 * np.eye(3), rhs - sigma2 * msum)
    for _ in range(iterations if noise_m is None else 0):
        res = np.concatenate([np.linalg.norm(q - centre, axis=1) - np.linalg.norm(q - centre, axis=1).mean()
                              for q in clouds])
        # never compensate more than half the weakest direction's variance: keeps the system well posed
        sigma2 = min(float(np.mean(res**2)), 0.5 * float(evals[0]))
        centre = np.linalg.solve(cov - ntot * sigma2 * np.eye(3), rhs - sigma2 * msum)
    dists = [np.linalg.norm(q - centre, axis=1) for q in clouds]
    radii = tuple(float(d.mean()) for d in dists)
    rms = float(np.sqrt(np.mean(np.concatenate([(d - d.mean()) ** 2 for d in dists]))))
    return SphereFit(centre, radii, rms, spread, float(np.sqrt(sigma2)))


def score_centre(parent: tuple[Array, Array], child: tuple[Array, Array]) -> tuple[Array, Array, Array]:
    """SCoRE: the point whose coordinates are constant in both segments' frames.

    Solves ``R_p c_p + o_p = R_c c_c + o_c`` for all frames in least squares.

    Args:
        parent, child: ``(R (N, 3, 3), o (N, 3))`` technical frames [m].
    Returns:
        ``(c_parent (3,), c_child (3,), world (N, 3))``: the centre in each frame and its world trajectory
        (the mean of the two frames' versions).
    """
    rp, op = parent
    rc, oc = child
    ok = np.isfinite(rp).all(axis=(1, 2)) & np.isfinite(rc).all(axis=(1, 2))
    a = np.concatenate([rp[ok], -rc[ok]], axis=2).reshape(-1, 6)
    b = (oc[ok] - op[ok]).reshape(-1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cp, cc = sol[:3], sol[3:]
    world = 0.5 * (to_world(rp, op, cp) + to_world(rc, oc, cc))
    return cp, cc, world


def fit_plane(q: Array) -> tuple[Array, Array, float]:
    """Plane through points ``(M, 3)``: (centroid, unit normal, RMS spread in-plane weakest direction)."""
    m = q.mean(axis=0)
    _, s, vt = np.linalg.svd(q - m, full_matrices=False)
    return m, vt[2], float(s[1] / np.sqrt(len(q)))


def hinge_axis(points: Sequence[Array]) -> tuple[Array, Array, float]:
    """A hinge's axis from child markers expressed in the parent frame: each circles the axis in a plane.

    Per marker: plane by SVD, circle centre by the algebraic fit in that plane. The axis direction is the
    mean plane normal (signs aligned); the axis passes through the mean circle centre.

    Returns:
        ``(point (3,), direction (3,) unit, spread_m)``: a point on the axis, the axis, and the smallest
        in-plane RMS spread of the markers (small = too little motion to trust the fit).
    """
    normals, centres, spreads = [], [], []
    for p in points:
        q = p[np.isfinite(p).all(axis=1)]
        if len(q) < 4:
            continue
        m, nrm, spread = fit_plane(q)
        e1 = unit(np.cross(nrm, [1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.cross(nrm, [0.0, 1.0, 0.0]))
        e2 = np.cross(nrm, e1)
        u, v = (q - m) @ e1, (q - m) @ e2
        a0, b0, _ = circle_fit_lstsq(u, v)
        if normals and np.dot(nrm, normals[0]) < 0:
            nrm = -nrm
        normals.append(nrm)
        centres.append(m + a0 * e1 + b0 * e2)
        spreads.append(spread)
    if not normals:
        return np.full(3, np.nan), np.full(3, np.nan), 0.0
    return np.mean(centres, axis=0), unit(np.mean(normals, axis=0)), float(min(spreads))


# --------------------------------------------------------------------------------------------------
# predictive


def harrington_hip(pelvis_width_m: float, pelvis_depth_m: float, side: str) -> Array:
    """Hip centre in the pelvis marker frame (origin mid-ASIS, x forward, y left, z up) [m].

    Harrington et al. 2007 (J Biomech 40:595), in mm with PW the ASIS distance and PD the mid-ASIS to
    mid-PSIS depth: posterior 0.24 PD + 9.9, inferior 0.30 PW + 10.9, lateral 0.33 PW + 7.3.
    """
    lat = 0.33 * pelvis_width_m + 0.0073
    return np.array([
        -(0.24 * pelvis_depth_m + 0.0099),
        lat if side == "l" else -lat,
        -(0.30 * pelvis_width_m + 0.0109),
    ])


# --------------------------------------------------------------------------------------------------
# the stage's use of the fits


@dataclass
class JointCentres:
    """Joint-centre trajectories ``(N, 3)`` [m] by name (``hip_l`` ... ``ankle_r``), how each was found,
    and the pelvis technical frame they were fitted in."""

    centres: dict[str, Array]
    methods: dict[str, str]
    pelvis: tuple[Array, Array]
    quality: dict[str, dict[str, float]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    # knee_l ... ankle_r -> (N, 3) the joint's lateral axis in the world, pointing to the person's left
    axes: dict[str, Array] = field(default_factory=dict)


def canonical_segments(names: Sequence[str]) -> dict[str, list[str]]:
    """Segment (``thigh_l`` ...) -> the canonical marker names on it that are present."""
    out: dict[str, list[str]] = {}
    for seg, roles in SEGMENT_MARKERS.items():
        for side in "lr":
            out[f"{seg}_{side}"] = [f"{r}_{side}" for r in roles if f"{r}_{side}" in names]
    return out


def _side_markers(markers: Mapping[str, Array], segment: str, side: str,
                  segments: Mapping[str, Sequence[str]] | None = None) -> dict[str, Array]:
    """Trajectories of the markers on one segment of one side, by marker name: the canonical ones, then
    the marker set's others (cluster markers)."""
    names = [f"{role}_{side}" for role in SEGMENT_MARKERS[segment]]
    if segments is not None:
        names += [m for m in segments.get(f"{segment}_{side}", ()) if m not in names]
    return {m: markers[m] for m in names if m in markers}


def _two_point_frames(top: Array, bottom: Array, left: Array) -> tuple[Array, Array]:
    """A segment frame from its two ends and a left direction, when it has too few markers for a rigid fit:
    z along the segment, y the left direction made orthogonal to it."""
    return frame_from_y(left, top - bottom), top


def _still_frames(n: int, standing: Array | None) -> Array:
    if standing is not None and np.any(standing):
        return np.asarray(standing, bool)
    return np.ones(n, bool)


def _hip(markers: Mapping[str, Array], side: str, cfg: JointCentreConfig,
         pelvis: tuple[Array, Array], jc: JointCentres,
         segments: Mapping[str, Sequence[str]] | None = None) -> None:
    rp, op = pelvis
    pts = pelvis_points_local(markers, pelvis)
    width = float(np.linalg.norm(pts["asis_l"] - pts["asis_r"]))
    depth = float(np.linalg.norm(0.5 * (pts["asis_l"] + pts["asis_r"]) - pts["posterior"]))
    predicted = harrington_hip(width, depth, side)
    thigh = _side_markers(markers, "thigh", side, segments)
    local = [to_local(rp, op, p) for p in thigh.values()]
    method = cfg.hip_method
    name = f"hip_{side}"
    centre_local = predicted
    quality: dict[str, float] = {}
    if method in ("sphere", "circle3", "score") and not local:
        jc.warnings.append(f"{name}: no thigh markers; hip centre predicted from the pelvis markers")
        method = "predictive"
    if method == "sphere":
        fit = sphere_fit(local, noise_m=cfg.sphere_noise_m or None)
        quality = {"rms_m": fit.rms_m, "min_spread_m": fit.min_spread_m, "noise_m": fit.noise_m}
        centre_local = fit.centre
        if fit.min_spread_m < cfg.min_spread_m:
            method, centre_local = f"predictive (sphere fit: range of motion too small, "\
                f"{fit.min_spread_m * 1000:.1f} mm)", predicted
    elif method == "circle3":
        centre_local = three_plane_centre(local)
    elif method == "score":
        thigh_pts = list(thigh.values())
        if len(thigh_pts) < 3:
            jc.warnings.append(f"{name}: SCoRE needs 3 thigh markers, found {len(thigh_pts)}; using the sphere fit")
            fit = sphere_fit(local, noise_m=cfg.sphere_noise_m or None)
            method, centre_local = "sphere", fit.centre
        else:
            cp, _, _ = score_centre(pelvis, rigid_frames(thigh_pts))
            centre_local = cp
    if method in ("sphere", "circle3", "score"):
        dev = float(np.linalg.norm(centre_local - predicted))
        quality["deviation_from_predictive_m"] = dev
        if not np.isfinite(dev) or dev > cfg.max_fit_error_m:
            jc.warnings.append(f"{name}: {method} fit is {dev * 1000:.0f} mm from the predictive centre; "
                               "using the predictive centre")
            method, centre_local = f"predictive ({method} fit rejected)", predicted
    jc.centres[name] = to_world(rp, op, centre_local)
    jc.methods[name] = method
    jc.quality[name] = quality


def pelvis_points_local(markers: Mapping[str, Array], pelvis: tuple[Array, Array]) -> dict[str, Array]:
    """Median position of each pelvis point (ASIS pair, posterior) in the pelvis frame ``(3,)`` [m]."""
    rp, op = pelvis
    return {k: np.nanmedian(to_local(rp, op, v), axis=0) for k, v in pelvis_points(markers).items()}


def _lateral_axis_local(parent: tuple[Array, Array], pelvis: tuple[Array, Array], still: Array) -> Array:
    """The pelvis's left direction during the still frames, in the parent segment's frame ``(3,)``."""
    rp, _ = parent
    y_world = pelvis[0][:, :, 1]
    loc = np.einsum("nji,nj->ni", rp, y_world)
    return unit(np.nanmedian(loc[still], axis=0))


def _distal(markers: Mapping[str, Array], joint: str, side: str, method: str, offset_m: float,
            parent: tuple[Array, Array], child_pts: Sequence[Array], lateral: str, medial: str,
            pelvis: tuple[Array, Array], still: Array, cfg: JointCentreConfig, jc: JointCentres,
            fallback_axis: tuple[Array, str] | None = None, functional: bool = True) -> None:
    """Knee or ankle centre: ``markers`` (mid-point, or lateral marker + offset), ``axis``, ``circle3``, ``sphere``."""
    name = f"{joint}_{side}"
    rp, op = parent
    quality: dict[str, float] = {}
    lat = markers.get(f"{lateral}_{side}")
    med = markers.get(f"{medial}_{side}")
    # the joint's lateral axis in the parent frame, pointing to the person's left (+y): the functional
    # (hinge) axis of the child's markers when they move enough, else the pelvis's left axis at standing
    left_local = _lateral_axis_local(parent, pelvis, still)
    axis_source = "standing lateral axis"
    if fallback_axis is not None:
        # another joint's axis (world, per frame) carried into this parent frame
        loc = np.einsum("nji,nj->ni", rp, fallback_axis[0])
        if np.isfinite(loc).any():
            left_local, axis_source = unit(np.nanmedian(loc, axis=0)), fallback_axis[1]
    local = [to_local(rp, op, p) for p in child_pts]
    if local:
        _, fdir, fspread = hinge_axis(local)
        quality["hinge_spread_m"] = fspread
        if functional and np.isfinite(fdir).all() and fspread >= cfg.min_hinge_spread_m:
            fdir = fdir if np.dot(fdir, left_local) >= 0 else -fdir
            if np.degrees(np.arccos(np.clip(np.dot(fdir, left_local), -1, 1))) < 30.0:
                left_local, axis_source = fdir, "functional axis"
    outward = 1.0 if side == "l" else -1.0  # lateral is +y for the left leg, -y for the right
    marker_centre: Array | None = None
    marker_method = ""
    axis_world = np.einsum("nij,j->ni", rp, left_local)
    if lat is not None and med is not None:
        axis_world = unit((lat - med) * outward)
        marker_centre = 0.5 * (lat + med)
        marker_method = "markers (medial/lateral mid-point)"
    elif lat is not None:
        marker_centre = lat - outward * offset_m * axis_world
        marker_method = f"markers (lateral marker + {offset_m * 1000:.0f} mm along the {axis_source})"
    elif med is not None:
        marker_centre = med + outward * offset_m * axis_world
        marker_method = f"markers (medial marker + {offset_m * 1000:.0f} mm along the {axis_source})"
    centre: Array | None = None
    used = method
    if method == "markers":
        centre, used = marker_centre, marker_method
    elif method == "axis" and local:
        point, direction, spread = hinge_axis(local)
        quality["min_spread_m"] = spread
        if np.dot(direction, left_local) < 0:
            direction = -direction
        ref = lat if lat is not None else med
        if spread >= cfg.min_spread_m and ref is not None and np.isfinite(point).all():
            ref_local = np.nanmedian(to_local(rp, op, ref), axis=0)
            along = float(np.dot(ref_local - point, direction))
            if med is not None and lat is not None:
                med_local = np.nanmedian(to_local(rp, op, med), axis=0)
                along = 0.5 * (along + float(np.dot(med_local - point, direction)))
            elif lat is not None:
                along -= outward * offset_m
            else:
                along += outward * offset_m
            centre = to_world(rp, op, point + along * direction)
            axis_world = np.einsum("nij,j->ni", rp, direction)
            used = "axis"
        else:
            used = "axis (too little motion)"
    elif method in ("circle3", "sphere") and local:
        if method == "circle3":
            c_local = three_plane_centre(local)
        else:
            fit = sphere_fit(local, noise_m=cfg.sphere_noise_m or None)
            c_local = fit.centre
            quality.update(rms_m=fit.rms_m, min_spread_m=fit.min_spread_m)
        centre = to_world(rp, op, c_local)
    if centre is not None and marker_centre is not None and method != "markers":
        dev = float(np.nanmedian(np.linalg.norm(centre - marker_centre, axis=1)))
        quality["deviation_from_markers_m"] = dev
        if not np.isfinite(dev) or dev > cfg.max_fit_error_m:
            jc.warnings.append(f"{name}: {method} fit is {dev * 1000:.0f} mm from the marker-based centre; using that")
            centre, used = marker_centre, f"{marker_method} ({method} fit rejected)"
    if centre is None:
        if marker_centre is None:
            raise KeyError(f"{lateral}_{side}")
        jc.warnings.append(f"{name}: {method} not possible ({used}); using {marker_method}")
        centre, used = marker_centre, f"{marker_method} (fallback)"
    jc.centres[name] = centre
    jc.methods[name] = used
    jc.quality[name] = quality
    jc.axes[name] = axis_world


def locate_joint_centres(
    markers: Mapping[str, Array],
    cfg: JointCentreConfig,
    *,
    standing: Array | None = None,
    segments: Mapping[str, Sequence[str]] | None = None,
) -> JointCentres:
    """Hip, knee and ankle centres per side from marker trajectories.

    Args:
        markers: canonical marker name -> ``(N, 3)`` [m] world frame.
        cfg: the method per joint and its parameters.
        standing: ``(N,)`` bool, frames of the standing calibration (the lateral axes of knee and ankle
            are taken from the pelvis there); None = all frames.
        segments: segment (``thigh_l`` ...) -> marker names on it (from the marker set): cluster markers
            beyond the canonical ones join the fits.
    Raises:
        KeyError: naming a marker the configured methods cannot do without.
    """
    n = len(next(iter(markers.values())))
    pelvis = pelvis_marker_frame(markers)
    jc = JointCentres({}, {}, pelvis)
    still = _still_frames(n, standing)
    for side in "lr":
        _hip(markers, side, cfg, pelvis, jc, segments)
    scale = 1.0
    if cfg.scale_offsets:
        thighs = [np.nanmedian(np.linalg.norm(jc.centres[f"hip_{s}"] - markers[f"knee_lat_{s}"], axis=1))
                  for s in "lr" if f"knee_lat_{s}" in markers]
        if thighs:
            # Winter: thigh = (0.530 - 0.285) H; the marker's lateral offset lengthens it by < 1 %
            height = float(np.mean(thighs)) / (0.530 - 0.285)
            scale = height / cfg.offset_height_m
            jc.quality["offsets"] = {"height_estimate_m": height, "scale": scale}
    for side in "lr":
        hip = jc.centres[f"hip_{side}"]
        thigh_markers = _side_markers(markers, "thigh", side, segments)
        thigh_pts = [hip] + list(thigh_markers.values())
        if len(thigh_pts) >= 3:
            thigh = rigid_frames(thigh_pts)
        else:
            knee_m = markers.get(f"knee_lat_{side}", markers.get(f"knee_med_{side}"))
            if knee_m is None:
                raise KeyError(f"knee_lat_{side}")
            thigh = _two_point_frames(hip, knee_m, pelvis[0][:, :, 1])
            jc.warnings.append(f"thigh_{side}: one thigh marker: its frame leans on the pelvis's left axis")
        shank_markers = list(_side_markers(markers, "shank", side, segments).values())
        _distal(markers, "knee", side, cfg.knee_method, cfg.knee_offset_m * scale, thigh, shank_markers,
                "knee_lat", "knee_med", pelvis, still, cfg, jc)
        knee = jc.centres[f"knee_{side}"]
        shank_pts = [knee] + shank_markers
        if len(shank_pts) >= 3:
            shank = rigid_frames(shank_pts)
        else:
            ankle_m = markers.get(f"ankle_lat_{side}", markers.get(f"ankle_med_{side}"))
            if ankle_m is None:
                raise KeyError(f"ankle_lat_{side}")
            # two points only: the knee's axis (on both thigh and shank) gives the third direction
            shank = _two_point_frames(knee, ankle_m, jc.axes[f"knee_{side}"])
        foot_markers = list(_side_markers(markers, "foot", side, segments).values())
        _distal(markers, "ankle", side, cfg.ankle_method, cfg.ankle_offset_m * scale, shank, foot_markers,
                "ankle_lat", "ankle_med", pelvis, still, cfg, jc,
                fallback_axis=(jc.axes[f"knee_{side}"], "knee axis"),
                functional=cfg.ankle_axis == "functional")
    return jc
