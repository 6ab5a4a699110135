"""Geometric scaling k_ij (PAPER.md 3.1) and time scaling of a person's walk to the robot's size.

    k_ij = c_R,k / c_H,k            i = 1 hip, 2 ankle; j = 1 forward, 2 lateral, 3 vertical
    [x' y' z'] = diag(k_i1, k_i2, k_i3) [x y z]     after translating by the ankle marker (the origin)

k_i1: step-length ratio (robot step length / person's step length); k_12: hip spacing ratio; k_22:
ankle spacing ratio; k_13: leg-length ratio; k_23: ankle-height ratio. The robot's step length is the
person's scaled by the leg-length ratio, capped by the robot's maximum step length.

Time: Froude scaling keeps v^2 / (g L) equal, so t_R = t_H sqrt(L_R / L_H); or a fixed factor. Real
people scaled this way still walk far faster than the robot can (~0.25 m/s with preview control, notes/
pybullet.md), so the period is stretched further until the robot's speed and period are within the
configured limits; the stretch is recorded in the sample's metadata.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Geometry:
    """The lengths k_ij compares, for the person or the robot [m].

    leg_length_m: hip centre to floor standing straight; ankle_height_m: ankle joint centre to floor;
    hip_spacing_m / ankle_spacing_m: lateral distance between the two hip / ankle centres.
    """

    leg_length_m: float
    ankle_height_m: float
    hip_spacing_m: float
    ankle_spacing_m: float


@dataclass(frozen=True)
class Ratios:
    """k_ij: rows hip (i = 1), ankle (i = 2); columns forward, lateral, vertical."""

    hip: tuple[float, float, float]
    ankle: tuple[float, float, float]

    def as_dict(self) -> dict[str, float]:
        names = ("forward", "lateral", "vertical")
        out = {f"k_hip_{n}": v for n, v in zip(names, self.hip, strict=True)}
        out.update({f"k_ankle_{n}": v for n, v in zip(names, self.ankle, strict=True)})
        return out


def human_geometry(body: dict[str, float]) -> Geometry:
    """The person's geometry from the kinematics JSON ``body`` table (keys of docs/contracts.md).

    Raises ValueError naming a missing or non-positive key.
    """
    def get(key: str) -> float:
        v = body.get(key)
        if v is None or not np.isfinite(v) or v <= 0:
            raise ValueError(f"body.{key} is missing or not positive ({v!r})")
        return float(v)

    return Geometry(get("leg_length_m"), get("ankle_height_m"), get("hip_spacing_m"), get("ankle_spacing_m"))


def robot_step_length(human_step_length_m: float, human: Geometry, robot: Geometry, *,
                      max_step_length_m: float) -> float:
    """The robot's step length c_R,1: the person's scaled by leg length, capped at ``max_step_length_m``."""
    return min(human_step_length_m * robot.leg_length_m / human.leg_length_m, max_step_length_m)


def default_ratios(human: Geometry, robot: Geometry, *, human_step_length_m: float,
                   robot_step_length_m: float) -> Ratios:
    """k_ij from the two geometries and step lengths (PAPER.md 3.1)."""
    k_fwd = robot_step_length_m / human_step_length_m
    return Ratios(
        hip=(k_fwd, robot.hip_spacing_m / human.hip_spacing_m, robot.leg_length_m / human.leg_length_m),
        ankle=(k_fwd, robot.ankle_spacing_m / human.ankle_spacing_m, robot.ankle_height_m / human.ankle_height_m),
    )


def override_ratios(ratios: Ratios, overrides: dict[str, float]) -> Ratios:
    """Replace the ratios whose override is > 0 (keys ``k_hip_forward`` ... ``k_ankle_vertical``)."""
    d = ratios.as_dict()
    for key, value in overrides.items():
        if key not in d:
            raise KeyError(key)
        if value > 0:
            d[key] = float(value)
    names = ("forward", "lateral", "vertical")
    return Ratios(hip=tuple(d[f"k_hip_{n}"] for n in names),  # type: ignore[arg-type]
                  ankle=tuple(d[f"k_ankle_{n}"] for n in names))  # type: ignore[arg-type]


def scale_points(points: np.ndarray, /, *, origin: np.ndarray, k: tuple[float, float, float]) -> np.ndarray:
    """Translate ``points`` by ``origin`` (the ankle marker), then scale by diag(k).

    Args:
        points: (N, 3) positions [m] in the world frame (x forward, y left, z up).
        origin: (3,) the translation [m] (the ankle/sole position the paper moves to the origin).
        k: (k_forward, k_lateral, k_vertical).
    Returns: (N, 3) scaled positions [m] relative to the origin.
    """
    p = np.asarray(points, dtype=float)
    return (p - np.asarray(origin, dtype=float)) * np.asarray(k, dtype=float)


def froude_time_factor(robot_leg_m: float, human_leg_m: float) -> float:
    """t_R / t_H = sqrt(L_R / L_H): equal Froude number v^2 / (g L) for geometrically similar gaits."""
    return math.sqrt(robot_leg_m / human_leg_m)


@dataclass(frozen=True)
class TimeScaling:
    """How the person's time maps to the robot's: t_R = factor * t_H."""

    method: str              # "froude" or "fixed"
    base_factor: float       # Froude (or the fixed factor)
    stretch: float           # >= 1: the extra stretch that brings speed and period within the limits
    reason: str              # why the stretch was needed ("" when it was not)

    @property
    def factor(self) -> float:
        return self.base_factor * self.stretch

    def as_dict(self) -> dict[str, float | str]:
        return {"method": self.method, "base_factor": self.base_factor, "stretch": self.stretch,
                "factor": self.factor, "reason": self.reason}


def time_scaling(
    *,
    method: str,
    human_period_s: float,
    robot_step_length_m: float,
    human: Geometry,
    robot: Geometry,
    fixed_factor: float = 1.0,
    max_speed_mps: float,
    min_period_s: float,
) -> TimeScaling:
    """The time factor: Froude (or fixed), then stretched so that period >= min and speed <= max.

    Args:
        human_period_s: the person's walking period (stride time) [s].
        robot_step_length_m: the robot's step length (one foot's swing) [m].
        max_speed_mps: the fastest robot walk allowed (step length / period) [m/s].
        min_period_s: the shortest robot period (stride time) allowed [s].
    """
    if method == "froude":
        base = froude_time_factor(robot.leg_length_m, human.leg_length_m)
    elif method == "fixed":
        base = float(fixed_factor)
    else:
        raise ValueError(f"unknown time scaling {method!r}; expected froude or fixed")
    period = human_period_s * base
    need_period = min_period_s / period
    need_speed = robot_step_length_m / max_speed_mps / period
    stretch = max(1.0, need_period, need_speed)
    reason = ""
    if stretch > 1.0:
        if need_speed >= need_period:
            reason = (f"speed {robot_step_length_m / period:.3f} m/s above the robot's "
                      f"{max_speed_mps:.3f} m/s")
        else:
            reason = f"period {period:.2f} s below the robot's {min_period_s:.2f} s"
    return TimeScaling(method, base, stretch, reason)
