"""The retarget stage end to end: constraints recomputed from the stored sample with the robot FK, the
output contract, the CLI, unusable trials; on the example walk and on a synthetic capture's truth."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.errors import TrialUnusable
from pipeline.io.artifacts import read_parquet, sha256_file, write_json, write_parquet
from pipeline.retarget import balance
from pipeline.retarget.example import example_kinematics
from pipeline.retarget.plan import RetargetConfig, retarget
from pipeline.retarget.plots import human_vs_robot_angles
from pipeline.robot import kinematics as kin
from pipeline.robot.model import load_robot

ROOT = Path(__file__).resolve().parent.parent
FAST = {"fit_compare": False, "n_accel_steps": 1, "n_decel_steps": 1, "hold_s": 0.5, "squat_s": 1.0,
        "n_steady_cycles": 1, "control_rate_hz": 500.0}


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return load_robot("gorobot2")


@pytest.fixture(scope="module")
def example_sample(model):  # type: ignore[no-untyped-def]
    df, info = example_kinematics(n_cycles=2, rate_hz=100.0)
    cfg = dataclasses.replace(RetargetConfig(), **FAST)
    return df, info, retarget(df, info, model, cfg, trial="example")


def recompute_constraints(frame: pd.DataFrame, model) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """The done-when figures, from the stored columns only, with the robot FK (independent of checks.py)."""
    t = frame["time_s"].to_numpy()
    q = frame[list(model.joint_names)].to_numpy()
    pelvis = frame[["pelvis_x_m", "pelvis_y_m", "pelvis_z_m"]].to_numpy()
    support = frame["support"].to_numpy().astype(str)
    contact = {"l": np.isin(support, ("double", "left")), "r": np.isin(support, ("double", "right"))}
    soles = kin.sole_poses(model, q, base_pos=pelvis)
    tilt, lowest = 0.0, np.inf
    for s in "lr":
        rot = soles[s].rot[contact[s]]
        tilt = max(tilt, float(np.degrees(np.abs(np.arcsin(np.clip(rot[:, 0, 2], -1, 1)))).max()),
                   float(np.degrees(np.abs(np.arcsin(np.clip(rot[:, 1, 2], -1, 1)))).max()))
        corners = np.array([[sx * model.foot_length_m / 2, sy * model.foot_width_m / 2, 0.0]
                            for sx in (-1, 1) for sy in (-1, 1)])
        world = np.einsum("nij,kj->nki", soles[s].rot, corners) + soles[s].pos[:, None, :]
        lowest = min(lowest, float(world[..., 2].min()))
    margin = balance.support_margins_of_soles(frame[["zmp_x_m", "zmp_y_m"]].to_numpy(), soles, contact,
                                              model.foot_length_m, model.foot_width_m)
    vel = np.gradient(q, t, axis=0)
    return {
        "angle_violations": int(((q < model.lower) | (q > model.upper)).sum()),
        "velocity_violations": int((np.abs(vel) > model.velocity).sum()),
        "max_tilt_deg": tilt,
        "min_zmp_margin_m": float(margin.min()),
        "lowest_foot_m": lowest,
    }


def assert_walkable(frame: pd.DataFrame, model) -> dict[str, float]:  # type: ignore[no-untyped-def]
    got = recompute_constraints(frame, model)
    assert got["angle_violations"] == 0, got
    assert got["velocity_violations"] == 0, got
    assert got["max_tilt_deg"] < 0.5, got
    assert got["min_zmp_margin_m"] >= 0.010, got
    assert got["lowest_foot_m"] >= -0.001, got
    return got


def test_example_sample_is_walkable(example_sample, model) -> None:  # type: ignore[no-untyped-def]
    """Recomputed from the stored trajectory with FK: no limit violations, soles flat in contact, ZMP
    10 mm inside the support polygon, no foot below the floor; and checks.py agrees."""
    _, _, sample = example_sample
    assert_walkable(sample.frame, model)
    assert sample.meta["checks"]["passed"], sample.meta["checks"]["reasons"]


def test_sample_contract(example_sample, model) -> None:  # type: ignore[no-untyped-def]
    """Columns, phases in order, support labels, robot parameters within the configured limits."""
    _, _, sample = example_sample
    f = sample.frame
    for col in ["time_s", *model.joint_names, "phase", "support", "com_x_m", "com_y_m", "com_z_m", "zmp_x_m",
                "zmp_y_m", "sole_l_x_m", "sole_l_y_m", "sole_l_z_m", "sole_r_x_m", "sole_r_y_m", "sole_r_z_m"]:
        assert col in f.columns
    assert np.allclose(np.diff(f["time_s"]), 1 / 500.0)
    phases = list(dict.fromkeys(f["phase"]))
    assert phases == ["squat", "accelerate", "steady", "decelerate", "stand"]
    assert set(f["support"]) == {"double", "left", "right"}
    p = sample.meta["params"]
    cfg = RetargetConfig()
    assert p["step_length_m"] <= cfg.max_step_length_m + 1e-9
    assert p["period_s"] >= cfg.min_period_s - 1e-6 and p["speed_mps"] <= cfg.max_speed_mps * 1.05
    assert sample.meta["scaling"]["time"]["stretch"] > 1.0  # a normal-speed person is far too fast
    assert sample.meta["fit"]["stored"] in ("sines", "smoothed")
    # standing straight-ish at both ends, squatted in between
    assert f["pelvis_z_m"].iloc[0] > f["pelvis_z_m"][f["phase"] == "steady"].max()


def test_human_vs_robot_angles_are_aligned(example_sample, model) -> None:  # type: ignore[no-untyped-def]
    """Fig. 7 data: the robot's steady joint angles beside the person's on the person's time axis."""
    kin_df, _, sample = example_sample
    fig = human_vs_robot_angles(sample.frame, sample.meta, kin_df, model)
    assert {"time_human_s", "time_robot_s", "human_knee_pitch_l", "robot_knee_pitch_l"} <= set(fig.columns)
    span = sample.meta["scaling"]["steady_human_span_s"]
    assert fig["time_human_s"].min() >= span[0] - 1e-9 and fig["time_human_s"].max() <= span[1] + 1e-9
    # knee flexion of both peaks during the swing: the curves are correlated
    r = np.corrcoef(fig["human_knee_pitch_l"], fig["robot_knee_pitch_l"])[0, 1]
    assert r > 0.3


def _fast_config(tmp_path: Path) -> Path:
    text = (ROOT / "configs" / "pipeline.toml").read_text()
    for key, value in FAST.items():
        v = "false" if value is False else str(value)
        text, n = re.subn(rf"(?m)^({key}\s*=\s*)\S+", rf"\g<1>{v}", text, count=1)
        assert n == 1, key
    p = tmp_path / "pipeline.toml"
    p.write_text(text)
    return p


def test_cli_writes_a_sample_and_refuses_an_unusable_trial(tmp_path: Path) -> None:
    """`walklib retarget` writes the sample with its metadata (the same bytes twice); a trial without a
    gait cycle gives a one-line error, exit code 1 and no file."""
    df, info = example_kinematics(n_cycles=1, rate_hz=100.0)
    src = tmp_path / "kin" / "walk.parquet"
    write_parquet(df, src, {})
    write_json(info, src.with_suffix(".json"))
    out = tmp_path / "samples" / "walk.parquet"
    cfg = _fast_config(tmp_path)
    r = CliRunner().invoke(main, ["retarget", str(src), "-o", str(out), "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    frame, meta = read_parquet(out)
    assert meta["source_trial"] == "walk" and meta["source_sha256"] == sha256_file(src)
    assert meta["robot"]["name"] == "gorobot2" and len(meta["robot"]["urdf_sha256"]) == 64
    assert meta["checks"]["passed"] and meta["body"] == info["body"]
    assert {"sines", "fourier", "gaussian"} >= set(next(iter(meta["fit"]["table"].values())))
    assert meta["provenance"]["stage"] == "retarget"
    again = tmp_path / "samples" / "again" / "walk.parquet"
    r = CliRunner().invoke(main, ["retarget", str(src), "-o", str(again), "--config", str(cfg)])
    assert r.exit_code == 0 and sha256_file(again) == sha256_file(out)  # deterministic bytes

    short, sinfo = example_kinematics(n_cycles=0, rate_hz=100.0)
    short["contact_r"] = True  # the right foot never lifts: no gait cycle at all
    bad = tmp_path / "kin" / "short.parquet"
    write_parquet(short, bad, {})
    write_json(sinfo, bad.with_suffix(".json"))
    out2 = tmp_path / "samples" / "short.parquet"
    r = CliRunner().invoke(main, ["retarget", str(bad), "-o", str(out2), "--config", str(cfg)])
    assert r.exit_code == 1
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "steady gait cycles" in errors[0] and "Traceback" not in r.output
    assert not out2.exists()


def test_missing_body_is_unusable(model) -> None:  # type: ignore[no-untyped-def]
    """A kinematics JSON without the body geometry cannot be scaled: TrialUnusable names the key."""
    df, info = example_kinematics(n_cycles=1, rate_hz=100.0)
    info["body"].pop("ankle_height_m")
    with pytest.raises(TrialUnusable, match="ankle_height_m"):
        retarget(df, info, model, dataclasses.replace(RetargetConfig(), **FAST), trial="x")


def test_synthetic_truth_is_walkable(model) -> None:  # type: ignore[no-untyped-def]
    """A synthetic capture's ground truth (the paper's slow walk) retargets to a walkable sample."""
    from pipeline.io.artifacts import read_json

    src = ROOT / "raw" / "p175_paper.truth.parquet"
    if not src.exists():
        pytest.skip("raw/p175_paper.truth.parquet not generated yet")
    df, _ = read_parquet(src)
    info = read_json(src.with_name("p175_paper.truth.json"))
    sample = retarget(df, info, model, dataclasses.replace(RetargetConfig(), **FAST), trial="p175_paper")
    assert_walkable(sample.frame, model)
    # the paper's person walks at about the robot's paper speed: no extra time stretch needed
    assert sample.meta["scaling"]["time"]["stretch"] == pytest.approx(1.0)


def test_a_second_robot_needs_no_code(tmp_path: Path) -> None:
    """The same stage makes a walkable sample for a differently sized robot (configs/robots/minibot.*),
    its joint columns named by that robot's URDF."""
    mini = load_robot("minibot")
    df, info = example_kinematics(n_cycles=1, rate_hz=100.0)
    sample = retarget(df, info, mini, dataclasses.replace(RetargetConfig(), **FAST), trial="mini")
    assert set(mini.joint_names) <= set(sample.frame.columns)
    assert_walkable(sample.frame, mini)
    assert sample.meta["params"]["step_length_m"] <= RetargetConfig().max_step_leg_ratio * mini.legs["l"].leg_length_m + 1e-9


def test_fig7_png(example_sample, model, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The Fig. 7 PNG writer draws person vs robot joint angles into a PNG file."""
    from pipeline.retarget.plots import write_angles_png

    kin_df, _, sample = example_sample
    out = tmp_path / "fig7.png"
    write_angles_png(human_vs_robot_angles(sample.frame, sample.meta, kin_df, model), out, title="example")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fast_swings_are_lengthened_before_balance(model) -> None:  # type: ignore[no-untyped-def]
    """A walk near the robot's top speed gets swings slow enough for the joint velocity limits before
    preview control (their time taken from the double support), so no local time stretch is needed
    afterwards and the planned ZMP stays 10 mm inside (the local stretch had left it at 4.5 mm)."""
    df, info = example_kinematics(n_cycles=2, rate_hz=100.0)
    fast = dict(FAST, max_speed_mps=0.22, min_period_s=1.4, max_step_length_m=0.34, max_step_leg_ratio=0.70)
    sample = retarget(df, info, model, dataclasses.replace(RetargetConfig(), **fast), trial="fast")
    got = assert_walkable(sample.frame, model)
    assert sample.meta["scaling"]["time"]["swing_stretch"] > 1.05, sample.meta["scaling"]["time"]
    assert sample.meta["limits"]["velocity_time_stretch"] < 1.05
    assert got["min_zmp_margin_m"] >= 0.010
    p = sample.meta["params"]
    assert p["speed_mps"] > 0.15, p  # still fast: the lengthened swings ate into the double support
    assert p["double_support_s"] >= 2 * RetargetConfig().min_double_support_s - 1e-6
