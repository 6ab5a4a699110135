"""The robot as data: a URDF (geometry, masses, joints) plus a TOML (which joint plays which role).

API:
    load_robot(name_or_path) -> RobotModel     "gorobot2" (configs/robots/gorobot2.toml) or a path to a TOML
    ROLES                                      the 12 joint roles in the canonical order (left leg, then right)
    JOINT_TYPES, SIDES                         ("hip_yaw", ..., "ankle_roll"), ("l", "r")
    RobotModel                                 frozen; fields below; arrays are read-only
        .name .urdf_path .toml_path .urdf_sha256 .toml_sha256 .base_link
        .joint_names        (12,) URDF joint names in ROLES order (sample columns use these)
        .lower .upper       (12,) joint angle limits [rad], ROLES order
        .velocity .effort   (12,) joint velocity [rad/s] and torque [N m] limits, ROLES order
        .links .joints      every URDF link / joint (joints in topological order from the base)
        .legs["l"|"r"]      LegGeometry: hip centre, thigh, shank, ankle, sole offset, reach
        .foot_length_m .foot_width_m .foot_thickness_m     the foot box
        .total_mass_kg  .contact .actuators                (simulation notes from the TOML)
        .joint_name(role) .role_of(joint_name) .role_index(role) .link_index(link) .hip_spacing_m
    Link, Joint, LegGeometry                   the parsed parts

Conventions (docs/contracts.md): base (pelvis) frame x forward, y left, z up; at the zero pose every leg
joint axis is +Z (yaw), +X (roll) or +Y (pitch) in the base frame, the same axes for both legs, legs
straight and soles flat. load_robot checks all of that, and that the leg has the structure the analytic
IK needs: the three hip axes meet in one point (the hip centre), the ankle pitch and roll axes meet (the
ankle centre), the knee axis and the ankle centre lie straight below the hip centre. A robot that passes
these checks needs no code change (tests/test_robot_model.py proves it with configs/robots/minibot.*).

Robot TOML keys: ``name``, ``urdf`` (relative to the TOML), ``base_link``, ``nominal_mass_kg`` (optional,
checked within 10 %), ``[joints]`` role -> URDF joint name, ``[limits.<type>]`` or ``[limits.<role>]``
(``lower_deg``, ``upper_deg``, ``velocity_rad_s``, ``effort_n_m``; checked against the URDF), ``[soles.l]``
and ``[soles.r]`` (``link``, ``offset_m`` = sole centre in that link's frame), ``[foot]`` (``length_m``,
``width_m``, ``thickness_m``), ``[contact]`` and ``[actuators]`` (free-form notes for simulation).
Every problem raises ConfigError naming the file and the key.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from pipeline.errors import ConfigError

ROBOTS_DIR = Path(__file__).resolve().parent.parent.parent / "configs" / "robots"

SIDES = ("l", "r")
JOINT_TYPES = ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")
ROLES = tuple(f"{t}_{s}" for s in SIDES for t in JOINT_TYPES)
_AXES = {"hip_yaw": (0.0, 0.0, 1.0), "hip_roll": (1.0, 0.0, 0.0), "hip_pitch": (0.0, 1.0, 0.0),
         "knee_pitch": (0.0, 1.0, 0.0), "ankle_pitch": (0.0, 1.0, 0.0), "ankle_roll": (1.0, 0.0, 0.0)}
_TOP_KEYS = {"name", "urdf", "base_link", "nominal_mass_kg", "joints", "limits", "soles", "foot", "contact",
             "actuators"}
_LIMIT_KEYS = ("lower_deg", "upper_deg", "velocity_rad_s", "effort_n_m")
#: geometric tolerance of the structure checks [m] and of the limit cross-check [rad]
GEOM_TOL_M = 1e-9
LIMIT_TOL = 1e-9


def _ro(a: Any) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw [rad] -> rotation matrix Rz(yaw) Ry(pitch) Rx(roll), (3, 3)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


@dataclass(frozen=True, eq=False)
class Link:
    """A URDF link: mass [kg], centre of mass [m] and inertia [kg m^2] about it, both in the link frame."""

    name: str
    mass_kg: float
    com_m: np.ndarray  # (3,)
    inertia_kg_m2: np.ndarray  # (3, 3), link-frame axes


@dataclass(frozen=True, eq=False)
class Joint:
    """A URDF joint: origin in the parent link frame, axis in the child (joint) frame, limits (nan if none)."""

    name: str
    type: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    origin_xyz_m: np.ndarray  # (3,)
    origin_rpy_rad: np.ndarray  # (3,)
    axis: np.ndarray  # (3,) unit
    lower: float  # [rad]
    upper: float  # [rad]
    velocity: float  # [rad/s]
    effort: float  # [N m]

    @property
    def origin(self) -> np.ndarray:
        """(4, 4) homogeneous transform parent link frame -> joint frame at q = 0."""
        t = np.eye(4)
        t[:3, :3] = rpy_matrix(self.origin_rpy_rad)
        t[:3, 3] = self.origin_xyz_m
        return t


@dataclass(frozen=True, eq=False)
class LegGeometry:
    """One leg at the zero pose, in the base (pelvis) frame [m]; what the analytic IK uses.

    ``hip_m`` is where the three hip axes meet, ``knee_m`` the knee axis point below it, ``ankle_m`` where
    the ankle axes meet, ``sole_offset_m`` the sole centre minus the ankle centre (base axes, zero pose).
    ``foot_rot0`` is the sole link's zero-pose orientation: sole frames are reported as
    ``R_link @ foot_rot0.T`` so that they are aligned with the base frame at the zero pose.
    """

    side: str
    hip_m: np.ndarray
    knee_m: np.ndarray
    ankle_m: np.ndarray
    thigh_m: float
    shank_m: float
    sole_offset_m: np.ndarray
    sole_link: str
    sole_link_offset_m: np.ndarray  # sole centre in the sole link's frame
    foot_rot0: np.ndarray

    @property
    def ankle_to_sole_m(self) -> float:
        """Vertical ankle-centre to sole distance [m] (PAPER's a6)."""
        return float(-self.sole_offset_m[2])

    @property
    def max_reach_m(self) -> float:
        """Largest hip-centre to ankle-centre distance [m] (leg straight)."""
        return self.thigh_m + self.shank_m

    @property
    def leg_length_m(self) -> float:
        """Hip centre to sole, leg straight [m] (PAPER: 490 mm for GOROBOT-II)."""
        return self.thigh_m + self.shank_m + self.ankle_to_sole_m


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A biped robot loaded from its URDF + TOML pair (see the module docstring). Immutable."""

    name: str
    urdf_path: Path
    toml_path: Path
    urdf_sha256: str
    toml_sha256: str
    base_link: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    legs: Mapping[str, LegGeometry]
    foot_length_m: float
    foot_width_m: float
    foot_thickness_m: float
    total_mass_kg: float
    contact: Mapping[str, Any]
    actuators: Mapping[str, Any]
    _link_index: Mapping[str, int] = field(repr=False)
    _role_of: Mapping[str, str] = field(repr=False)

    roles = ROLES

    def joint_name(self, role: str) -> str:
        """The URDF joint name of a role (``hip_pitch_l`` -> e.g. ``l_hip_y``)."""
        try:
            return self.joint_names[ROLES.index(role)]
        except ValueError:
            raise KeyError(f"unknown role {role!r}; roles are {', '.join(ROLES)}") from None

    def role_of(self, joint_name: str) -> str:
        """The role of a URDF joint name."""
        try:
            return self._role_of[joint_name]
        except KeyError:
            raise KeyError(f"{self.name} has no leg joint named {joint_name!r}") from None

    @staticmethod
    def role_index(role: str) -> int:
        """Column of ``role`` in (N, 12) joint arrays."""
        return ROLES.index(role)

    def link_index(self, link: str) -> int:
        """Index of ``link`` in ``links`` and in forward-kinematics link arrays."""
        try:
            return self._link_index[link]
        except KeyError:
            raise KeyError(f"{self.name} has no link named {link!r}") from None

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(lk.name for lk in self.links)

    @property
    def hip_spacing_m(self) -> float:
        """Lateral distance between the hip centres [m]."""
        return float(self.legs["l"].hip_m[1] - self.legs["r"].hip_m[1])

    @property
    def ankle_spacing_m(self) -> float:
        """Lateral distance between the ankle centres at the zero pose [m]."""
        return float(self.legs["l"].ankle_m[1] - self.legs["r"].ankle_m[1])


# --------------------------------------------------------------------------------------------- parsing


def _resolve(name_or_path: str | Path) -> Path:
    s = str(name_or_path)
    if isinstance(name_or_path, Path) or s.endswith(".toml") or "/" in s or "\\" in s:
        return Path(name_or_path)
    return ROBOTS_DIR / f"{s}.toml"


def _floats(text: str | None, n: int, default: tuple[float, ...], path: Path, key: str) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        vals = [float(v) for v in text.split()]
    except ValueError:
        raise ConfigError(path, key, f"expected {n} numbers, found {text!r}") from None
    if len(vals) != n:
        raise ConfigError(path, key, f"expected {n} numbers, found {text!r}")
    return np.array(vals)


def _parse_urdf(path: Path) -> tuple[list[Link], list[Joint]]:
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise ConfigError(path, "<file>", "URDF file not found") from None
    except ET.ParseError as exc:
        raise ConfigError(path, "<file>", f"not valid XML: {exc}") from None
    if root.tag != "robot":
        raise ConfigError(path, "<file>", f"root element is <{root.tag}>, expected <robot>")
    links: list[Link] = []
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise ConfigError(path, "link", "a <link> without a name")
        inertial = el.find("inertial")
        mass, com, inertia = 0.0, np.zeros(3), np.zeros((3, 3))
        if inertial is not None:
            key = f"link {name}: inertial"
            m_el = inertial.find("mass")
            mass = float(_floats(m_el.get("value") if m_el is not None else None, 1, (0.0,), path, key)[0])
            o_el = inertial.find("origin")
            com = _floats(o_el.get("xyz") if o_el is not None else None, 3, (0, 0, 0), path, key)
            rpy = _floats(o_el.get("rpy") if o_el is not None else None, 3, (0, 0, 0), path, key)
            i_el = inertial.find("inertia")
            if i_el is not None:
                vals = {k: float(i_el.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
                inertia = np.array([[vals["ixx"], vals["ixy"], vals["ixz"]],
                                    [vals["ixy"], vals["iyy"], vals["iyz"]],
                                    [vals["ixz"], vals["iyz"], vals["izz"]]])
                rot = rpy_matrix(rpy)
                inertia = rot @ inertia @ rot.T
            if mass < 0:
                raise ConfigError(path, f"link {name}: mass", f"must be >= 0 kg, found {mass}")
        links.append(Link(name, mass, _ro(com), _ro(inertia)))
    if len({lk.name for lk in links}) != len(links):
        raise ConfigError(path, "link", "duplicate link names")
    joints: list[Joint] = []
    for el in root.findall("joint"):
        name = el.get("name") or ""
        jtype = el.get("type") or ""
        key = f"joint {name}"
        if jtype not in ("revolute", "continuous", "prismatic", "fixed"):
            raise ConfigError(path, key, f"unsupported joint type {jtype!r}")
        p_el, c_el = el.find("parent"), el.find("child")
        if p_el is None or c_el is None:
            raise ConfigError(path, key, "needs <parent> and <child>")
        o_el = el.find("origin")
        xyz = _floats(o_el.get("xyz") if o_el is not None else None, 3, (0, 0, 0), path, key + ": origin")
        rpy = _floats(o_el.get("rpy") if o_el is not None else None, 3, (0, 0, 0), path, key + ": origin")
        a_el = el.find("axis")
        axis = _floats(a_el.get("xyz") if a_el is not None else None, 3, (1, 0, 0), path, key + ": axis")
        if jtype != "fixed":
            norm = np.linalg.norm(axis)
            if norm == 0:
                raise ConfigError(path, key + ": axis", "zero axis")
            axis = axis / norm
        lim = el.find("limit")
        nan = float("nan")
        lo, hi, vel, eff = nan, nan, nan, nan
        if lim is not None:
            lo = float(lim.get("lower", nan))
            hi = float(lim.get("upper", nan))
            vel = float(lim.get("velocity", nan))
            eff = float(lim.get("effort", nan))
        joints.append(Joint(name, jtype, p_el.get("link", ""), c_el.get("link", ""), _ro(xyz), _ro(rpy), _ro(axis),
                            lo, hi, vel, eff))
    if len({j.name for j in joints}) != len(joints):
        raise ConfigError(path, "joint", "duplicate joint names")
    return links, joints


def _topological(path: Path, links: list[Link], joints: list[Joint], base: str) -> list[Joint]:
    names = {lk.name for lk in links}
    by_parent: dict[str, list[Joint]] = {}
    seen_child: set[str] = set()
    for j in joints:
        for end in (j.parent, j.child):
            if end not in names:
                raise ConfigError(path, f"joint {j.name}", f"refers to unknown link {end!r}")
        if j.child in seen_child:
            raise ConfigError(path, f"joint {j.name}", f"link {j.child!r} has two parents")
        seen_child.add(j.child)
        by_parent.setdefault(j.parent, []).append(j)
    if base in seen_child:
        raise ConfigError(path, "base_link", f"{base!r} is the child of a joint, not the root")
    order: list[Joint] = []
    stack = [base]
    while stack:
        parent = stack.pop()
        for j in by_parent.get(parent, []):
            order.append(j)
            stack.append(j.child)
    if len(order) != len(joints):
        missing = sorted({j.name for j in joints} - {j.name for j in order})
        raise ConfigError(path, f"joint {missing[0]}", f"not connected to the base link {base!r}")
    return order


def _zero_frames(order: list[Joint], base: str) -> dict[str, np.ndarray]:
    frames = {base: np.eye(4)}
    for j in order:
        frames[j.child] = frames[j.parent] @ j.origin
    return frames


def _line_meet(p1: np.ndarray, a1: np.ndarray, p2: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, float]:
    """Mid-point of the closest points of two lines and their distance [m]."""
    w = p1 - p2
    b = float(a1 @ a2)
    d, e = float(a1 @ w), float(a2 @ w)
    den = 1.0 - b * b
    if den < 1e-12:  # parallel
        return p1, float(np.linalg.norm(w - (w @ a1) * a1))
    s = (b * e - d) / den
    t = (e - b * d) / den
    c1, c2 = p1 + s * a1, p2 + t * a2
    return (c1 + c2) / 2.0, float(np.linalg.norm(c1 - c2))


def _dist_to_line(x: np.ndarray, p: np.ndarray, a: np.ndarray) -> float:
    w = x - p
    return float(np.linalg.norm(w - (w @ a) * a))


def _table(tdict: dict[str, Any], key: str, path: Path) -> dict[str, Any]:
    val = tdict.get(key)
    if not isinstance(val, dict):
        raise ConfigError(path, key, "missing table" if val is None else f"expected a table, found {val!r}")
    return val


def _number(tdict: dict[str, Any], key: str, path: Path, prefix: str) -> float:
    if key not in tdict:
        raise ConfigError(path, f"{prefix}.{key}", "missing")
    v = tdict[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(path, f"{prefix}.{key}", f"expected a number, found {v!r}")
    return float(v)


def load_robot(name_or_path: str | Path = "gorobot2") -> RobotModel:
    """Load a robot: a name in configs/robots/ (``"gorobot2"``) or the path of its TOML.

    Raises ConfigError (file, key, reason) for a missing file, a malformed TOML or URDF, an unknown or
    missing role, a role naming a joint the URDF lacks, limits that disagree between TOML and URDF, axes
    or leg structure the kinematics cannot handle.
    """
    tpath = _resolve(name_or_path)
    try:
        tbytes = tpath.read_bytes()
    except FileNotFoundError:
        raise ConfigError(tpath, "<file>", "robot TOML not found") from None
    try:
        cfg = tomllib.loads(tbytes.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(tpath, "<file>", f"not valid TOML: {exc}") from None
    unknown = sorted(set(cfg) - _TOP_KEYS)
    if unknown:
        raise ConfigError(tpath, unknown[0], "unknown key")
    for key in ("name", "urdf", "base_link"):
        if not isinstance(cfg.get(key), str):
            raise ConfigError(tpath, key, "missing (a string)")
    upath = (tpath.parent / cfg["urdf"]).resolve()
    try:
        ubytes = upath.read_bytes()
    except FileNotFoundError:
        raise ConfigError(tpath, "urdf", f"URDF file {upath} not found") from None
    links, joints = _parse_urdf(upath)
    base = cfg["base_link"]
    if base not in {lk.name for lk in links}:
        raise ConfigError(tpath, "base_link", f"URDF {upath.name} has no link named {base!r}")
    order = _topological(upath, links, joints, base)
    jby = {j.name: j for j in order}

    # roles
    jtab = _table(cfg, "joints", tpath)
    for key in jtab:
        if key not in ROLES:
            raise ConfigError(tpath, f"joints.{key}", f"unknown role; roles are {', '.join(ROLES)}")
    names: list[str] = []
    for role in ROLES:
        if role not in jtab:
            raise ConfigError(tpath, f"joints.{role}", "missing: every role needs a URDF joint")
        jn = jtab[role]
        if not isinstance(jn, str):
            raise ConfigError(tpath, f"joints.{role}", f"expected a joint name, found {jn!r}")
        if jn not in jby:
            raise ConfigError(tpath, f"joints.{role}", f"URDF {upath.name} has no joint named {jn!r}")
        if jby[jn].type not in ("revolute", "continuous"):
            raise ConfigError(tpath, f"joints.{role}", f"joint {jn!r} is {jby[jn].type}, expected revolute")
        names.append(jn)
    if len(set(names)) != len(names):
        raise ConfigError(tpath, "joints", "two roles name the same URDF joint")

    # limits: URDF numbers, checked against the TOML's documented ones where given
    ltab = cfg.get("limits", {})
    if not isinstance(ltab, dict):
        raise ConfigError(tpath, "limits", "expected a table")
    for key in ltab:
        if key not in JOINT_TYPES and key not in ROLES:
            raise ConfigError(tpath, f"limits.{key}", "unknown joint type or role")
    lower, upper, vel, eff = [], [], [], []
    for role, jn in zip(ROLES, names, strict=True):
        j = jby[jn]
        vals = (j.lower, j.upper, j.velocity, j.effort)
        for what, v in zip(("lower", "upper", "velocity", "effort"), vals, strict=True):
            if not math.isfinite(v):
                raise ConfigError(upath, f"joint {jn}: limit.{what}", "missing (every leg joint needs limits)")
        if not j.lower < j.upper:
            raise ConfigError(upath, f"joint {jn}: limit", f"lower {j.lower} >= upper {j.upper}")
        tkey = role if role in ltab else role[:-2] if role[:-2] in ltab else None
        if tkey is not None:
            sub = ltab[tkey]
            if not isinstance(sub, dict):
                raise ConfigError(tpath, f"limits.{tkey}", "expected a table")
            for k in sub:
                if k not in _LIMIT_KEYS:
                    raise ConfigError(tpath, f"limits.{tkey}.{k}", f"unknown key; keys are {', '.join(_LIMIT_KEYS)}")
            want = [math.radians(_number(sub, "lower_deg", tpath, f"limits.{tkey}")),
                    math.radians(_number(sub, "upper_deg", tpath, f"limits.{tkey}")),
                    _number(sub, "velocity_rad_s", tpath, f"limits.{tkey}"),
                    _number(sub, "effort_n_m", tpath, f"limits.{tkey}")]
            for k, w, v in zip(_LIMIT_KEYS, want, vals, strict=True):
                if abs(w - v) > LIMIT_TOL * max(1.0, abs(w)):
                    raise ConfigError(tpath, f"limits.{tkey}.{k}",
                                      f"disagrees with URDF joint {jn!r} ({v!r} in URDF units)")
        lower.append(j.lower)
        upper.append(j.upper)
        vel.append(j.velocity)
        eff.append(j.effort)

    # geometry at the zero pose
    frames = _zero_frames(order, base)
    parent_joint = {j.child: j for j in order}

    def ancestors(link: str) -> list[str]:
        out = []
        while link in parent_joint:
            j = parent_joint[link]
            out.append(j.name)
            link = j.parent
        return out

    stab = _table(cfg, "soles", tpath)
    for k in stab:
        if k not in SIDES:
            raise ConfigError(tpath, f"soles.{k}", "unknown side; sides are l, r")
    legs: dict[str, LegGeometry] = {}
    for side in SIDES:
        chain = [jby[names[ROLES.index(f"{t}_{side}")]] for t in JOINT_TYPES]
        # the six joints must form one chain, in role order
        for prev, nxt in zip(chain, chain[1:], strict=False):
            if prev.name not in ancestors(nxt.child)[1:]:
                raise ConfigError(tpath, f"joints.{JOINT_TYPES[chain.index(nxt)]}_{side}",
                                  f"joint {nxt.name!r} does not follow {prev.name!r} in the URDF chain")
        pts, axes = [], []
        for t, j in zip(JOINT_TYPES, chain, strict=True):
            fr = frames[j.child]
            a = fr[:3, :3] @ j.axis
            if np.abs(a - np.array(_AXES[t])).max() > 1e-9:
                raise ConfigError(upath, f"joint {j.name}: axis",
                                  f"is {np.round(a, 6).tolist()} in the base frame at the zero pose; role "
                                  f"{t}_{side} needs {list(_AXES[t])} (docs/contracts.md)")
            pts.append(fr[:3, 3])
            axes.append(a)
        hip, gap = _line_meet(pts[1], axes[1], pts[2], axes[2])
        if gap > GEOM_TOL_M or _dist_to_line(hip, pts[0], axes[0]) > GEOM_TOL_M:
            raise ConfigError(upath, f"joint {chain[0].name}",
                              "the hip yaw, roll and pitch axes do not meet in one point (the analytic IK needs it)")
        ankle, gap = _line_meet(pts[4], axes[4], pts[5], axes[5])
        if gap > GEOM_TOL_M:
            raise ConfigError(upath, f"joint {chain[4].name}", "the ankle pitch and roll axes do not meet")
        knee = pts[3] + axes[3] * float((hip - pts[3]) @ axes[3])
        for what, pt in (("knee", knee), ("ankle", ankle)):
            if abs(pt[0] - hip[0]) > GEOM_TOL_M or abs(pt[1] - hip[1]) > GEOM_TOL_M or pt[2] >= hip[2]:
                raise ConfigError(upath, f"joint {chain[3 if what == 'knee' else 4].name}",
                                  f"the {what} is not straight below the hip centre at the zero pose "
                                  "(legs must be straight at zero)")
        if not knee[2] > ankle[2]:
            raise ConfigError(upath, f"joint {chain[4].name}", "the ankle is not below the knee")
        # sole frame
        sk = f"soles.{side}"
        st = _table(stab, side, tpath) if side in stab else None
        if st is None:
            raise ConfigError(tpath, sk, "missing table")
        for k in st:
            if k not in ("link", "offset_m"):
                raise ConfigError(tpath, f"{sk}.{k}", "unknown key; keys are link, offset_m")
        slink = st.get("link")
        if not isinstance(slink, str) or slink not in frames:
            raise ConfigError(tpath, f"{sk}.link", f"URDF {upath.name} has no link named {slink!r}")
        foot_child = chain[5].child
        path_up = [slink]
        while path_up[-1] != foot_child:
            pj = parent_joint.get(path_up[-1])
            if pj is None or pj.type != "fixed":
                raise ConfigError(tpath, f"{sk}.link",
                                  f"{slink!r} is not rigidly attached to {foot_child!r} (the ankle roll's child)")
            path_up.append(pj.parent)
        off = st.get("offset_m", [0.0, 0.0, 0.0])
        if (not isinstance(off, list) or len(off) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in off)):
            raise ConfigError(tpath, f"{sk}.offset_m", f"expected 3 numbers [m], found {off!r}")
        fr = frames[slink]
        sole0 = fr[:3, :3] @ np.array(off, dtype=float) + fr[:3, 3]
        legs[side] = LegGeometry(
            side=side, hip_m=_ro(hip), knee_m=_ro(knee), ankle_m=_ro(ankle),
            thigh_m=float(hip[2] - knee[2]), shank_m=float(knee[2] - ankle[2]),
            sole_offset_m=_ro(sole0 - ankle), sole_link=slink, sole_link_offset_m=_ro(off),
            foot_rot0=_ro(fr[:3, :3]),
        )
        if not legs[side].ankle_to_sole_m > 0:
            raise ConfigError(tpath, f"{sk}.offset_m", "the sole is not below the ankle")

    ftab = _table(cfg, "foot", tpath)
    for k in ftab:
        if k not in ("length_m", "width_m", "thickness_m"):
            raise ConfigError(tpath, f"foot.{k}", "unknown key; keys are length_m, width_m, thickness_m")
    foot = [_number(ftab, k, tpath, "foot") for k in ("length_m", "width_m", "thickness_m")]
    if min(foot) <= 0:
        raise ConfigError(tpath, "foot", "sizes must be > 0 m")
    total = float(sum(lk.mass_kg for lk in links))
    if "nominal_mass_kg" in cfg:
        nominal = _number(cfg, "nominal_mass_kg", tpath, "")
        if abs(total - nominal) > 0.1 * nominal:
            raise ConfigError(tpath, "nominal_mass_kg",
                              f"URDF links total {total:.3f} kg, not within 10 % of {nominal}")
    for key in ("contact", "actuators"):
        if key in cfg and not isinstance(cfg[key], dict):
            raise ConfigError(tpath, key, "expected a table")
    return RobotModel(
        name=cfg["name"], urdf_path=upath, toml_path=tpath.resolve(),
        urdf_sha256=hashlib.sha256(ubytes).hexdigest(), toml_sha256=hashlib.sha256(tbytes).hexdigest(),
        base_link=base, links=tuple(links), joints=tuple(order), joint_names=tuple(names),
        lower=_ro(lower), upper=_ro(upper), velocity=_ro(vel), effort=_ro(eff),
        legs=MappingProxyType(legs), foot_length_m=foot[0], foot_width_m=foot[1], foot_thickness_m=foot[2],
        total_mass_kg=total, contact=MappingProxyType(dict(cfg.get("contact", {}))),
        actuators=MappingProxyType(dict(cfg.get("actuators", {}))),
        _link_index=MappingProxyType({lk.name: i for i, lk in enumerate(links)}),
        _role_of=MappingProxyType({n: r for r, n in zip(ROLES, names, strict=True)}),
    )
