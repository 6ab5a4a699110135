"""Human vs robot joint angles (the paper's Fig. 7): the data aligned in time, and a PNG writer.

The robot's steady part is the person's steady swings, scaled in time by ``meta.scaling.time.factor``
and starting at ``steady_robot_span_s[0]``; so robot time t_R maps to the person's time
``t_H = steady_human_span_s[0] + (t_R - steady_robot_span_s[0]) / factor``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.robot.model import ROLES, RobotModel

PLOT_ROLES = ("hip_pitch", "knee_pitch", "ankle_pitch", "hip_roll")


def human_vs_robot_angles(sample: pd.DataFrame, meta: dict[str, Any], kinematics: pd.DataFrame,
                          model: RobotModel, /, *, rate_hz: float = 100.0) -> pd.DataFrame:
    """The person's and the robot's joint angles [rad] over the steady part, on a common time axis.

    Args:
        sample: the sample frame (URDF joint columns); meta: its metadata (``scaling``); kinematics: the
            person's kinematics frame (role-named joint columns); rate_hz: rows per second of the result
            (on the person's time axis).
    Returns: columns ``time_human_s``, ``time_robot_s``, then ``human_<role>`` and ``robot_<role>`` for
        every role present in both.
    """
    sc = meta["scaling"]
    factor = float(sc["time"]["factor"])
    h0, h1 = (float(v) for v in sc["steady_human_span_s"])
    r0 = float(sc["steady_robot_span_s"][0])
    th = np.arange(h0, h1 + 1e-9, 1.0 / rate_hz)
    tr = r0 + (th - h0) * factor
    events = sc.get("steady_human_events_s")
    robot_steps = [st for st in meta.get("steps", []) if st.get("phase") == "steady"]
    if events and len(events) == len(robot_steps):
        # swings lengthened for the joint speeds (their time taken from the double support): map the
        # person's lift-offs and landings onto the robot's, linearly in between
        hx = np.asarray(events, dtype=float).ravel()
        rx = np.array([[st["lift_s"], st["land_s"]] for st in robot_steps], dtype=float).ravel()
        if np.all(np.diff(hx) > 0) and np.all(np.diff(rx) > 0):
            tr = np.interp(th, hx, rx, left=np.nan, right=np.nan)
            tr = np.where(np.isfinite(tr), tr, r0 + (th - h0) * factor)
    out: dict[str, np.ndarray] = {"time_human_s": th, "time_robot_s": tr}
    t_kin = kinematics["time_s"].to_numpy(float)
    t_rob = sample["time_s"].to_numpy(float)
    for role in ROLES:
        name = model.joint_name(role)
        if role not in kinematics.columns or name not in sample.columns:
            continue
        out[f"human_{role}"] = np.interp(th, t_kin, kinematics[role].to_numpy(float))
        out[f"robot_{role}"] = np.interp(tr, t_rob, sample[name].to_numpy(float))
    return pd.DataFrame(out)


def write_angles_png(aligned: pd.DataFrame, target: str | Path, /, *, side: str = "l",
                     title: str = "") -> None:
    """A PNG of Fig. 7: one panel per joint (hip, knee, ankle pitch, hip roll), person vs robot [deg]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.io.artifacts import atomic_path

    roles = [f"{r}_{side}" for r in PLOT_ROLES if f"human_{r}_{side}" in aligned.columns]
    fig, axes = plt.subplots(len(roles), 1, figsize=(7, 2.2 * len(roles)), sharex=True, squeeze=False)
    t = aligned["time_human_s"].to_numpy()
    for ax, role in zip(axes[:, 0], roles, strict=True):
        ax.plot(t, np.degrees(aligned[f"human_{role}"]), label="person", color="tab:blue")
        ax.plot(t, np.degrees(aligned[f"robot_{role}"]), label="robot", color="tab:red")
        ax.set_ylabel(f"{role} [deg]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("person's time [s] (robot time scaled back)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
