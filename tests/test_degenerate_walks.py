"""Degenerate walks: standing still, one step, walking backwards, turning on the spot, a missing leg, a capture
shorter than one gait cycle. Each stops at a stage with a one-line error, or carries its trouble as a trust
flag / warning, and never yields a sample that the library would take by accident.

Captures are short synthetic ones (``walklib synth`` at 30 Hz) edited in tmp_path; the chain is run through
the CLI and stops at the first stage that refuses.
"""

from __future__ import annotations

import gzip
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.io.artifacts import read_parquet

RATE_HZ = 30.0
LEFT_LEG_LEDS = (5, 7, 9, 11, 13, 15, 17, 19)  # hip_l thigh_l knee_lat_l shank_l ankle_lat_l heel_l toe_l meta5_l
STAGES = (("ingest", "ingested", ".parquet"), ("clean", "tracks", ".parquet"),
          ("kinematics", "kinematics", ".parquet"), ("retarget", "samples", ".parquet"))


def _synth(path: Path, *args: str) -> Path:
    res = CliRunner().invoke(main, ["synth", "-o", str(path), "--rate-hz", str(RATE_HZ), "--occlusion", "none",
                                    "--seed", "4", *args])
    assert res.exit_code == 0, res.output
    return path


def _read_wide(path: Path) -> pd.DataFrame:
    return pd.read_csv(io.BytesIO(gzip.decompress(path.read_bytes())))


def _write_wide(df: pd.DataFrame, path: Path) -> Path:
    path.write_bytes(gzip.compress(df.to_csv(index=False, float_format="%.3f").encode(), mtime=0))
    return path


def _xyz_cols(df: pd.DataFrame, axis: str) -> list[str]:
    return [c for c in df.columns if c.endswith(f"_{axis}")]


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _synth(tmp_path_factory.mktemp("walk") / "walk.csv.gz")


def make_standing(walk: Path, out: Path) -> Path:
    """The first (standing) frame held for 4 s, with 1 mm noise."""
    df = _read_wide(walk)
    n = int(4 * RATE_HZ)
    rng = np.random.default_rng(0)
    st = pd.DataFrame(np.repeat(df.iloc[[0]].to_numpy(), n, axis=0), columns=df.columns)
    st["frame"] = np.arange(n)
    st["time_s"] = np.arange(n) / RATE_HZ
    for a in "xyz":
        cols = _xyz_cols(st, a)
        st[cols] = st[cols].to_numpy() + rng.normal(0, 1.0, (n, len(cols)))
    return _write_wide(st, out)


def make_backwards(walk: Path, out: Path) -> Path:
    """The walk played in reverse: the person moves backwards, facing the other way of travel."""
    df = _read_wide(walk)
    rev = df.iloc[::-1].reset_index(drop=True)
    rev["frame"] = df["frame"].to_numpy()
    rev["time_s"] = df["time_s"].to_numpy()
    return _write_wide(rev, out)


def make_turning_on_spot(walk: Path, out: Path) -> Path:
    """Standing, then spinning about the vertical (PhaseSpace +Y) through the pelvis, 90 deg/s for 4 s."""
    df = _read_wide(walk)
    n = int(4 * RATE_HZ)
    base = df.iloc[0]
    cx = float(np.mean([base[f"{i}_x"] for i in range(5)]))
    cz = float(np.mean([base[f"{i}_z"] for i in range(5)]))
    st = pd.DataFrame(np.repeat(df.iloc[[0]].to_numpy(), n, axis=0), columns=df.columns)
    st["frame"] = np.arange(n)
    st["time_s"] = np.arange(n) / RATE_HZ
    ang = np.deg2rad(90.0) * st["time_s"].to_numpy()
    for led in sorted({int(c.split("_")[0]) for c in _xyz_cols(df, "x")}):
        x, z = st[f"{led}_x"].to_numpy() - cx, st[f"{led}_z"].to_numpy() - cz
        st[f"{led}_x"] = cx + np.cos(ang) * x - np.sin(ang) * z
        st[f"{led}_z"] = cz + np.sin(ang) * x + np.cos(ang) * z
    return _write_wide(st, out)


def make_missing_leg(walk: Path, out: Path) -> Path:
    """The left leg's LED columns dropped (a loose cable: the logger never wrote them)."""
    df = _read_wide(walk)
    drop = [c for c in df.columns if c.split("_")[0].isdigit() and int(c.split("_")[0]) in LEFT_LEG_LEDS]
    return _write_wide(df.drop(columns=drop), out)


def make_short(walk: Path, out: Path) -> Path:
    """The middle 0.8 s of the walk: less than one gait cycle."""
    df = _read_wide(walk)
    mid = len(df) // 2
    cut = df.iloc[mid: mid + int(0.8 * RATE_HZ)].reset_index(drop=True)
    cut["frame"] = np.arange(len(cut))
    cut["time_s"] = np.arange(len(cut)) / RATE_HZ
    return _write_wide(cut, out)


def run_chain(capture: Path, work: Path) -> dict[str, object]:
    """Run ingest -> retarget until a stage fails; what each stage said and where it stopped."""
    runner = CliRunner()
    src = capture
    said: dict[str, str] = {}
    tid = capture.name.split(".")[0]
    for stage, folder, suffix in STAGES:
        dst = work / folder / f"{tid}{suffix}"
        res = runner.invoke(main, [stage, str(src), "-o", str(dst)])
        said[stage] = res.output
        if res.exit_code != 0:
            assert "Traceback" not in res.output and "internal error" not in res.output, res.output
            errors = [ln for ln in res.output.splitlines() if ln.lower().startswith("error")]
            assert len(errors) == 1, res.output
            assert not dst.exists()
            return {"stopped": stage, "error": errors[0], "said": said, "last": src}
        src = dst
    return {"stopped": None, "error": None, "said": said, "last": src}


def _kinematics_json(work: Path, tid: str) -> dict:
    return json.loads((work / "kinematics" / f"{tid}.json").read_text())


def _untrusted(info: dict) -> set[str]:
    return {k for k, v in info.get("trust", {}).items() if v is not True}


def _sample_is_not_clean(sample: Path) -> bool:
    """A sample that reached retarget must carry its trouble: checks failed, or warnings / untrusted params."""
    _, meta = read_parquet(sample)
    checks = meta.get("checks") or {}
    return checks.get("passed") is False or bool(meta.get("warnings")) or bool(meta.get("untrusted"))


def make_one_step(walk: Path, out: Path) -> Path:
    """A person who starts, takes about one step and stops (synth speed profile)."""
    return _synth(out, "--speed-profile", "0:0.6,1.6:0")


CASES = {
    "one_step": make_one_step,
    "standing": make_standing,
    "backwards": make_backwards,
    "turning": make_turning_on_spot,
    "missing_leg": make_missing_leg,
    "short": make_short,
}


# where each case is refused and what the one line says (measured; a change here is a change of behaviour)
EXPECTED = {
    "one_step": ("retarget", "no measured double support"),
    "standing": ("retarget", "steady gait cycles"),
    # gait events of a reversed walk depend on the event detector: no steady cycle, or no forward step
    "backwards": ("retarget", ("steady gait cycles", "no walk", "steps go backwards")),
    "turning": ("retarget", "steady gait cycles"),
    "missing_leg": ("kinematics", "missing throughout"),
    "short": ("retarget", "steady gait cycles"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_degenerate_walk_gets_a_clear_verdict(case: str, walk: Path, tmp_path: Path) -> None:
    """Each degenerate capture stops with one error line naming the trial and the reason, its kinematics
    (when it got there) flags the walking parameters as untrusted; a sample, if any, is never a clean one."""
    capture = CASES[case](walk, tmp_path / f"{case}.csv.gz")
    out = run_chain(capture, tmp_path / "p")
    stage, why = EXPECTED[case]
    if out["stopped"] is not None:
        assert (out["stopped"], case) == (stage, case), out["said"]
        whys = (why,) if isinstance(why, str) else why
        assert any(w in str(out["error"]) for w in whys) and case in str(out["error"]), out["error"]
        if stage == "retarget" and case != "backwards":
            # no complete gait cycle: kinematics said so in its trust flags before retarget refused
            assert {"step_length_m", "stride_time_s", "speed_mps"} <= _untrusted(_kinematics_json(tmp_path / "p", case))
        return
    info = _kinematics_json(tmp_path / "p", case)
    assert _untrusted(info) or "warning" in str(out["said"]["kinematics"]), out["said"]
    assert _sample_is_not_clean(Path(str(out["last"]))), out["said"]
