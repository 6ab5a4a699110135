"""Tests of the clean stage: fillers against analytic truth, spikes, filters, QC, the CLI, atomicity."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pipeline.clean import (
    FILL_LINEAR,
    FILL_MEASURED,
    FILL_NAN,
    FILL_PCHIP,
    FILL_RIGID,
    CleanConfig,
    GapTooLong,
    butterworth,
    clean_tracks,
    detect_spikes,
    fill_gaps,
    fill_cubic,
    fill_linear,
    fill_pair,
    fill_pchip,
    kabsch,
    moving_average,
    qc_report,
    segments_from_names,
    true_runs,
)
from pipeline.cli import main
from pipeline.config import load_section
from pipeline.io.artifacts import read_json, read_parquet, sha256_file, write_parquet

RATE = 100.0
CFG = CleanConfig()
NO_FILTER = dataclasses.replace(CFG, filter="none")


def _cluster(n: int = 300, rate: float = RATE) -> tuple[np.ndarray, list[str]]:
    """Four markers of one rigid body that turns about a changing axis and moves forward: (N, 4, 3) [m]."""
    t = np.arange(n) / rate
    local = np.array([[0.10, 0.00, 0.00], [-0.05, 0.08, 0.00], [-0.05, -0.08, 0.02], [0.00, 0.00, 0.12]])
    rotvec = np.stack([0.6 * np.sin(2 * np.pi * 0.7 * t), 0.4 * np.cos(2 * np.pi * 0.5 * t), 1.5 * t], axis=1)
    rot = Rotation.from_rotvec(rotvec)
    origin = np.stack([1.2 * t, 0.05 * np.sin(2 * np.pi * t), 0.95 + 0.02 * np.cos(4 * np.pi * t)], axis=1)
    pos = np.stack([rot.apply(p) + origin for p in local], axis=1)
    return pos, ["asis_l", "asis_r", "psis_l", "psis_r"]


def test_true_runs() -> None:
    """Runs of True are found with exclusive stops, including at both ends."""
    assert true_runs(np.array([1, 1, 0, 1, 0, 0, 1], dtype=bool)) == [(0, 2), (3, 4), (6, 7)]
    assert true_runs(np.zeros(3, dtype=bool)) == []


def test_linear_fill_is_exact_on_a_line() -> None:
    """A marker moving at constant velocity is filled exactly by the linear filler."""
    t = np.arange(100) / RATE
    traj = np.stack([1.3 * t, 0.2 - 0.4 * t, 0.9 + 0.0 * t], axis=1)
    truth = traj[30:55].copy()
    traj[30:55] = np.nan
    np.testing.assert_allclose(fill_linear(traj, 30, 55), truth, atol=1e-12)


def test_cubic_fills_are_near_exact_on_a_smooth_curve() -> None:
    """On a smooth 1 Hz curve a 0.1 s gap is filled to < 0.1 mm by the spline, < 1 mm by pchip, 3 mm linearly."""
    t = np.arange(400) / RATE
    traj = np.stack([0.1 * np.sin(2 * np.pi * t), 0.05 * np.cos(2 * np.pi * t), 0.02 * t], axis=1)
    a, b = 36, 46
    truth = traj[a:b].copy()
    traj[a:b] = np.nan
    err_spline = np.abs(fill_cubic(traj, a, b, kind="spline", knot_step=2, knots=3) - truth).max()
    err_pchip = np.abs(fill_pchip(traj, a, b, knot_step=2, knots=3) - truth).max()
    err_linear = np.abs(fill_linear(traj, a, b) - truth).max()
    assert err_spline < 0.1e-3
    assert err_pchip < 1e-3 and err_linear > 3 * err_pchip


def test_spline_fill_keeps_a_peak_inside_the_gap() -> None:
    """With the curve's peak inside the gap the spline stays within a millimetre; pchip flattens it."""
    t = np.arange(400) / RATE
    traj = np.stack([0.1 * np.sin(2 * np.pi * t), 0.05 * np.cos(2 * np.pi * t), 0.02 * t], axis=1)
    a, b = 110, 130  # the x peak at t = 1.25 s
    truth = traj[a:b].copy()
    traj[a:b] = np.nan
    err_spline = np.abs(fill_cubic(traj, a, b, kind="spline", knot_step=2, knots=3) - truth).max()
    err_pchip = np.abs(fill_pchip(traj, a, b, knot_step=2, knots=3) - truth).max()
    assert err_spline < 1e-3 and err_pchip > 3 * err_spline


def test_kabsch_recovers_a_known_transform() -> None:
    """Kabsch returns the rotation and translation that produced the target points (batched)."""
    rng = np.random.default_rng(1)
    src = rng.normal(size=(5, 4, 3))
    rot = Rotation.random(5, random_state=2).as_matrix()
    shift = rng.normal(size=(5, 3))
    dst = np.einsum("bij,bkj->bki", rot, src) + shift[:, None, :]
    r, t = kabsch(src, dst)
    np.testing.assert_allclose(r, rot, atol=1e-10)
    np.testing.assert_allclose(t, shift, atol=1e-10)


def test_rigid_fill_is_exact_for_a_rigid_cluster() -> None:
    """A marker of a rigidly moving, rotating cluster is rebuilt exactly from its three partners."""
    pos, names = _cluster()
    truth = pos[100:160, 2].copy()
    pos[100:160, 2] = np.nan
    filled, fill, gaps, too_long = fill_gaps(pos, RATE, names, {"pelvis": names}, NO_FILTER)
    assert [g.method for g in gaps] == ["rigid"] and not too_long
    assert (fill[100:160, 2] == FILL_RIGID).all()
    np.testing.assert_allclose(filled[100:160, 2], truth, atol=1e-9)
    # pchip on the same gap is far off: the cluster turns by about 50 degrees during it
    cubic_cfg = dataclasses.replace(NO_FILTER, max_gap_s=1.0)
    pchip, _, _, _ = fill_gaps(pos, RATE, names, {"pelvis": names}, cubic_cfg, method="pchip")
    assert np.abs(pchip[100:160, 2] - truth).max() > 1e-3


def _pair_segment(n: int = 300) -> np.ndarray:
    """Three markers of a segment that pitches and yaws but never rolls about its two-marker axis: (N, 3, 3)."""
    t = np.arange(n) / RATE
    yaw, pitch = 0.8 * np.sin(2 * np.pi * 0.4 * t), 0.6 * np.sin(2 * np.pi * 0.9 * t)
    e1 = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)
    e2 = np.array([0.0, 0.0, 1.0]) - e1[:, 2:3] * e1  # frame of fill_pair: y towards world z
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    rot = np.stack([e1, e2, np.cross(e1, e2)], axis=-1)
    origin = np.stack([1.1 * t, 0.1 * np.sin(t), 0.1 + 0.05 * np.cos(3 * t)], axis=1)
    local = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.08, 0.04, -0.03]])
    return np.einsum("nij,kj->nki", rot, local) + origin[:, None, :]


def test_pair_fill_is_exact_without_roll() -> None:
    """With two partners, a marker of a segment that pitches and yaws (no roll) is rebuilt exactly."""
    pos = _pair_segment()
    truth = pos[80:150, 2].copy()
    pos[80:150, 2] = np.nan
    got = fill_pair(pos[:, 2], pos[:, :2], 80, 150)
    assert got is not None
    np.testing.assert_allclose(got, truth, atol=1e-9)


def test_auto_uses_two_partners_only_for_long_gaps() -> None:
    """auto fills a long gap of a two-partner marker from its partners (code 3), a short one by the cubic."""
    pos = _pair_segment()
    names = ["heel_l", "toe_l", "meta5_l"]
    pos[80:150, 2] = np.nan  # 0.7 s
    pos[200:210, 2] = np.nan  # 0.1 s
    filled, fill, gaps, _ = fill_gaps(pos, RATE, names, segments_from_names(names), NO_FILTER)
    assert [g.method for g in gaps] == ["pair", "pchip"]
    assert (fill[80:150, 2] == FILL_RIGID).all() and (fill[200:210, 2] == FILL_PCHIP).all()
    assert np.isfinite(filled).all()


def test_auto_falls_back_to_pchip_without_partners() -> None:
    """With fewer than three partners seen through a short gap, auto uses the cubic."""
    pos, names = _cluster()
    pos[100:110, 2] = np.nan
    pos[105:110, 0] = np.nan  # a partner is missing during the gap: only two remain (and it is short)
    pos[200:220, 3] = np.nan  # alone: three partners
    _, fill, gaps, _ = fill_gaps(pos, RATE, names, {"pelvis": names}, NO_FILTER)
    by_marker = {g.marker: g.method for g in gaps}
    assert by_marker["psis_l"] == "pchip" and (fill[100:110, 2] == FILL_PCHIP).all()
    assert by_marker["asis_l"] == "pchip"  # psis_l is missing during its gap too
    assert by_marker["psis_r"] == "rigid" and (fill[200:220, 3] == FILL_RIGID).all()


def test_long_gaps_stay_nan_and_are_flagged() -> None:
    """A gap longer than max_gap_s stays NaN, is coded -1 and reported with marker, start and duration."""
    pos, names = _cluster()
    pos[50:130, 1] = np.nan  # 0.8 s
    cfg = dataclasses.replace(NO_FILTER, method="pchip", max_gap_s=0.5)
    filled, fill, _, too_long = fill_gaps(pos, RATE, names, {}, cfg)
    assert np.isnan(filled[50:130, 1]).all() and (fill[50:130, 1] == FILL_NAN).all()
    assert too_long == [GapTooLong("asis_r", 0.5, pytest.approx(0.8), 0.5)]
    assert "asis_r" in str(too_long[0]) and "0.800 s" in str(too_long[0])


def test_edge_gaps_are_not_extrapolated() -> None:
    """Gaps at the start or end of a trial stay NaN and are not reported as too long."""
    pos, names = _cluster()
    pos[:10, 0] = np.nan
    pos[-7:, 3] = np.nan
    filled, fill, gaps, too_long = fill_gaps(pos, RATE, names, {"pelvis": names}, NO_FILTER)
    assert np.isnan(filled[:10, 0]).all() and np.isnan(filled[-7:, 3]).all()
    assert (fill[:10, 0] == FILL_NAN).all() and not too_long
    assert sorted(g.method for g in gaps) == ["edge", "edge"]


def test_spikes_are_detected() -> None:
    """One- and three-sample jumps and a ghost before a gap are spikes; the samples around them are not."""
    pos, names = _cluster()
    pos[80, 1] += [0.0, 0.0, 0.2]
    pos[150:153, 3] += [0.3, 0.0, 0.0]
    pos[200, 0] += [0.0, 0.06, 0.0]  # 6 cm for one sample: only the acceleration test sees it
    pos[250, 2] += [0.2, 0.0, 0.0]  # a ghost just before an occlusion
    pos[251:260, 2] = np.nan
    spikes = detect_spikes(pos, RATE, max_speed_mps=12.0, max_accel_mps2=1000.0, accel_window_s=0.01)
    expected = np.zeros_like(spikes)
    expected[80, 1] = expected[150:153, 3] = expected[200, 0] = expected[250, 2] = True
    np.testing.assert_array_equal(spikes, expected)


def test_no_spikes_in_smooth_motion_and_tests_can_be_switched_off() -> None:
    """Fast but smooth motion gives no spike; thresholds of 0 switch the tests off."""
    pos, _ = _cluster()
    assert not detect_spikes(pos, RATE, max_speed_mps=12.0, max_accel_mps2=1000.0, accel_window_s=0.01).any()
    pos[80, 1] += [0.0, 0.0, 0.2]
    assert not detect_spikes(pos, RATE, max_speed_mps=0.0, max_accel_mps2=0.0, accel_window_s=0.01).any()


def test_butterworth_keeps_the_passband_and_removes_30_hz_without_lag() -> None:
    """A 1 Hz sine keeps its amplitude and phase through the 6 Hz filter; 30 Hz noise is attenuated."""
    rate = 200.0
    t = np.arange(int(6 * rate)) / rate
    clean = np.sin(2 * np.pi * 1.0 * t)
    noise = 0.1 * np.sin(2 * np.pi * 30.0 * t)
    out = butterworth(clean + noise, rate, cutoff_hz=6.0, order=2)
    mid = slice(int(rate), -int(rate))  # away from the ends' transients
    np.testing.assert_allclose(out[mid], clean[mid], atol=2e-3)  # amplitude and zero phase
    resid = out[mid] - clean[mid]
    amp_30 = 2 * abs(np.mean(resid * np.exp(-2j * np.pi * 30.0 * t[mid])))
    assert amp_30 < 0.1 * 0.005  # theoretical gain (1 + 5^4)^-1 = 0.0016
    lag = np.argmax(np.correlate(out[mid], clean[mid], mode="full")) - (len(clean[mid]) - 1)
    assert lag == 0


def test_butterworth_keeps_nans_and_filters_each_run() -> None:
    """NaNs stay NaN; each finite run is filtered on its own; 2-sample runs are left as they are."""
    rate = 100.0
    x = np.sin(2 * np.pi * np.arange(300) / rate)[:, None] + 0.0
    x[100:110] = np.nan
    x[200:202] = np.nan
    x[203:205] = np.nan
    out = butterworth(x, rate, cutoff_hz=6.0)
    assert np.array_equal(np.isnan(out), np.isnan(x))
    np.testing.assert_array_equal(out[202], x[202])
    with pytest.raises(ValueError, match="Nyquist|half the rate"):
        butterworth(x, rate, cutoff_hz=60.0)


def test_moving_average_eq2() -> None:
    """The moving average is the mean of 2n+1 centred samples, exact on a line, shrinking at the ends."""
    x = np.array([0.0, 1.0, 5.0, 3.0, 2.0, 8.0, 4.0])
    out = moving_average(x, 100.0, window_s=0.05)  # n = round(2.5) = 2 -> 5 samples
    assert out[3] == pytest.approx(np.mean(x[1:6]))
    assert out[1] == pytest.approx(np.mean(x[0:3]))  # window shrinks to 3 at one sample from the end
    assert out[0] == x[0] and out[-1] == x[-1]
    line = np.linspace(0.0, 1.0, 50)
    np.testing.assert_allclose(moving_average(line, 100.0, window_s=0.07), line, atol=1e-12)


def test_qc_numbers_on_a_constructed_case() -> None:
    """QC percentages, longest gaps and spike counts match a case counted by hand."""
    pos, names = _cluster(n=200)
    pos[20:30, 0] = np.nan  # 10 frames, rigid
    pos[:5, 1] = np.nan  # 5 frames at the start: left NaN
    pos[60:130, 2] = np.nan  # 70 frames = 0.7 s: rigid (<= 1 s)
    pos[150:160, 3] = np.nan  # 10 frames: pchip (partner 0 is missing too)
    pos[150:160, 0] = np.nan
    pos[40, 3] += [0.0, 0.0, 0.3]  # one spike
    cfg = dataclasses.replace(NO_FILTER, rigid_max_gap_s=1.0)
    result = clean_tracks(pos, RATE, names, {"pelvis": names}, cfg)
    qc = qc_report(result, RATE, names)
    m = qc["markers"]
    assert m["asis_l"]["missing_pct"] == 10.0 and m["asis_l"]["filled_pct"]["rigid"] == 5.0
    assert m["asis_l"]["filled_pct"]["pchip"] == 5.0  # its own 150:160 gap has only 2 partners
    assert m["asis_r"]["left_nan_pct"] == 2.5 and m["asis_r"]["longest_gap_s"] == 0.05
    assert m["psis_l"]["filled_pct"]["rigid"] == 35.0 and m["psis_l"]["longest_gap_s"] == 0.7
    # the spike's one-frame gap is shorter than auto_cubic_max_gap_s: the cubic fills it
    assert m["psis_r"]["spikes_removed"] == 1 and m["psis_r"]["filled_pct"]["pchip"] == 5.5
    assert m["psis_r"]["missing_pct"] == 5.5 and m["psis_r"]["filled_pct"]["rigid"] == 0.0
    for rec in m.values():
        total = sum(rec["filled_pct"].values()) + rec["left_nan_pct"]
        assert total == pytest.approx(rec["missing_pct"])
    assert qc["totals"]["spikes_removed"] == 1 and qc["totals"]["longest_gap_s"] == 0.7
    assert qc["totals"]["left_nan_pct"] == pytest.approx(100 * 5 / 800)
    assert (result.fill[result.fill != FILL_MEASURED] != 0).all()


def test_segments_from_canonical_names() -> None:
    """Canonical names imply pelvis, thigh, shank and foot segments; other names none."""
    segs = segments_from_names(["asis_l", "sacrum", "knee_lat_r", "thigh_r", "ankle_med_l", "toe_l", "r_th1"])
    assert segs == {"pelvis": ["asis_l", "sacrum"], "thigh_r": ["knee_lat_r", "thigh_r"],
                    "shank_l": ["ankle_med_l"], "foot_l": ["toe_l"]}


def test_shipped_config_loads(config_path: Path) -> None:
    """The [clean] table of configs/pipeline.toml is valid and keeps the 6 Hz default."""
    cfg = load_section(config_path, "clean", CleanConfig)
    assert cfg.cutoff_hz == 6.0 and cfg.method == "auto"


# --------------------------------------------------------------------------------------------------
# the command


def _ingested(path: Path, *, gap: slice = slice(100, 160), spike: int | None = None) -> Path:
    """A small ingested Parquet: four pelvis markers of a rigid cluster, one with a gap."""
    pos, names = _cluster()
    pos[gap, 2] = np.nan
    if spike is not None:
        pos[spike, 1] += 0.3
    data: dict[str, np.ndarray] = {"frame": np.arange(len(pos), dtype=np.int64),
                                   "time_s": np.arange(len(pos)) / RATE}
    for j, m in enumerate(names):
        for k, axis in enumerate("xyz"):
            data[f"{m}_{axis}"] = pos[:, j, k]
    meta = {"rate_hz": RATE, "n_frames": len(pos), "markers": names, "source_file": "x.csv",
            "source_format": "phasespace_csv_wide", "marker_set": None, "warnings": []}
    write_parquet(pd.DataFrame(data), path, meta)
    return path


def test_cli_cleans_a_file(tmp_path: Path, config_path: Path) -> None:
    """`walklib clean` writes tracks with fill codes and a QC file beside them."""
    src = _ingested(tmp_path / "in" / "walk.parquet", spike=50)
    out = tmp_path / "tracks" / "walk.parquet"
    r = CliRunner().invoke(main, ["clean", str(src), "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    df, meta = read_parquet(out)
    assert list(df.columns[:2]) == ["frame", "time_s"] and df["psis_l_fill"].dtype == np.int8
    assert (df["psis_l_fill"].iloc[100:160] == FILL_RIGID).all() and df["psis_l_x"].notna().all()
    assert df["asis_r_fill"].iloc[50] != FILL_MEASURED  # the spike was removed and refilled
    assert meta["clean"]["gaps"]["rigid"] >= 1 and meta["provenance"]["stage"] == "clean"
    qc = read_json(tmp_path / "tracks" / "walk.qc.json")
    assert qc["markers"]["psis_l"]["filled_pct"]["rigid"] == 20.0
    assert qc["totals"]["spikes_removed"] == 1 and qc["trial"] == "walk"


def test_cli_folder_with_a_bad_file(tmp_path: Path, config_path: Path) -> None:
    """A folder with a good and a broken file cleans the good one and exits 1 naming the bad one."""
    _ingested(tmp_path / "in" / "good.parquet")
    (tmp_path / "in" / "bad.parquet").write_bytes(b"not parquet at all")
    out = tmp_path / "tracks"
    r = CliRunner().invoke(main, ["clean", str(tmp_path / "in"), "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 1
    assert "bad.parquet" in r.output and "Traceback" not in r.output and "1 ok, 1 failed" in r.output
    assert (out / "good.parquet").exists() and (out / "good.qc.json").exists()
    assert not (out / "bad.parquet").exists() and not (out / "bad.qc.json").exists()


def test_cli_rejects_a_missing_coordinate(tmp_path: Path, config_path: Path) -> None:
    """An ingested file missing a marker's z column gives one line naming the column."""
    src = _ingested(tmp_path / "walk.parquet")
    df, meta = read_parquet(src)
    write_parquet(df.drop(columns=["asis_l_z"]), src, meta)
    r = CliRunner().invoke(main, ["clean", str(src), "-o", str(tmp_path / "o.parquet"), "--config", str(config_path)])
    assert r.exit_code == 1 and "asis_l_z" in r.output and not (tmp_path / "o.parquet").exists()


def test_cli_is_deterministic(tmp_path: Path, config_path: Path) -> None:
    """Cleaning the same input twice gives byte-identical tracks and QC files."""
    src = _ingested(tmp_path / "walk.parquet", spike=50)
    digests = []
    for k in range(2):
        out = tmp_path / f"run{k}" / "walk.parquet"
        r = CliRunner().invoke(main, ["clean", str(src), "-o", str(out), "--config", str(config_path)])
        assert r.exit_code == 0, r.output
        digests.append((sha256_file(out), sha256_file(out.with_name("walk.qc.json"))))
    assert digests[0] == digests[1]


def test_killed_run_leaves_no_output(tmp_path: Path, config_path: Path) -> None:
    """A clean killed while writing leaves neither the tracks nor the QC file."""
    src = _ingested(tmp_path / "walk.parquet")
    out = tmp_path / "tracks" / "walk.parquet"
    code = textwrap.dedent(f"""
        import os, signal
        import pyarrow.parquet as pq
        def dying_write(table, where, **kw):
            with open(where, "wb") as fh:
                fh.write(b"PAR1 half")
            os.kill(os.getpid(), signal.SIGKILL)
        pq.write_table = dying_write
        from pipeline.cli import main
        main(["clean", {str(src)!r}, "-o", {str(out)!r}, "--config", {str(config_path)!r}])
    """)
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not out.exists() and not out.with_name("walk.qc.json").exists()


def test_qc_json_is_valid_json_with_provenance(tmp_path: Path, config_path: Path) -> None:
    """The QC file is plain JSON (no NaN) and records the input's sha256 and the config hash."""
    src = _ingested(tmp_path / "walk.parquet", gap=slice(10, 150))  # 1.4 s: too long, flagged
    out = tmp_path / "walk_tracks.parquet"
    r = CliRunner().invoke(main, ["clean", str(src), "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    assert "left NaN" in r.output
    text = (tmp_path / "walk_tracks.qc.json").read_text()
    qc = json.loads(text)
    assert "NaN" not in text
    assert qc["provenance"]["inputs"]["ingested"]["sha256"] == sha256_file(src)
    assert qc["gaps_too_long"][0]["marker"] == "psis_l" and qc["totals"]["gaps_too_long"] == 1
    df, _ = read_parquet(out)
    assert (df["psis_l_fill"].iloc[10:150] == FILL_NAN).all() and df["psis_l_x"].iloc[10:150].isna().all()


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 119), st.integers(1, 40)), max_size=8),
       st.sampled_from(["auto", "linear", "pchip", "rigid"]))
def test_fill_keeps_measured_samples_and_codes_match(holes: list[tuple[int, int, int]], method: str) -> None:
    """Whatever the gaps, measured samples are unchanged, code 0 marks them, codes >= 1 are finite, -1 NaN."""
    pos, names = _cluster(n=120)
    for j, a, length in holes:
        pos[a:a + length, j] = np.nan
    cfg = dataclasses.replace(NO_FILTER, method=method)
    filled, fill, gaps, too_long = fill_gaps(pos, RATE, names, {"pelvis": names}, cfg)
    measured = np.isfinite(pos).all(axis=-1)
    np.testing.assert_array_equal(filled[measured], pos[measured])
    assert ((fill == FILL_MEASURED) == measured).all()
    assert np.isfinite(filled[fill > 0]).all() and np.isnan(filled[fill == FILL_NAN]).all()
    assert sum(g.n_frames for g in gaps) == int((~measured).sum())
    assert len(too_long) == sum(g.method == "too_long" for g in gaps)


def test_fill_codes_are_the_contract() -> None:
    """Fill codes are those of docs/contracts.md."""
    assert (FILL_MEASURED, FILL_LINEAR, FILL_PCHIP, FILL_RIGID, FILL_NAN) == (0, 1, 2, 3, -1)


@pytest.mark.realdata
def test_real_capture_ingests_and_cleans(tmp_path: Path, shared_data: Path, config_path: Path) -> None:
    """Camargo's capture cleans: its ghost samples are removed, every short gap is filled, rigid is used."""
    src = shared_data / "nimblephysics" / "camargo_levelground_ccw_fast_01_01.trc"
    ingested = tmp_path / "ingested" / "camargo.parquet"
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(ingested), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "tracks" / "camargo.parquet"
    r = CliRunner().invoke(main, ["clean", str(ingested), "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    qc = read_json(out.with_name("camargo.qc.json"))
    assert qc["segments_from"].startswith("marker set camargo")
    assert qc["markers"]["asis_r"]["spikes_removed"] == 3  # ghosts 150 mm off at frames 295-299
    assert qc["totals"]["left_nan_pct"] == 0.0 and qc["totals"]["filled_pct"]["rigid"] > 0
    df, _ = read_parquet(out)
    coords = [c for c in df.columns if c.endswith(("_x", "_y", "_z"))]
    assert df[coords].notna().all().all()


@pytest.mark.realdata
def test_gap_free_capture_has_no_spikes(tmp_path: Path, shared_data: Path, config_path: Path) -> None:
    """OpenSim's gap-free markers_walk.trc: no sample is taken for a spike, nothing is filled."""
    src = shared_data / "opensim-core" / "markers_walk.trc"
    ingested = tmp_path / "markers_walk.parquet"
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(ingested), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "tracks" / "markers_walk.parquet"
    r = CliRunner().invoke(main, ["clean", str(ingested), "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    qc = read_json(out.with_name("markers_walk.qc.json"))
    assert qc["totals"]["spikes_removed"] == 0 and qc["totals"]["missing_pct"] == 0.0
    df, _ = read_parquet(out)
    ingested_df, _ = read_parquet(ingested)
    # the 6 Hz filter moves markers by millimetres, not more
    diff = (df["heel_r_z"] - ingested_df["heel_r_z"]).abs().max()
    assert 0 < diff < 0.01
