"""Matplotlib figures of the reports (the paper's Figs. 5, 6, 7, 15, 16 and the library's coverage).

Each function takes frames/arrays and returns a :class:`matplotlib.figure.Figure` (Agg, never shown):
no files, no global pyplot state. :func:`save_png` writes one atomically.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.io.artifacts import atomic_path

SIDE_COLOURS = {"l": "tab:blue", "r": "tab:red"}
FILL_COLOURS = {1: "gold", 2: "darkorange", 3: "magenta"}
FILL_NAMES = {1: "linear", 2: "pchip", 3: "rigid"}
ROLES = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")


def new_figure(width_in: float, height_in: float) -> Figure:
    """A figure not registered with pyplot (so nothing leaks between calls)."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    return fig


def save_png(fig: Figure, target: str | Path, *, dpi: int = 110) -> None:
    """Write ``fig`` as PNG atomically (temp file beside the target, then rename); no software tag."""
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata={"Software": None})
    Path(target).chmod(0o644)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a boolean array."""
    m = np.r_[False, np.asarray(mask, dtype=bool), False]
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2], d[1::2], strict=True))


def _decimate(n: int, time_s: np.ndarray, max_rate_hz: float) -> np.ndarray:
    if n < 2:
        return np.arange(n)
    dt = float(np.nanmedian(np.diff(time_s)))
    k = max(1, int(np.ceil((1.0 / dt) / max_rate_hz))) if dt > 0 else 1
    return np.arange(0, n, k)


def marker_tracks(raw: pd.DataFrame | None, tracks: pd.DataFrame, marker: str, *, width_in: float = 10.0,
                  max_rate_hz: float = 100.0) -> Figure:
    """Fig. 5: one marker's raw track (gaps visible) against the cleaned one, x/y/z [mm] over time [s].

    Filled stretches are shaded by fill method (``<marker>_fill``).
    """
    fig = new_figure(width_in, width_in * 0.55)
    axes = fig.subplots(3, 1, sharex=True)
    t = tracks["time_s"].to_numpy(dtype=float)
    idx = _decimate(len(t), t, max_rate_hz)
    fill = tracks[f"{marker}_fill"].to_numpy() if f"{marker}_fill" in tracks else np.zeros(len(t), dtype=int)
    for ax, a in zip(axes, "xyz", strict=True):
        col = f"{marker}_{a}"
        if raw is not None and col in raw:
            rt = raw["time_s"].to_numpy(dtype=float)
            ri = _decimate(len(rt), rt, max_rate_hz)
            ax.plot(rt[ri], raw[col].to_numpy(dtype=float)[ri] * 1000, ".", ms=2.5, color="0.45", label="raw")
        ax.plot(t[idx], tracks[col].to_numpy(dtype=float)[idx] * 1000, "-", lw=1.1, color="tab:blue",
                label="cleaned")
        for code, colour in FILL_COLOURS.items():
            for i0, i1 in _runs(fill == code):
                ax.axvspan(t[i0], t[min(i1, len(t) - 1)], color=colour, alpha=0.3, lw=0)
        for i0, i1 in _runs(fill == -1):
            ax.axvspan(t[i0], t[min(i1, len(t) - 1)], color="black", alpha=0.15, lw=0, hatch="//")
        ax.set_ylabel(f"{a} [mm]")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    from matplotlib.patches import Patch

    used = sorted({int(c) for c in np.unique(fill)} & set(FILL_COLOURS))
    handles += [Patch(color=FILL_COLOURS[c], alpha=0.3) for c in used]
    labels += [f"filled: {FILL_NAMES[c]}" for c in used]
    if (fill == -1).any():
        handles.append(Patch(facecolor="none", hatch="//", edgecolor="0.4"))
        labels.append("left NaN")
    axes[0].legend(handles, labels, loc="upper left", fontsize=8, ncols=min(len(labels), 5))
    axes[0].set_title(f"{marker}: raw vs cleaned track (paper Fig. 5)")
    axes[-1].set_xlabel("time [s]")
    return fig


def _sagittal_sticks(ax: Any, chains: Sequence[np.ndarray], colours: Sequence[str], n_figures: int,
                     time_s: np.ndarray, title: str) -> None:
    """Draw ``n_figures`` evenly spaced stick figures (x-z) of chains (N, K, 3)."""
    n = len(time_s)
    if n == 0:
        return
    picks = np.unique(np.linspace(0, n - 1, n_figures).round().astype(int))
    for i in picks:
        for ch, c in zip(chains, colours, strict=True):
            ax.plot(ch[i, :, 0], ch[i, :, 2], "-o", color=c, ms=2.5, lw=1.2, alpha=0.85)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x forward [m]")
    ax.set_ylabel("z up [m]")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)


def human_chains(kin: pd.DataFrame) -> list[np.ndarray]:
    """(N, 4, 3) hip-knee-ankle-sole chain per side [m] from kinematics columns."""
    out = []
    for s in ("l", "r"):
        names = [f"hip_centre_{s}", f"knee_centre_{s}", f"ankle_centre_{s}", f"sole_{s}"]
        names = [n for n in names if f"{n}_x" in kin]
        out.append(np.stack([kin[[f"{n}_{a}" for a in "xyz"]].to_numpy(dtype=float) for n in names], axis=1))
    return out


def stick_figures(kin: pd.DataFrame, robot_chains: Sequence[np.ndarray] | None, *, robot_time_s: np.ndarray | None,
                  human_period_s: float | None, robot_period_s: float | None, n_figures: int = 12,
                  scaled_chains: Sequence[np.ndarray] | None = None, width_in: float = 10.0,
                  human_window_s: tuple[float, float] | None = None,
                  robot_steady_start_s: float | None = None) -> Figure:
    """Fig. 6: sagittal stick figures of the person (before scaling) and the robot sample (after).

    Each panel shows one gait cycle: the person's ``human_window_s`` (else the first period) and the
    robot's first steady period (``phase == "steady"`` when the sample has phases).
    """
    panels = 1 + (scaled_chains is not None) + (robot_chains is not None)
    fig = new_figure(width_in, width_in * 0.42)
    axes = np.atleast_1d(fig.subplots(1, panels))
    t = kin["time_s"].to_numpy(dtype=float)
    if human_window_s is not None:
        sel = (t >= human_window_s[0]) & (t <= human_window_s[1])
    else:
        sel = (t - t[0] <= human_period_s) if human_period_s else np.ones(len(t), dtype=bool)
    chains = [c[sel] for c in human_chains(kin)]
    cols = [SIDE_COLOURS["l"], SIDE_COLOURS["r"]]
    _sagittal_sticks(axes[0], chains, cols, n_figures, t[sel], "person, before scaling")
    k = 1
    if scaled_chains is not None:
        _sagittal_sticks(axes[k], [c[sel] for c in scaled_chains], cols, n_figures, t[sel], "person, scaled (k_ij)")
        k += 1
    if robot_chains is not None and robot_time_s is not None:
        rt = robot_time_s
        t0 = rt[0] if robot_steady_start_s is None else robot_steady_start_s
        rsel = ((rt >= t0) & (rt - t0 <= robot_period_s)) if robot_period_s else np.ones(len(rt), dtype=bool)
        _sagittal_sticks(axes[k], [c[rsel] for c in robot_chains], cols, n_figures, rt[rsel],
                         "robot sample (after scaling)")
    fig.suptitle("Stick figures over one gait cycle (paper Fig. 6); blue left, red right", fontsize=11)
    return fig


def joint_angles(kin: pd.DataFrame, sample: pd.DataFrame | None, joint_map: Mapping[str, str], *,
                 human_period_s: float | None, robot_period_s: float | None, side: str = "l",
                 width_in: float = 10.0, human_window_s: tuple[float, float] | None = None) -> Figure:
    """Fig. 7: the person's and the robot's joint angles [deg] of one leg against gait cycles.

    ``joint_map`` maps a role name (``hip_pitch_l``) to the sample's joint column. The robot curve is the
    sample's steady part; both time axes are divided by their own period so the cycles line up.
    """
    fig = new_figure(width_in, width_in * 0.6)
    axes = fig.subplots(3, 2, sharex=True).ravel()
    if human_window_s is not None:
        t_all = kin["time_s"].to_numpy(dtype=float)
        kin = kin[(t_all >= human_window_s[0]) & (t_all <= human_window_s[1])]
    th = kin["time_s"].to_numpy(dtype=float)
    xh = (th - th[0]) / human_period_s if human_period_s else th - th[0]
    rob = None
    if sample is not None:
        steady = sample["phase"].astype(str).to_numpy() == "steady" if "phase" in sample else np.ones(len(sample), bool)
        if not steady.any():
            steady = np.ones(len(sample), dtype=bool)
        rob = sample[steady]
        tr = rob["time_s"].to_numpy(dtype=float)
        xr = (tr - tr[0]) / robot_period_s if robot_period_s else tr - tr[0]
    for ax, role in zip(axes, ROLES, strict=True):
        name = f"{role}_{side}"
        if name in kin:
            ax.plot(xh, np.degrees(kin[name].to_numpy(dtype=float)), color="0.3", lw=1.2, label="person")
        col = joint_map.get(name)
        if rob is not None and col in rob:
            ax.plot(xr, np.degrees(rob[col].to_numpy(dtype=float)), color="tab:orange", lw=1.4, label="robot")
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("deg")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    for ax in axes[-2:]:
        ax.set_xlabel("gait cycles" if human_period_s else "time [s]")
    fig.suptitle("Person vs robot joint angles (paper Fig. 7)", fontsize=11)
    return fig


def sample_plan(sample: pd.DataFrame, cop: pd.DataFrame | None, *, width_in: float = 10.0) -> Figure:
    """The sample's planned CoM and ZMP (x, y [m]) over time, the soles, and the measured CoP if any."""
    fig = new_figure(width_in, width_in * 0.45)
    axes = fig.subplots(2, 1, sharex=True)
    t = sample["time_s"].to_numpy(dtype=float)
    for ax, a in zip(axes, "xy", strict=True):
        for s in ("l", "r"):
            if f"sole_{s}_{a}_m" in sample:
                ax.plot(t, sample[f"sole_{s}_{a}_m"], color=SIDE_COLOURS[s], lw=0.8, alpha=0.5, label=f"sole {s}")
        if f"com_{a}_m" in sample:
            ax.plot(t, sample[f"com_{a}_m"], color="goldenrod", lw=1.4, label="CoM (plan)")
        if f"zmp_{a}_m" in sample:
            ax.plot(t, sample[f"zmp_{a}_m"], color="tab:cyan", lw=1.2, label="ZMP (plan)")
        if cop is not None:
            ax.plot(cop["time_s"], cop[f"{a}_m"], ".", color="deeppink", ms=2.5, label="CoP (simulated)")
        ax.set_ylabel(f"{a} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncols=5, loc="upper left")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("Robot sample: planned CoM and ZMP" + (" with the verification run's CoP" if cop is not None else ""))
    return fig


def coverage(index: pd.DataFrame, *, width_in: float = 10.0) -> Figure:
    """How the library's samples cover speed, step length and period (scatter plots, one point a sample)."""
    fig = new_figure(width_in, width_in * 0.34)
    axes = fig.subplots(1, 3)
    pairs = [("step_length_m", "speed_mps"), ("period_s", "speed_mps"), ("period_s", "step_length_m")]
    for ax, (xc, yc) in zip(axes, pairs, strict=True):
        if xc in index and yc in index:
            ax.plot(index[xc], index[yc], "o", color="tab:green", ms=5, alpha=0.8)
            if "sample_id" in index and len(index) <= 30:
                for x, y, sid in zip(index[xc], index[yc], index["sample_id"].astype(str), strict=True):
                    ax.annotate(sid, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points", color="0.35")
        ax.set_xlabel(xc)
        ax.set_ylabel(yc)
        ax.grid(alpha=0.3)
    ax = axes[2]
    if {"period_s", "step_length_m"} <= set(index.columns) and len(index):
        # lines of constant speed (step length / period) through the period-step plane
        t = np.linspace(max(1e-3, float(index["period_s"].min()) * 0.8), float(index["period_s"].max()) * 1.2, 50)
        y_max = float(index["step_length_m"].max()) * 1.25
        for v in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5):
            t_label = min(t[-1], 0.9 * y_max / v)
            if t_label < t[0]:
                continue  # the line is above the plot
            ax.plot(t, v * t, color="0.6", lw=0.7, ls=":")
            ax.annotate(f"{v:g} m/s", (t_label, v * t_label), fontsize=6, color="0.45", ha="right")
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(0, y_max)
    fig.suptitle(f"Library coverage: {len(index)} sample(s) (robot walking parameters)", fontsize=11)
    return fig


def verification_metrics(index: pd.DataFrame, metrics: Sequence[str], *, width_in: float = 10.0) -> Figure:
    """One bar chart per verification metric, a bar per sample."""
    metrics = [m for m in metrics if m in index]
    n = max(1, len(metrics))
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig = new_figure(width_in, 2.4 * rows + 0.5)
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    ids = index["sample_id"].astype(str).tolist() if "sample_id" in index else [str(i) for i in range(len(index))]
    for ax, m in zip(axes, metrics, strict=False):
        vals = index[m].to_numpy(dtype=float)
        if len(ids) <= 60:  # a bar per sample while they can be told apart, else the distribution
            ax.bar(range(len(ids)), vals, color="tab:purple")
            ax.set_xticks(range(len(ids)), ids, rotation=60, ha="right", fontsize=7)
        else:
            ax.hist(vals[np.isfinite(vals)], bins=30, color="tab:purple")
            ax.set_ylabel("samples")
        ax.set_title(m, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle("Verification metrics per accepted sample", fontsize=11)
    return fig


def follow_error(log: pd.DataFrame, *, paper_max_mm: Sequence[float], paper_final_mm: float,
                 width_in: float = 10.0, max_rate_hz: float = 100.0) -> Figure:
    """Figs. 15 and 16: the following error [mm] over time, with the paper's bounds and each sample switch;
    below it the person's and the robot's forward positions [m]."""
    fig = new_figure(width_in, width_in * 0.55)
    ax, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    t = log["time_s"].to_numpy(dtype=float)
    idx = _decimate(len(t), t, max_rate_hz)
    if "error_mm" in log:
        ax.plot(t[idx], log["error_mm"].to_numpy(dtype=float)[idx], color="tab:red", lw=1.3, label="following error")
    for k, v in enumerate(paper_max_mm):
        ax.axhline(v, color="0.3", ls="--", lw=0.9, label="paper's largest errors" if k == 0 else None)
        ax.axhline(-v, color="0.3", ls="--", lw=0.9)
    ax.axhspan(-paper_final_mm, paper_final_mm, color="tab:green", alpha=0.12, label=f"paper's final \u00b1{paper_final_mm:g} mm")
    if "sample_id" in log:
        sid = log["sample_id"].astype(str).to_numpy()
        sid = np.where(log["sample_id"].isna().to_numpy() | np.isin(sid, ["None", "nan"]), "", sid)
        # a switch: one sample to another (the first sample after none is not a switch)
        switches = np.flatnonzero((sid[1:] != sid[:-1]) & (sid[:-1] != "") & (sid[1:] != "")) + 1
        for i in switches:
            for a in (ax, ax2):
                a.axvline(t[i], color="tab:purple", lw=0.8, alpha=0.7)
        if len(switches):
            ax.plot([], [], color="tab:purple", lw=0.8, label="sample switch")
    ax.set_ylabel("error [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title("Following error (paper Figs. 15, 16)")
    for who, c in (("person", "tab:green"), ("robot", "tab:orange")):
        if f"{who}_x_m" in log:
            ax2.plot(t[idx], log[f"{who}_x_m"].to_numpy(dtype=float)[idx], color=c, lw=1.2, label=who)
    ax2.set_ylabel("x [m]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, loc="upper left")
    return fig
