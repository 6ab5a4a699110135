"""Tests of pipeline.robot.model: the robot as data (URDF + TOML), its checks and its second robot."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.robot.model import ROLES, load_robot

ROBOTS = Path(__file__).resolve().parent.parent / "configs" / "robots"


def _copy(tmp_path: Path, name: str = "gorobot2") -> tuple[Path, Path]:
    toml = tmp_path / f"{name}.toml"
    urdf = tmp_path / f"{name}.urdf"
    shutil.copy(ROBOTS / f"{name}.toml", toml)
    shutil.copy(ROBOTS / f"{name}.urdf", urdf)
    return toml, urdf


def test_gorobot2_has_the_papers_geometry() -> None:
    """GOROBOT-II: thigh 220, shank 184, ankle-sole 86, spacing 125 mm, foot 160 x 100 mm, about 22 kg."""
    m = load_robot("gorobot2")
    for side in ("l", "r"):
        leg = m.legs[side]
        assert leg.thigh_m == pytest.approx(0.220, abs=1e-12)
        assert leg.shank_m == pytest.approx(0.184, abs=1e-12)
        assert leg.ankle_to_sole_m == pytest.approx(0.086, abs=1e-12)
        assert leg.leg_length_m == pytest.approx(0.490, abs=1e-12)
        assert leg.sole_offset_m[0] == pytest.approx(0.010)  # ankle 10 mm behind the foot centre
    assert m.hip_spacing_m == pytest.approx(0.125) and m.ankle_spacing_m == pytest.approx(0.125)
    assert (m.foot_length_m, m.foot_width_m) == (0.160, 0.100)
    assert m.total_mass_kg == pytest.approx(22.0, abs=0.5)
    trunk = m.links[m.link_index("pelvis")]
    assert trunk.mass_kg == pytest.approx(14.0)
    assert m.joint_names == ROLES  # GOROBOT-II's URDF uses the role names


def test_ankle_range_is_the_papers_in_our_sign_convention() -> None:
    """Ankle pitch limits are the paper's [-20, +75] deg dorsiflexion-positive = [-75, +20] deg here."""
    m = load_robot("gorobot2")
    for side in ("l", "r"):
        i = ROLES.index(f"ankle_pitch_{side}")
        assert math.degrees(m.lower[i]) == pytest.approx(-75.0)
        assert math.degrees(m.upper[i]) == pytest.approx(20.0)


def test_limits_arrays_are_read_only_and_ordered() -> None:
    """Limits come in ROLES order, lower < upper, and cannot be modified."""
    m = load_robot("gorobot2")
    assert m.lower.shape == m.upper.shape == m.velocity.shape == m.effort.shape == (12,)
    assert np.all(m.lower < m.upper) and np.all(m.velocity > 0) and np.all(m.effort > 0)
    with pytest.raises(ValueError):
        m.lower[0] = 0.0


def test_inertias_are_those_of_the_shapes() -> None:
    """The thigh's inertia is a solid cylinder's and the trunk's a solid box's."""
    m = load_robot("gorobot2")
    th = m.links[m.link_index("thigh_l")]
    r, h = 0.030, 0.220
    assert th.inertia_kg_m2[0, 0] == pytest.approx(th.mass_kg * (3 * r**2 + h**2) / 12)
    assert th.inertia_kg_m2[2, 2] == pytest.approx(th.mass_kg * r**2 / 2)
    tr = m.links[m.link_index("pelvis")]
    assert tr.inertia_kg_m2[0, 0] == pytest.approx(14.0 * (0.26**2 + 0.30**2) / 12)
    for lk in m.links:
        if lk.name != m.base_link:
            assert lk.mass_kg > 0  # PyBullet needs a mass on every non-base link


def test_second_robot_loads_with_other_names_and_sizes() -> None:
    """minibot: other joint and link names mapped by its TOML, other sizes, same code."""
    m = load_robot("minibot")
    assert m.joint_name("hip_pitch_l") == "l_hip_y" and m.role_of("r_ankle_x") == "ankle_roll_r"
    assert not set(m.joint_names) & set(ROLES)
    assert m.legs["l"].thigh_m == pytest.approx(0.150) and m.legs["l"].shank_m == pytest.approx(0.140)
    assert m.legs["l"].ankle_to_sole_m == pytest.approx(0.050)
    np.testing.assert_allclose(m.legs["l"].hip_m, [-0.010, 0.045, -0.120], atol=1e-12)
    assert m.hip_spacing_m == pytest.approx(0.090)
    # a per-joint override in [limits.hip_roll_r]
    assert math.degrees(m.lower[ROLES.index("hip_roll_r")]) == pytest.approx(-20.0)
    assert math.degrees(m.lower[ROLES.index("hip_roll_l")]) == pytest.approx(-25.0)


def test_load_by_path(tmp_path: Path) -> None:
    """A robot can be loaded from a TOML path outside configs/robots."""
    toml, _ = _copy(tmp_path, "minibot")
    assert load_robot(toml).name == "minibot"
    assert load_robot(str(toml)).urdf_path == (tmp_path / "minibot.urdf").resolve()


def test_sha256_recorded() -> None:
    """The model carries both files' sha256 (the samples' metadata records them)."""
    m = load_robot("gorobot2")
    assert re.fullmatch(r"[0-9a-f]{64}", m.urdf_sha256) and re.fullmatch(r"[0-9a-f]{64}", m.toml_sha256)


def test_missing_robot_names_the_file() -> None:
    """An unknown robot name raises ConfigError naming the TOML it looked for."""
    with pytest.raises(ConfigError, match="nosuchbot.toml"):
        load_robot("nosuchbot")


def test_missing_urdf(tmp_path: Path) -> None:
    """A TOML pointing at a missing URDF raises ConfigError naming the urdf key."""
    toml, urdf = _copy(tmp_path)
    urdf.unlink()
    with pytest.raises(ConfigError) as exc:
        load_robot(toml)
    assert exc.value.key == "urdf"


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('hip_yaw_l = "hip_yaw_l"', 'hip_yaw_left = "hip_yaw_l"', "joints.hip_yaw_left"),  # unknown role
        ('knee_pitch_r = "knee_pitch_r"\n', "", "joints.knee_pitch_r"),  # missing role
        ('ankle_roll_l = "ankle_roll_l"', 'ankle_roll_l = "ankle_x_l"', "joints.ankle_roll_l"),  # no such joint
        ('lower_deg = -75.0', 'lower_deg = -70.0', "limits.ankle_pitch.lower_deg"),  # disagrees with URDF
        ('link = "foot_l"', 'link = "shank_l"', "soles.l.link"),  # sole not on the foot
        ('base_link = "pelvis"', 'base_link = "trunk"', "base_link"),
        ("[foot]\n", "[foot]\nlength_mm = 3\n", "foot.length_mm"),  # unknown key
        ("[soles.r]\n", "[soles.r]\nofset_m = [0, 0, 0]\n", "soles.r.ofset_m"),  # misspelt key
    ],
)
def test_bad_toml_names_the_key(tmp_path: Path, old: str, new: str, key: str) -> None:
    """Each broken TOML raises ConfigError whose key names the problem."""
    toml, _ = _copy(tmp_path)
    text = toml.read_text()
    assert old in text
    toml.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError) as exc:
        load_robot(toml)
    assert exc.value.key == key, str(exc.value)


def test_wrong_axis_is_rejected(tmp_path: Path) -> None:
    """A roll joint about -X (against the contracts' convention) raises ConfigError naming the joint."""
    toml, urdf = _copy(tmp_path)
    text = urdf.read_text()
    block = re.search(r'<joint name="hip_roll_l".*?</joint>', text, re.S)
    assert block is not None
    urdf.write_text(text.replace(block.group(0), re.sub(r'axis xyz="[^"]*"', 'axis xyz="-1 0 0"', block.group(0))))
    with pytest.raises(ConfigError, match="hip_roll_l") as exc:
        load_robot(toml)
    assert "axis" in exc.value.key


def test_bent_leg_at_zero_is_rejected(tmp_path: Path) -> None:
    """A knee placed forward of the hip (leg not straight at zero) is rejected: the IK assumes it."""
    toml, urdf = _copy(tmp_path)
    text = urdf.read_text()
    block = re.search(r'<joint name="knee_pitch_l".*?</joint>', text, re.S)
    assert block is not None
    urdf.write_text(text.replace(block.group(0), block.group(0).replace('xyz="0 0 -0.22"', 'xyz="0.02 0 -0.22"')))
    with pytest.raises(ConfigError, match="straight"):
        load_robot(toml)


def test_mass_far_from_nominal_is_rejected(tmp_path: Path) -> None:
    """A URDF whose masses do not add up to the TOML's nominal mass (within 10 %) is rejected."""
    toml, _ = _copy(tmp_path)
    toml.write_text(toml.read_text().replace("nominal_mass_kg = 22.0", "nominal_mass_kg = 30.0"))
    with pytest.raises(ConfigError) as exc:
        load_robot(toml)
    assert exc.value.key == "nominal_mass_kg"


def test_committed_urdfs_match_the_generator() -> None:
    """configs/robots/*.urdf are what pipeline.robot.urdfgen writes from the TOMLs (no hand edits)."""
    res = subprocess.run([sys.executable, "-m", "pipeline.robot.urdfgen", "--check"], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
