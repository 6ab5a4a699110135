"""Generate the robots' URDF files from their geometry (here) and their TOML (joint names, limits).

API:
    BipedSpec                      geometry and masses of a 12-DOF biped (SI units)
    GOROBOT2, MINIBOT              the two specs that ship with walklib
    urdf_text(spec, robot_toml)    -> str, the URDF (deterministic)
    main()                         ``python -m pipeline.robot.urdfgen [--check]``: (re)write or check
                                   configs/robots/<name>.urdf for every spec

The URDF files are committed; this is how they were made, so a change of a length is one edit here and
one run. Inertias come from the shapes (solid box, solid cylinder, solid sphere). PyBullet needs a mass
> 0 on every non-base link, so the hip's intermediate links (between yaw, roll and pitch) and the ankle's
(between pitch and roll) get a small mass and a sphere's inertia.

GOROBOT-II (PAPER.md section 1): thigh 0.220 m, shank 0.184 m, ankle to sole 0.086 m, ankle (= hip)
spacing 0.125 m, foot 0.160 x 0.100 m, total 22 kg of which a 14 kg trunk box; the ankle sits 10 mm behind
the foot centre (notes/pybullet.md).
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROBOTS_DIR = Path(__file__).resolve().parent.parent.parent / "configs" / "robots"


@dataclass(frozen=True)
class BipedSpec:
    """Geometry [m] and masses [kg] of a biped with legs hip yaw-roll-pitch, knee, ankle pitch-roll."""

    name: str
    base_link: str
    trunk_size_m: tuple[float, float, float]
    trunk_centre_m: tuple[float, float, float]  # trunk box centre in the base (pelvis) frame
    trunk_mass_kg: float
    hip_x_m: float  # hip centre in the base frame: (hip_x, +-hip_spacing/2, hip_z)
    hip_z_m: float
    hip_spacing_m: float
    yaw_above_hip_m: float  # the hip-yaw joint frame sits this far above the hip centre (on its axis)
    thigh_m: float
    shank_m: float
    ankle_to_sole_m: float
    sole_ahead_of_ankle_m: float  # sole centre ahead of the ankle axis
    foot_size_m: tuple[float, float, float]  # length (x), width (y), thickness (z)
    thigh_radius_m: float
    shank_radius_m: float
    thigh_mass_kg: float
    shank_mass_kg: float
    foot_mass_kg: float
    small_link_mass_kg: float  # hip and ankle intermediate links
    small_link_radius_m: float
    link_names: dict[str, str]  # kind -> pattern with {s} = side letter
    rotated_shank_frame: bool = False  # shank frame turned 90 deg about z (axes written accordingly)
    sole_link: bool = False  # a fixed sole link at the sole centre (else the TOML gives an offset)
    sole_link_mass_kg: float = 0.001
    right_leg_first: bool = False


GOROBOT2 = BipedSpec(
    name="gorobot2",
    base_link="pelvis",
    trunk_size_m=(0.180, 0.260, 0.300),
    trunk_centre_m=(0.0, 0.0, 0.180),  # box bottom 30 mm above the hip centres
    trunk_mass_kg=14.0,
    hip_x_m=0.0,
    hip_z_m=0.0,
    hip_spacing_m=0.125,
    yaw_above_hip_m=0.0,
    thigh_m=0.220,
    shank_m=0.184,
    ankle_to_sole_m=0.086,
    sole_ahead_of_ankle_m=0.010,
    foot_size_m=(0.160, 0.100, 0.020),
    thigh_radius_m=0.030,
    shank_radius_m=0.025,
    thigh_mass_kg=1.60,
    shank_mass_kg=1.30,
    foot_mass_kg=0.95,
    small_link_mass_kg=0.05,
    small_link_radius_m=0.02,
    link_names={
        "hip_yaw": "hip_yaw_link_{s}",
        "hip_roll": "hip_roll_link_{s}",
        "thigh": "thigh_{s}",
        "shank": "shank_{s}",
        "ankle": "ankle_link_{s}",
        "foot": "foot_{s}",
        "sole": "sole_{s}",
    },
)

MINIBOT = BipedSpec(
    name="minibot",
    base_link="torso",
    trunk_size_m=(0.120, 0.160, 0.180),
    trunk_centre_m=(0.0, 0.0, 0.0),  # base origin at the trunk centre
    trunk_mass_kg=4.5,
    hip_x_m=-0.010,
    hip_z_m=-0.120,
    hip_spacing_m=0.090,
    yaw_above_hip_m=0.025,
    thigh_m=0.150,
    shank_m=0.140,
    ankle_to_sole_m=0.050,
    sole_ahead_of_ankle_m=0.008,
    foot_size_m=(0.110, 0.070, 0.012),
    thigh_radius_m=0.020,
    shank_radius_m=0.017,
    thigh_mass_kg=0.60,
    shank_mass_kg=0.45,
    foot_mass_kg=0.35,
    small_link_mass_kg=0.03,
    small_link_radius_m=0.015,
    link_names={
        "hip_yaw": "{s}_hip1",
        "hip_roll": "{s}_hip2",
        "thigh": "{s}_thigh",
        "shank": "{s}_shin",
        "ankle": "{s}_ankle1",
        "foot": "{s}_foot",
        "sole": "{s}_sole",
    },
    rotated_shank_frame=True,
    sole_link=True,
    right_leg_first=True,
)

SPECS = (GOROBOT2, MINIBOT)

_TYPES = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")


def _f(x: float) -> str:
    """A float as URDF text: repr round-trips exactly; -0.0 written as 0."""
    x = float(x)
    return "0" if x == 0.0 else repr(x)


def _v(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (m * (sy**2 + sz**2) / 12.0, m * (sx**2 + sz**2) / 12.0, m * (sx**2 + sy**2) / 12.0)


def _cyl_inertia(m: float, r: float, h: float) -> tuple[float, float, float]:
    ixx = m * (3.0 * r**2 + h**2) / 12.0
    return (ixx, ixx, m * r**2 / 2.0)


def _sphere_inertia(m: float, r: float) -> tuple[float, float, float]:
    i = 2.0 / 5.0 * m * r**2
    return (i, i, i)


def _inertial(m: float, xyz: tuple[float, float, float], diag: tuple[float, float, float]) -> str:
    return (
        f'    <inertial>\n      <origin xyz="{_v(*xyz)}" rpy="0 0 0"/>\n      <mass value="{_f(m)}"/>\n'
        f'      <inertia ixx="{_f(diag[0])}" ixy="0" ixz="0" iyy="{_f(diag[1])}" iyz="0" izz="{_f(diag[2])}"/>\n'
        f"    </inertial>\n"
    )


def _shape(kind: str, geom: str, xyz: tuple[float, float, float], material: bool = False) -> str:
    mat = '\n      <material name="grey"/>' if material else ""
    return (
        f'    <{kind}>\n      <origin xyz="{_v(*xyz)}" rpy="0 0 0"/>\n      <geometry>{geom}</geometry>{mat}\n'
        f"    </{kind}>\n"
    )


def _link(name: str, inertial: str, geom: str | None = None, xyz: tuple[float, float, float] = (0, 0, 0),
          collide: bool = True) -> str:
    body = inertial
    if geom is not None:
        body += _shape("visual", geom, xyz, material=True)
        if collide:
            body += _shape("collision", geom, xyz)
    return f'  <link name="{name}">\n{body}  </link>\n'


def _joint(name: str, jtype: str, parent: str, child: str, xyz: tuple[float, float, float],
           rpy: tuple[float, float, float] = (0.0, 0.0, 0.0), axis: tuple[float, float, float] | None = None,
           limit: dict[str, float] | None = None) -> str:
    s = f'  <joint name="{name}" type="{jtype}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    s += f'    <origin xyz="{_v(*xyz)}" rpy="{_v(*rpy)}"/>\n'
    if axis is not None:
        s += f'    <axis xyz="{_v(*axis)}"/>\n'
    if limit is not None:
        s += (
            f'    <limit lower="{_f(limit["lower"])}" upper="{_f(limit["upper"])}" '
            f'effort="{_f(limit["effort"])}" velocity="{_f(limit["velocity"])}"/>\n'
        )
    return s + "  </joint>\n"


def limits_from_toml(robot_toml: dict, role: str) -> dict[str, float]:
    """The limits of one role from a robot TOML: ``[limits.<role>]`` overrides ``[limits.<type>]``.

    Returns lower/upper [rad], velocity [rad/s], effort [N m]. Raises KeyError naming the missing key.
    """
    limits = robot_toml.get("limits", {})
    table = limits.get(role) or limits.get(role[:-2])
    if table is None:
        raise KeyError(f"limits.{role[:-2]}")
    out: dict[str, float] = {}
    for key, conv in (("lower_deg", math.radians), ("upper_deg", math.radians),
                      ("velocity_rad_s", float), ("effort_n_m", float)):
        if key not in table:
            raise KeyError(f"limits.{role}.{key}")
        out[key.split("_")[0]] = conv(float(table[key]))
    return out


def urdf_text(spec: BipedSpec, robot_toml: dict) -> str:
    """The URDF of ``spec`` with joint names and limits from ``robot_toml`` (the parsed robot TOML)."""
    names = robot_toml["joints"]
    half_pi = math.pi / 2.0
    links: list[str] = []
    joints: list[str] = []
    tx, ty, tz = spec.trunk_size_m
    links.append(_link(spec.base_link, _inertial(spec.trunk_mass_kg, spec.trunk_centre_m,
                                                 _box_inertia(spec.trunk_mass_kg, tx, ty, tz)),
                       f'<box size="{_v(tx, ty, tz)}"/>', spec.trunk_centre_m))
    small = _inertial(spec.small_link_mass_kg, (0.0, 0.0, 0.0),
                      _sphere_inertia(spec.small_link_mass_kg, spec.small_link_radius_m))
    sides = ("r", "l") if spec.right_leg_first else ("l", "r")
    for s in sides:
        sign = 1.0 if s == "l" else -1.0
        ln = {k: v.format(s=s) for k, v in spec.link_names.items()}
        jn = {t: names[f"{t}_{s}"] for t in _TYPES}
        lim = {t: limits_from_toml(robot_toml, f"{t}_{s}") for t in _TYPES}
        fl, fw, ft = spec.foot_size_m
        # links
        links.append(_link(ln["hip_yaw"], small))
        links.append(_link(ln["hip_roll"], small))
        thigh_c = (0.0, 0.0, -spec.thigh_m / 2.0)
        links.append(_link(ln["thigh"], _inertial(spec.thigh_mass_kg, thigh_c,
                                                  _cyl_inertia(spec.thigh_mass_kg, spec.thigh_radius_m, spec.thigh_m)),
                           f'<cylinder radius="{_f(spec.thigh_radius_m)}" length="{_f(spec.thigh_m)}"/>', thigh_c))
        shank_c = (0.0, 0.0, -spec.shank_m / 2.0)
        links.append(_link(ln["shank"], _inertial(spec.shank_mass_kg, shank_c,
                                                  _cyl_inertia(spec.shank_mass_kg, spec.shank_radius_m, spec.shank_m)),
                           f'<cylinder radius="{_f(spec.shank_radius_m)}" length="{_f(spec.shank_m)}"/>', shank_c))
        links.append(_link(ln["ankle"], small))
        foot_c = (spec.sole_ahead_of_ankle_m, 0.0, -spec.ankle_to_sole_m + ft / 2.0)
        foot_i = _box_inertia(spec.foot_mass_kg, fl, fw, ft)
        links.append(_link(ln["foot"], _inertial(spec.foot_mass_kg, foot_c, foot_i),
                           f'<box size="{_v(fl, fw, ft)}"/>', foot_c))
        # joints: the hip centre is (hip_x, +-spacing/2, hip_z); the yaw joint frame may sit above it
        hip = (spec.hip_x_m, sign * spec.hip_spacing_m / 2.0, spec.hip_z_m)
        joints.append(_joint(jn["hip_yaw"], "revolute", spec.base_link, ln["hip_yaw"],
                             (hip[0], hip[1], hip[2] + spec.yaw_above_hip_m), axis=(0, 0, 1), limit=lim["hip_yaw"]))
        joints.append(_joint(jn["hip_roll"], "revolute", ln["hip_yaw"], ln["hip_roll"],
                             (0.0, 0.0, -spec.yaw_above_hip_m), axis=(1, 0, 0), limit=lim["hip_roll"]))
        joints.append(_joint(jn["hip_pitch"], "revolute", ln["hip_roll"], ln["thigh"], (0.0, 0.0, 0.0),
                             axis=(0, 1, 0), limit=lim["hip_pitch"]))
        if spec.rotated_shank_frame:
            # shank frame = thigh frame turned +90 deg about z: the knee's +Y (pelvis) axis is +x in it,
            # and the ankle joint turns back by -90 deg so the ankle and foot frames are aligned again.
            joints.append(_joint(jn["knee_pitch"], "revolute", ln["thigh"], ln["shank"], (0.0, 0.0, -spec.thigh_m),
                                 rpy=(0.0, 0.0, half_pi), axis=(1, 0, 0), limit=lim["knee_pitch"]))
            joints.append(_joint(jn["ankle_pitch"], "revolute", ln["shank"], ln["ankle"], (0.0, 0.0, -spec.shank_m),
                                 rpy=(0.0, 0.0, -half_pi), axis=(0, 1, 0), limit=lim["ankle_pitch"]))
        else:
            joints.append(_joint(jn["knee_pitch"], "revolute", ln["thigh"], ln["shank"], (0.0, 0.0, -spec.thigh_m),
                                 axis=(0, 1, 0), limit=lim["knee_pitch"]))
            joints.append(_joint(jn["ankle_pitch"], "revolute", ln["shank"], ln["ankle"], (0.0, 0.0, -spec.shank_m),
                                 axis=(0, 1, 0), limit=lim["ankle_pitch"]))
        joints.append(_joint(jn["ankle_roll"], "revolute", ln["ankle"], ln["foot"], (0.0, 0.0, 0.0),
                             axis=(1, 0, 0), limit=lim["ankle_roll"]))
        if spec.sole_link:
            r = 0.005
            links.append(_link(ln["sole"], _inertial(spec.sole_link_mass_kg, (0.0, 0.0, 0.0),
                                                     _sphere_inertia(spec.sole_link_mass_kg, r))))
            joints.append(_joint(f"{s}_sole_fixed", "fixed", ln["foot"], ln["sole"],
                                 (spec.sole_ahead_of_ankle_m, 0.0, -spec.ankle_to_sole_m)))
    header = (
        '<?xml version="1.0"?>\n'
        f"<!-- {spec.name}: generated by `python -m pipeline.robot.urdfgen` from pipeline/robot/urdfgen.py and "
        f"{spec.name}.toml; do not edit by hand. -->\n"
        f'<robot name="{spec.name}">\n'
        '  <material name="grey">\n    <color rgba="0.6 0.6 0.65 1"/>\n  </material>\n'
    )
    if spec.right_leg_first:
        # exercise parsers that assume declaration order: all links first, then all joints
        body = "".join(links) + "".join(joints)
    else:
        body = "".join(links[:1])
        per_leg = (len(links) - 1) // 2
        jper_leg = len(joints) // 2
        for i in range(2):
            body += "".join(links[1 + i * per_leg: 1 + (i + 1) * per_leg])
            body += "".join(joints[i * jper_leg: (i + 1) * jper_leg])
    return header + body + "</robot>\n"


def main(argv: list[str] | None = None) -> int:
    """Write (or with --check, compare) configs/robots/<name>.urdf for every spec; returns an exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check that the committed URDFs are up to date")
    args = ap.parse_args(argv)
    stale = 0
    for spec in SPECS:
        with (ROBOTS_DIR / f"{spec.name}.toml").open("rb") as fh:
            robot_toml = tomllib.load(fh)
        text = urdf_text(spec, robot_toml)
        path = ROBOTS_DIR / f"{spec.name}.urdf"
        if args.check:
            if not path.exists() or path.read_text() != text:
                print(f"{path}: out of date (run python -m pipeline.robot.urdfgen)")
                stale += 1
        else:
            path.write_text(text)
            print(f"wrote {path}")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
