"""Segment lengths, pelvis geometry and LED offsets of a synthetic person, from body height.

Sources (ratios of body height H unless stated):
- Winter, D. A. (2009). *Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley, fig. 4.1
  (segment lengths as fractions of height): greater trochanter / hip 0.530 H, knee 0.285 H, lateral
  malleolus / ankle 0.039 H, foot length 0.152 H, foot breadth 0.055 H, hip (bitrochanteric) width 0.191 H.
  So thigh = 0.245 H, shank = 0.246 H, ankle height = 0.039 H, leg (hip centre to floor) = 0.530 H.
- Harrington, M. E. et al. (2007). Prediction of the hip joint centre in adults, children, and patients
  with cerebral palsy based on magnetic resonance imaging. *J Biomech* 40:595-602: with PW the ASIS
  distance and PD the mid-ASIS to mid-PSIS depth, the hip centre lies 0.24 PD + 9.9 mm posterior,
  0.30 PW + 10.9 mm inferior and 0.33 PW + 7.3 mm lateral of the mid-ASIS point. We place the ASIS and
  PSIS LEDs so that this regression holds exactly (kinematics' predictive hip centre is then unbiased).
- Pelvis width PW = 0.140 H and depth PD = 0.093 H (about 245 mm and 163 mm at 1.75 m, adult means of
  Harrington's cohort); knee width 0.057 H and ankle (bimalleolar) width 0.040 H (about 100 and 70 mm at
  1.75 m, adult anthropometric means; Winter gives no knee or ankle widths). Thigh and shank radii at
  the cluster LEDs 0.047 H and 0.030 H.

Segment frames (contract): x forward, y left, z up at the neutral standing pose. Origins: pelvis at the
mid-point of the hip centres, thigh at the hip centre, shank at the knee centre, foot at the ankle centre.
The foot's sole plane lies ``ankle_height_m`` below the ankle centre; the "sole centre" is the point of
the sole plane right under the ankle centre (the robot's sole frame sits under its ankle the same way).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Winter (2009) fig. 4.1
HIP_RATIO = 0.530
KNEE_RATIO = 0.285
ANKLE_RATIO = 0.039
FOOT_LENGTH_RATIO = 0.152
FOOT_BREADTH_RATIO = 0.055
BITROCHANTERIC_RATIO = 0.191
# pelvis and joint widths (see the module docstring)
PELVIS_WIDTH_RATIO = 0.140
PELVIS_DEPTH_RATIO = 0.093
KNEE_WIDTH_RATIO = 0.057
ANKLE_WIDTH_RATIO = 0.040
THIGH_RADIUS_RATIO = 0.047
SHANK_RADIUS_RATIO = 0.030
# the ankle sits over this fraction of the foot length from the heel
ANKLE_FROM_HEEL_FRACTION = 0.23

# LED id -> (name, segment); the map of configs/markers/phasespace_gorobot.toml
LEDS: tuple[tuple[int, str, str], ...] = (
    (0, "asis_l", "pelvis"), (1, "asis_r", "pelvis"), (2, "psis_l", "pelvis"), (3, "psis_r", "pelvis"),
    (4, "sacrum", "pelvis"), (5, "hip_l", "thigh_l"), (6, "hip_r", "thigh_r"), (7, "thigh_l", "thigh_l"),
    (8, "thigh_r", "thigh_r"), (9, "knee_lat_l", "thigh_l"), (10, "knee_lat_r", "thigh_r"),
    (11, "shank_l", "shank_l"), (12, "shank_r", "shank_r"), (13, "ankle_lat_l", "shank_l"),
    (14, "ankle_lat_r", "shank_r"), (15, "heel_l", "foot_l"), (16, "heel_r", "foot_r"), (17, "toe_l", "foot_l"),
    (18, "toe_r", "foot_r"), (19, "meta5_l", "foot_l"), (20, "meta5_r", "foot_r"),
)


@dataclass(frozen=True)
class Body:
    """A person's lower-body geometry [m]."""

    height_m: float
    thigh_length_m: float
    shank_length_m: float
    ankle_height_m: float
    hip_spacing_m: float
    ankle_spacing_m: float
    foot_length_m: float
    foot_breadth_m: float
    heel_from_ankle_m: float  # sole: heel edge behind the sole centre
    toe_from_ankle_m: float  # sole: toe tip ahead of the sole centre
    pelvis_width_m: float  # ASIS LED distance (Harrington PW)
    pelvis_depth_m: float  # mid-ASIS to mid-PSIS LED distance (Harrington PD)
    knee_width_m: float
    ankle_width_m: float

    @property
    def leg_length_m(self) -> float:
        """Hip centre to floor standing straight: thigh + shank + ankle height (the robot's a3 + a4 + a6)."""
        return self.thigh_length_m + self.shank_length_m + self.ankle_height_m

    def as_truth(self) -> dict[str, float]:
        """The contract's ``body`` record (kinematics JSON keys)."""
        return {
            "height_m": self.height_m,
            "leg_length_m": self.leg_length_m,
            "thigh_length_m": self.thigh_length_m,
            "shank_length_m": self.shank_length_m,
            "ankle_height_m": self.ankle_height_m,
            "hip_spacing_m": self.hip_spacing_m,
            "ankle_spacing_m": self.ankle_spacing_m,
        }

    def as_dict(self) -> dict[str, float]:
        d = asdict(self)
        d["leg_length_m"] = self.leg_length_m
        return d


def body_from_height(height_m: float, *, step_width_ratio: float = 0.065, shoe_m: float = 0.01) -> Body:
    """Segment lengths and widths of a person of ``height_m`` [m] by the ratios of the module docstring.

    Args:
        height_m: body height [m].
        step_width_ratio: lateral distance of the ankle centres while walking (and standing), over height.
        shoe_m: how far the shoe sole reaches beyond the bare foot at heel and toe [m].
    """
    h = float(height_m)
    pw = PELVIS_WIDTH_RATIO * h
    foot = FOOT_LENGTH_RATIO * h
    return Body(
        height_m=h,
        thigh_length_m=(HIP_RATIO - KNEE_RATIO) * h,
        shank_length_m=(KNEE_RATIO - ANKLE_RATIO) * h,
        ankle_height_m=ANKLE_RATIO * h,
        hip_spacing_m=2.0 * (0.33 * pw + 0.0073),
        ankle_spacing_m=step_width_ratio * h,
        foot_length_m=foot,
        foot_breadth_m=FOOT_BREADTH_RATIO * h,
        heel_from_ankle_m=ANKLE_FROM_HEEL_FRACTION * foot + shoe_m,
        toe_from_ankle_m=(1.0 - ANKLE_FROM_HEEL_FRACTION) * foot + shoe_m,
        pelvis_width_m=pw,
        pelvis_depth_m=PELVIS_DEPTH_RATIO * h,
        knee_width_m=KNEE_WIDTH_RATIO * h,
        ankle_width_m=ANKLE_WIDTH_RATIO * h,
    )


def led_offsets(body: Body, *, led_base_m: float = 0.01) -> dict[str, tuple[str, np.ndarray]]:
    """Each LED's segment and its fixed offset ``(3,)`` [m] in that segment's frame (see module docstring).

    Pelvis LEDs follow Harrington's regression exactly (ASIS and PSIS at the same height, so the LED plane
    is the pelvis frame's xy plane); the greater trochanter LED is lateral of the hip centre by half the
    bitrochanteric width minus half the hip spacing plus the LED base, 20 mm below and 10 mm in front;
    knee and ankle LEDs sit on the joint's pitch axis (the epicondyles and the malleoli tips lie on it) at
    half the joint width plus the LED base; cluster LEDs on the thigh and shank surfaces, 30 deg forward of
    lateral; shoe LEDs on the heel counter, on the toe box and at the fifth metatarsal head.
    """
    b = body
    pw, pd = b.pelvis_width_m, b.pelvis_depth_m
    # mid-ASIS relative to the mid-hip point (Harrington, inverted)
    ax, az = 0.24 * pd + 0.0099, 0.30 * pw + 0.0109
    psis_half = 0.19 * pw
    gt_lat = 0.5 * BITROCHANTERIC_RATIO * b.height_m - 0.5 * b.hip_spacing_m + led_base_m
    rt = THIGH_RADIUS_RATIO * b.height_m + led_base_m
    rs = SHANK_RADIUS_RATIO * b.height_m + led_base_m
    c30, s30 = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    sole_z = -b.ankle_height_m
    out: dict[str, tuple[str, np.ndarray]] = {
        "asis_l": ("pelvis", np.array([ax, 0.5 * pw, az])),
        "asis_r": ("pelvis", np.array([ax, -0.5 * pw, az])),
        "psis_l": ("pelvis", np.array([ax - pd, psis_half, az])),
        "psis_r": ("pelvis", np.array([ax - pd, -psis_half, az])),
        "sacrum": ("pelvis", np.array([ax - pd - 0.01, 0.0, az])),
    }
    for side, s in (("l", 1.0), ("r", -1.0)):
        out[f"hip_{side}"] = (f"thigh_{side}", np.array([0.01, s * gt_lat, -0.02]))
        out[f"thigh_{side}"] = (f"thigh_{side}", np.array([rt * s30, s * rt * c30, -0.55 * b.thigh_length_m]))
        out[f"knee_lat_{side}"] = (f"thigh_{side}",
                                   np.array([0.0, s * (0.5 * b.knee_width_m + led_base_m), -b.thigh_length_m]))
        out[f"shank_{side}"] = (f"shank_{side}", np.array([rs * s30, s * rs * c30, -0.45 * b.shank_length_m]))
        out[f"ankle_lat_{side}"] = (f"shank_{side}",
                                    np.array([0.0, s * (0.5 * b.ankle_width_m + led_base_m), -b.shank_length_m]))
        out[f"heel_{side}"] = (f"foot_{side}", np.array([-(b.heel_from_ankle_m + led_base_m), 0.0, sole_z + 0.035]))
        out[f"toe_{side}"] = (f"foot_{side}", np.array([b.toe_from_ankle_m - 0.03, 0.0, sole_z + 0.035 + led_base_m]))
        mt5_x = 0.65 * b.foot_length_m - (b.heel_from_ankle_m - 0.01)
        out[f"meta5_{side}"] = (f"foot_{side}",
                                np.array([mt5_x, s * (0.5 * b.foot_breadth_m + led_base_m), sole_z + 0.02]))
    return out
