"""The kinematics stage end to end: synthetic truth, the CLI contract, trust, and real walking trials."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.kinematics import align_to_truth
from pipeline.cli import main
from pipeline.config import DEFAULT_CONFIG, load_section
from pipeline.errors import ConfigError, TrialUnusable
from pipeline.io.artifacts import read_parquet, sha256_file, write_parquet
from pipeline.kinematics import BODY_KEYS, PARAMETER_KEYS, KinematicsConfig, column_order, compute_kinematics

PITCH = ("hip_pitch", "knee_pitch", "ankle_pitch")
ROLL_YAW = ("hip_yaw", "hip_roll", "ankle_roll")


def _synth(folder: Path, name: str, **over: Any) -> Path:
    """A synthetic capture -> ingest -> clean; returns the tracks path (truth files beside the capture)."""
    from pipeline.capture.synth import SynthConfig
    from pipeline.commands.clean import clean_file
    from pipeline.commands.ingest import ingest_file
    from pipeline.commands.synth import write_capture

    try:
        base = load_section(DEFAULT_CONFIG, "synth", SynthConfig)
    except ConfigError:  # the [synth] table mid-edit by its owner: the model's own defaults
        base = SynthConfig()
    cfg = dataclasses.replace(base, **over)
    raw = folder / f"{name}.csv.gz"
    write_capture(cfg, [], raw, "test")
    ingest_file(raw, folder / f"{name}.ingested.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
    tracks = folder / "tracks" / f"{name}.parquet"
    clean_file(folder / f"{name}.ingested.parquet", tracks, config_path=DEFAULT_CONFIG)
    return tracks


@pytest.fixture(scope="module")
def synth_walk(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 1.2 m/s synthetic walk at 120 Hz, 1 mm noise, low occlusion, through the kinematics CLI."""
    folder = tmp_path_factory.mktemp("synth")
    tracks = _synth(folder, "walk", rate_hz=120.0, noise_mm=1.0, occlusion="low", seed=3)
    out = folder / "kin" / "walk.parquet"
    result = CliRunner().invoke(main, ["kinematics", str(tracks), "-o", str(out)])
    assert result.exit_code == 0, result.output
    frame, meta = read_parquet(out)
    truth, _ = read_parquet(folder / "walk.truth.parquet")
    truth = truth.astype({c: float for c in truth.columns if truth[c].dtype.kind == "f"})
    aligned, heading_err = align_to_truth(frame, truth)
    assert abs(heading_err) < 1.0  # ingest's walking direction
    return {"folder": folder, "tracks": tracks, "out": out, "frame": aligned, "raw_frame": frame, "meta": meta,
            "summary": json.loads((folder / "kin" / "walk.json").read_text()),
            "truth": truth,
            "truth_json": json.loads((folder / "walk.truth.json").read_text()), "stderr": result.output}


def test_output_contract(synth_walk: dict[str, Any]) -> None:
    """The Parquet has the contract's columns in order; the JSON has every contract key and provenance."""
    assert list(synth_walk["raw_frame"].columns) == column_order()
    assert synth_walk["raw_frame"]["contact_l"].dtype == bool
    s = synth_walk["summary"]
    for key in (*PARAMETER_KEYS, "events", "steps", "body", "methods", "spread", "trust", "provenance"):
        assert key in s, key
    assert set(BODY_KEYS) <= set(s["body"])
    assert s["provenance"]["stage"] == "kinematics"
    assert {"side", "kind", "time_s"} == set(s["events"][0])
    assert synth_walk["meta"]["provenance"]["inputs"]["tracks"]["file"] == "walk.parquet"


def test_joint_centres_against_truth(synth_walk: dict[str, Any]) -> None:
    """Default methods at 1 mm noise: hip < 10 mm, knee and ankle < 5 mm RMS (the issue's targets)."""
    f, t = synth_walk["frame"], synth_walk["truth"]
    limits = {"hip": 10.0, "knee": 5.0, "ankle": 5.0}
    for joint, lim in limits.items():
        for s in "lr":
            cols = [f"{joint}_centre_{s}_{a}" for a in "xyz"]
            rms = 1000 * np.sqrt(np.nanmean(np.sum((f[cols].to_numpy() - t[cols].to_numpy()) ** 2, axis=1)))
            assert rms < lim, (joint, s, rms)


def test_joint_angles_against_truth(synth_walk: dict[str, Any]) -> None:
    """RMS angle error < 2 deg for pitch angles, < 3 deg for roll and yaw (the issue's targets)."""
    f, t = synth_walk["frame"], synth_walk["truth"]
    for s in "lr":
        for a in (*PITCH, *ROLL_YAW):
            rms = np.degrees(np.sqrt(np.nanmean((f[f"{a}_{s}"] - t[f"{a}_{s}"]) ** 2)))
            assert rms < (2.0 if a in PITCH else 3.0), (a, s, rms)
    for a in ("pelvis_yaw", "pelvis_roll", "pelvis_pitch"):
        assert np.degrees(np.sqrt(np.nanmean((f[a] - t[a]) ** 2))) < 1.0, a


def test_walking_parameters_against_truth(synth_walk: dict[str, Any]) -> None:
    """Step length, stride time and speed within 3 %, body lengths within 3 % (hip spacing 12 mm: twice
    the hip target's lateral share), events of the steady
    strides within 60 ms (gait initiation from standing is not held to it)."""
    s, tj = synth_walk["summary"], synth_walk["truth_json"]
    for key in ("step_length_m", "stride_time_s", "speed_mps"):
        assert s[key] == pytest.approx(tj[key], rel=0.03), key
    assert s["step_height_m"] == pytest.approx(tj["step_height_m"], abs=0.015)
    for key in ("thigh_length_m", "shank_length_m", "leg_length_m", "height_m", "ankle_height_m"):
        assert s["body"][key] == pytest.approx(tj["body"][key], rel=0.03), key
    assert s["body"]["hip_spacing_m"] == pytest.approx(tj["body"]["hip_spacing_m"], abs=0.012)
    assert s["body"]["ankle_spacing_m"] == pytest.approx(tj["body"]["ankle_spacing_m"], abs=0.012)
    steady = [st for st in tj["steps"] if st["steady"]]
    t0, t1 = min(st["start_s"] for st in steady), max(st["end_s"] for st in steady)
    for ref in tj["events"]:
        if not t0 <= ref["time_s"] <= t1:
            continue
        mine = [e["time_s"] for e in s["events"] if e["side"] == ref["side"] and e["kind"] == ref["kind"]]
        assert min(abs(m - ref["time_s"]) for m in mine) < 0.06, ref
    # contact agrees with truth on almost every frame
    for side in "lr":
        agree = np.mean(synth_walk["frame"][f"contact_{side}"].to_numpy() == synth_walk["truth"][f"contact_{side}"].to_numpy())
        assert agree > 0.9


def test_sole_centres_against_truth(synth_walk: dict[str, Any]) -> None:
    """The sole centre (under the ankle) follows the truth within 10 mm RMS."""
    f, t = synth_walk["frame"], synth_walk["truth"]
    for s in "lr":
        cols = [f"sole_{s}_{a}" for a in "xyz"]
        rms = 1000 * np.sqrt(np.nanmean(np.sum((f[cols].to_numpy() - t[cols].to_numpy()) ** 2, axis=1)))
        assert rms < 10.0, (s, rms)


def test_deterministic_and_idempotent(synth_walk: dict[str, Any], tmp_path: Path) -> None:
    """Running the stage again gives byte-identical Parquet and JSON."""
    out = tmp_path / "walk.parquet"
    result = CliRunner().invoke(main, ["kinematics", str(synth_walk["tracks"]), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert sha256_file(out) == sha256_file(synth_walk["out"])
    assert sha256_file(tmp_path / "walk.json") == sha256_file(synth_walk["out"].with_suffix(".json"))


def test_too_few_steps_are_not_trusted(synth_walk: dict[str, Any], tmp_path: Path) -> None:
    """A trial cut to its first 2.2 s says its parameters cannot be trusted, with nulls and a warning."""
    df, meta = read_parquet(synth_walk["tracks"])
    short = tmp_path / "short.parquet"
    write_parquet(df[df["time_s"] < 2.2].reset_index(drop=True), short, meta)
    out = tmp_path / "k" / "short.parquet"
    result = CliRunner().invoke(main, ["kinematics", str(short), "-o", str(out)])
    assert result.exit_code == 0, result.output
    s = json.loads((tmp_path / "k" / "short.json").read_text())
    assert s["speed_mps"] is None and "too few" in s["trust"]["speed_mps"]
    assert "warning: " in result.output and "not trusted" in result.output


def test_ingest_turning_flag_alone_does_not_withhold(synth_walk: dict[str, Any]) -> None:
    """The steps decide, not ingest's flag: a straight walk flagged turning (a turn on the spot would do
    that) is one straight stretch of the whole trial, trusted, and the command line says why."""
    df, meta = read_parquet(synth_walk["tracks"])
    cfg = load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig)
    plain = compute_kinematics(df, meta, cfg, trial="t")
    res = compute_kinematics(df, {**meta, "turning": True, "turning_deg": 90.0}, cfg, trial="t")
    assert res.summary["straight"]["whole_trial"] and res.summary["straight"]["ingest_turning_deg"] == 90.0
    assert res.summary["speed_mps"] == plain.summary["speed_mps"] and res.summary["trust"]["speed_mps"] is True
    assert any("ingest found the walking direction spanning 90 deg" in w for w in res.warnings)


def test_heel_missing_throughout_is_said(synth_walk: dict[str, Any]) -> None:
    """Without the left heel marker the events come from the toe alone, and trust says so."""
    df, meta = read_parquet(synth_walk["tracks"])
    df = df.drop(columns=[c for c in df.columns if c.startswith("heel_l_")])
    cfg = load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig)
    res = compute_kinematics(df, meta, cfg, trial="t")
    assert "heel_l missing throughout" in res.summary["trust"]["events"]
    assert any(e["side"] == "l" for e in res.summary["events"])


def test_missing_pelvis_is_one_line_error(synth_walk: dict[str, Any], tmp_path: Path) -> None:
    """Tracks without the ASIS markers: one error line naming the marker, exit 1, no output file."""
    df, meta = read_parquet(synth_walk["tracks"])
    bad = tmp_path / "nopelvis.parquet"
    write_parquet(df.drop(columns=[c for c in df.columns if c.startswith("asis_l")]), bad, meta)
    out = tmp_path / "k" / "nopelvis.parquet"
    result = CliRunner().invoke(main, ["kinematics", str(bad), "-o", str(out)])
    assert result.exit_code == 1
    assert "asis_l" in result.output and "Traceback" not in result.output
    assert not out.exists()


def test_marker_missing_throughout_raises() -> None:
    """The library raises TrialUnusable (not a plausible number) when the shoes are missing."""
    t = np.arange(0, 2, 0.01)
    df = pd.DataFrame({"time_s": t})
    rng = np.random.default_rng(0)
    for m, p in {"asis_l": (0.1, 0.12, 1.0), "asis_r": (0.1, -0.12, 1.0), "psis_l": (-0.05, 0.05, 1.0),
                 "psis_r": (-0.05, -0.05, 1.0), "knee_lat_l": (0.0, 0.15, 0.5), "knee_lat_r": (0.0, -0.15, 0.5),
                 "ankle_lat_l": (0, 0.12, 0.08), "ankle_lat_r": (0, -0.12, 0.08), "thigh_l": (0.05, 0.15, 0.7),
                 "thigh_r": (0.05, -0.15, 0.7)}.items():
        for i, a in enumerate("xyz"):
            df[f"{m}_{a}"] = p[i] + rng.normal(0, 1e-4, len(t))
    cfg = load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig)
    with pytest.raises(TrialUnusable, match="heel or toe"):
        compute_kinematics(df, {"rate_hz": 100.0}, cfg, trial="x")


# --------------------------------------------------------------------------------------------------
# real walking trials (SOURCES.md): physically consistent numbers

REAL = [
    "btkdata/PiG_Motion-FlatFoot-Full.c3d",
    "btkdata/Gait.trc",
    "opensim-core/walking2.c3d",
    "opensim-core/markers_walk.trc",
    "opensim-core/dataWithBlanksForMissingMarkers.trc",
    "nimblephysics/opencap_subject4_walking1.trc",
    "nimblephysics/opencap_subject4_walking2.trc",
    "nimblephysics/opencap_subject4_walkingTI1.trc",
    "nimblephysics/opencap_subject4_walkingTO1.trc",
    "nimblephysics/opencap_subject4_walkingTS1.trc",
    "nimblephysics/camargo_levelground_ccw_fast_01_01.trc",  # turns: measured on its longest straight stretch
]
# normal adult ranges while walking [deg], in the contract's signs, with a margin
RANGES = {"hip_pitch": (-60, 30), "knee_pitch": (-15, 90), "ankle_pitch": (-45, 45), "hip_roll": (-30, 30),
          "hip_yaw": (-40, 40), "ankle_roll": (-40, 40)}


def _tracks_of(shared: Path, rel: str, folder: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    from pipeline.commands.clean import clean_file
    from pipeline.commands.ingest import ingest_file
    from pipeline.errors import WalklibError

    src = shared / rel
    name = src.stem
    try:
        ingest_file(src, folder / f"{name}.ing.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
        clean_file(folder / f"{name}.ing.parquet", folder / f"{name}.parquet", config_path=DEFAULT_CONFIG)
    except WalklibError as exc:
        pytest.skip(f"{rel} does not ingest/clean: {exc}")
    return read_parquet(folder / f"{name}.parquet")


@pytest.mark.realdata
@pytest.mark.parametrize("rel", REAL)
def test_real_trials_are_consistent(shared_data: Path, tmp_path: Path, rel: str) -> None:
    """Real walks: speed within 5 % of the pelvis markers' mean speed over the same steps, speed = step
    length x step frequency, angles within normal ranges; or the trial says it cannot be trusted."""
    df, meta = _tracks_of(shared_data, rel, tmp_path)
    cfg = load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig)
    try:
        res = compute_kinematics(df, meta, cfg, trial=Path(rel).stem)
    except TrialUnusable as exc:
        pytest.skip(f"unusable and says so: {exc}")
    s = res.summary
    if s["speed_mps"] is None:
        # withheld: the reason is given, and the command line warns
        assert isinstance(s["trust"]["speed_mps"], str) and any("not trusted" in w for w in res.warnings)
        return
    assert s["speed_mps"] == pytest.approx(s["step_length_m"] / s["stride_time_s"], rel=0.05)
    steady = [st for st in s["steps"] if st["steady"] and st["stride_time_s"]]
    steady = steady or [st for st in s["steps"] if st["stride_time_s"]]
    t0 = min(st["start_s"] for st in steady)
    t1 = max(st["start_s"] + st["stride_time_s"] for st in steady)
    t = df["time_s"].to_numpy()
    names = [m for m in ("asis_l", "asis_r", "psis_l", "psis_r", "sacrum") if f"{m}_x" in df.columns]
    stack = np.stack([df[[f"{m}_x", f"{m}_y"]].to_numpy() for m in names])
    # the centroid of the markers seen in each frame (NaN where none is)
    seen = np.isfinite(stack)
    with np.errstate(invalid="ignore"):
        centroid = np.where(seen, stack, 0.0).sum(axis=0) / seen.sum(axis=0)
    ok = np.flatnonzero(np.isfinite(centroid).all(axis=1))
    i0 = ok[np.searchsorted(ok, np.searchsorted(t, t0))]
    i1 = ok[np.searchsorted(ok, np.searchsorted(t, t1), side="right") - 1]
    pelvis_speed = float(np.linalg.norm(centroid[i1] - centroid[i0]) / (t[i1] - t[i0]))
    assert s["speed_mps"] == pytest.approx(pelvis_speed, rel=0.05), (s["speed_mps"], pelvis_speed)
    # over the straight stretch the parameters come from (the whole trial unless it turns: Camargo's pivot on
    # the spot at 1.2-1.4 s has a gap-filled PSIS that tips the pelvis frame by 130 deg)
    f0, f1 = s["straight"]["frames"]
    for angle, (lo, hi) in RANGES.items():
        for side in "lr":
            v = np.degrees(res.frame[f"{angle}_{side}"].to_numpy()[f0:f1])
            v = v[np.isfinite(v)]
            assert lo <= np.percentile(v, 1) and np.percentile(v, 99) <= hi, (angle, side, v.min(), v.max())
    assert 1.3 < s["body"]["height_m"] < 2.2


def test_folder_mode_writes_each_trial(synth_walk: dict[str, Any], tmp_path: Path) -> None:
    """A folder of tracks and a folder as -o give <t>.parquet and <t>.json per trial (QC files ignored)."""
    src = tmp_path / "tracks"
    src.mkdir()
    (src / "a.parquet").write_bytes(synth_walk["tracks"].read_bytes())
    (src / "a.qc.json").write_text("{}")
    result = CliRunner().invoke(main, ["kinematics", str(src), "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.json", "a.parquet"]


def test_body_geometry_of_a_known_stance() -> None:
    """Straight legs 0.44 + 0.43 m over a 0.07 m ankle height, hips 0.18 m and ankles 0.12 m apart."""
    from pipeline.human.body import body_geometry

    n = 10
    hip_l, hip_r = np.tile([0.0, 0.09, 0.94], (n, 1)), np.tile([0.0, -0.09, 0.94], (n, 1))
    knee_l, knee_r = hip_l - [0.0, 0.0, 0.44], hip_r - [0.0, 0.0, 0.44]
    ankle_l, ankle_r = np.tile([0.3, 0.06, 0.07], (n, 1)), np.tile([-0.3, -0.06, 0.07], (n, 1))
    # the ankles are a step apart: their spacing is measured across, along the hip axis
    knee_l = hip_l + 0.44 * (ankle_l - hip_l) / np.linalg.norm(ankle_l - hip_l, axis=1, keepdims=True)
    knee_r = hip_r + 0.44 * (ankle_r - hip_r) / np.linalg.norm(ankle_r - hip_r, axis=1, keepdims=True)
    b = body_geometry({"hip_l": hip_l, "hip_r": hip_r, "knee_l": knee_l, "knee_r": knee_r,
                       "ankle_l": ankle_l, "ankle_r": ankle_r})
    assert b["thigh_length_m"] == pytest.approx(0.44)
    assert b["hip_spacing_m"] == pytest.approx(0.18)
    assert b["ankle_spacing_m"] == pytest.approx(0.12)
    assert b["ankle_height_m"] == pytest.approx(0.07)
    assert b["leg_length_m"] == pytest.approx(b["thigh_length_m"] + b["shank_length_m"] + 0.07)
    assert b["height_m"] == pytest.approx(b["leg_length_m"] / 0.53)
