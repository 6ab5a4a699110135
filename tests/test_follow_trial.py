"""Tests of the follow trial (pipeline.follow.trial, walklib follow): CLI errors, and a short closed loop
when a library is at hand (processed/library, or the folder named by WALKLIB_TEST_LIBRARY)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import main

ROOT = Path(__file__).resolve().parent.parent
LIBRARY = Path(os.environ.get("WALKLIB_TEST_LIBRARY", ROOT / "processed" / "library"))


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


@pytest.mark.skipif(not (LIBRARY / "index.parquet").exists(), reason=f"no library at {LIBRARY}")
def test_short_follow_trial_writes_outputs(tmp_path: Path) -> None:
    """A 25 s closed loop: the robot waits for the first cycle, starts, does not fall; log and summary written."""
    out = tmp_path / "t"
    res = CliRunner().invoke(main, ["follow", str(ROOT / "raw/follow/p180_v020.csv.gz"), "--library", str(LIBRARY),
                                    "-o", str(out), "--max-duration-s", "25"])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert not s["fell"]
    assert s["n_decisions"] >= 1 and any("first cycle measured" in e["event"] for e in s["events"])
    log = pd.read_parquet(out / "log.parquet")
    assert list(log.columns) == ["time_s", "person_x_m", "robot_x_m", "error_mm", "sample_id", "event"]
    assert log["time_s"].is_monotonic_increasing and (out / "error.png").stat().st_size > 1000
    # the robot's position is the simulated base: it moves once walking starts
    assert log["robot_x_m"].iloc[-1] > log["robot_x_m"].iloc[0] + 0.05
