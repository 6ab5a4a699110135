"""Tests of the follow trial (pipeline.follow.trial, walklib follow): CLI errors, and short closed loops on a
small library this module builds itself through the real stages (synth -> ingest -> clean -> kinematics ->
retarget -> verify -> library; about a minute), so the closed loop runs on a clean clone too."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _invoke(args: list[str]) -> str:
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, f"walklib {' '.join(args)}: {res.output}"
    return res.output


@pytest.fixture(scope="module")
def small_library(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(library folder, config) of two verified samples (people walking 0.22 and 0.25 m/s: robot ~0.15-0.17
    m/s, short samples), verified at friction 0.8 only to keep the build short."""
    d = tmp_path_factory.mktemp("follow_lib")
    cfg_text = (ROOT / "configs/pipeline.toml").read_text()
    assert "frictions = [0.8, 0.3]" in cfg_text
    cfg = d / "pipeline.toml"
    cfg.write_text(cfg_text.replace("frictions = [0.8, 0.3]", "frictions = [0.8]"))
    c = ["--config", str(cfg)]
    for name, h, v, seed in (("q170_v022", 1.70, 0.22, 71), ("q180_v025", 1.80, 0.25, 72)):
        raw = d / "raw" / f"{name}.csv.gz"
        raw.parent.mkdir(exist_ok=True)
        _invoke(["synth", "-o", str(raw), "--height-m", str(h), "--speed-mps", str(v), "--rate-hz", "120",
                 "--seed", str(seed), "--occlusion", "none", *c])
        chain = [("ingest", raw, d / "ingested"), ("clean", d / "ingested" / f"{name}.parquet", d / "tracks"),
                 ("kinematics", d / "tracks" / f"{name}.parquet", d / "kinematics"),
                 ("retarget", d / "kinematics" / f"{name}.parquet", d / "samples")]
        for stage, src, out in chain:
            out.mkdir(exist_ok=True)
            _invoke([stage, str(src), "-o", str(out / f"{name}.parquet"), *c])
    (d / "verified").mkdir()
    _invoke(["verify", str(d / "samples"), "-o", str(d / "verified"), "-j", "2", *c])
    _invoke(["library", str(d / "verified"), "-o", str(d / "library"), *c])
    return d / "library", cfg


def test_follow_cli_bad_library_is_one_line(tmp_path: Path) -> None:
    """A folder that is not a library is refused with one line naming it; nothing is written."""
    bad = tmp_path / "nolib"
    bad.mkdir()
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["follow", str(ROOT / "raw/follow/p180_v020.csv.gz"), "--library", str(bad),
                                    "-o", str(out)])
    assert res.exit_code != 0
    assert "not a walklib library" in res.output and "Traceback" not in res.output
    assert not out.exists()


def test_short_follow_trial_writes_outputs(tmp_path: Path, small_library: tuple[Path, Path]) -> None:
    """A 25 s closed loop: the robot waits for the first cycle, starts, does not fall; log and summary written."""
    lib, cfg = small_library
    out = tmp_path / "t"
    res = CliRunner().invoke(main, ["follow", str(ROOT / "raw/follow/p180_v020.csv.gz"), "--library", str(lib),
                                    "-o", str(out), "--max-duration-s", "25", "--config", str(cfg)])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert not s["fell"]
    assert s["n_decisions"] >= 1 and any("first cycle measured" in e["event"] for e in s["events"])
    log = pd.read_parquet(out / "log.parquet")
    assert list(log.columns[:6]) == ["time_s", "person_x_m", "robot_x_m", "error_mm", "sample_id", "event"]
    # the robot's pose for the recordings: base y/z and every joint's measured angle
    from pipeline.robot.model import load_robot

    joints = list(load_robot("gorobot2").joint_names)
    assert list(log.columns[6:]) == ["robot_y_m", "robot_z_m", *joints]
    assert log[joints].notna().all().all() and (log[joints].abs().max(axis=None) < 3.2)
    assert log["robot_z_m"].between(0.2, 1.0).all()
    assert log["time_s"].is_monotonic_increasing and (out / "error.png").stat().st_size > 1000
    # the robot's position is the simulated base: it moves once walking starts
    assert log["robot_x_m"].iloc[-1] > log["robot_x_m"].iloc[0] + 0.05
    # the first decision uses a full stride, not the half stride of the person's first swing from standing
    # (that one measured 0.046 m/s here; the next, still accelerating, 0.13 of the steady 0.20 m/s)
    truth = json.loads((ROOT / "raw/follow/p180_v020.truth.json").read_text())
    first = s["decisions"][0]
    assert 0.5 * truth["speed_mps"] < first["person_speed_mps"] < 1.1 * truth["speed_mps"]
    # the person (0.20 m/s) is faster than both samples: saturated high, and said so
    assert max(s["library_speed_range_mps"]) < truth["speed_mps"]
    assert s["saturated"] and s["saturated_high_decisions"] >= 1
