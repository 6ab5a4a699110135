"""Ingest transform and CLI: axes, heading, turning, contract columns, bad-input corpus, real captures."""

from __future__ import annotations

import gzip
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.commands.ingest import choose_marker_set, markers_dir_for, read_capture
from pipeline.ingest import IngestConfig, RawCapture, detect_up_axis, ingest_capture, up_rotation
from pipeline.io.artifacts import read_parquet, sha256_file
from pipeline.io.markersets import CANONICAL_MARKERS, PELVIS_MARKERS, load_marker_set

BAD = Path(__file__).resolve().parent / "data" / "bad"
CAPTURES = sorted([
    "btkdata/Gait.trc", "btkdata/PiG_Motion-FlatFoot-Full.c3d", "btkdata/phasespace_sample.c3d",
    "nimblephysics/camargo_levelground_ccw_fast_01_01.trc", "nimblephysics/opencap_subject4_walking1.trc",
    "nimblephysics/opencap_subject4_walking2.trc", "nimblephysics/opencap_subject4_walkingTI1.trc",
    "nimblephysics/opencap_subject4_walkingTO1.trc", "nimblephysics/opencap_subject4_walkingTS1.trc",
    "opensim-core/dataWithBlanksForMissingMarkers.trc", "opensim-core/markers_walk.trc",
    "opensim-core/walking2.c3d",
])
UNLABELLED = {"btkdata/phasespace_sample.c3d"}
TURNING = {"nimblephysics/camargo_levelground_ccw_fast_01_01.trc"}

# body-frame offsets (forward, left, up) [m] of the gorobot LEDs 0..20 from the pelvis centre
_OFFSETS = np.array([
    (0.10, 0.12, 0.0), (0.10, -0.12, 0.0), (-0.08, 0.05, 0.02), (-0.08, -0.05, 0.02), (-0.10, 0.0, 0.0),
    (0.0, 0.17, -0.08), (0.0, -0.17, -0.08), (0.05, 0.15, -0.25), (0.05, -0.15, -0.25),
    (0.0, 0.13, -0.48), (0.0, -0.13, -0.48), (0.04, 0.12, -0.65), (0.04, -0.12, -0.65),
    (0.0, 0.11, -0.87), (0.0, -0.11, -0.87), (-0.05, 0.09, -0.90), (-0.05, -0.09, -0.90),
    (0.15, 0.09, -0.92), (0.15, -0.09, -0.92), (0.12, 0.13, -0.92), (0.12, -0.13, -0.92),
])


def walker(n: int = 400, rate: float = 100.0, speed: float = 1.2, heading_deg: float = 0.0,
           turn_deg_per_s: float = 0.0, seed: int = 0) -> np.ndarray:
    """(n, 21, 3) LED positions [m] in a Z-up world of a person walking from the origin, pelvis at 0.95 m.

    Legs swing +-0.25 m (scaled by depth below the pelvis) at 0.9 Hz, the pelvis bobs 2 cm; 1 mm noise.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    yaw = np.radians(heading_deg) + np.radians(turn_deg_per_s) * t
    step = speed / rate
    pos = np.cumsum(np.stack([step * np.cos(yaw), step * np.sin(yaw)], axis=1), axis=0)
    centre = np.column_stack([pos, 0.95 + 0.02 * np.sin(2 * np.pi * 1.8 * t)])
    swing = 0.25 * np.sin(2 * np.pi * 0.9 * t)[:, None] * np.where(_OFFSETS[:, 1] > 0, 1, -1)[None, :]
    fwd = _OFFSETS[None, :, 0] + swing * (-_OFFSETS[None, :, 2] / 0.9)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = centre[:, None, 0] + c * fwd - s * _OFFSETS[None, :, 1]
    y = centre[:, None, 1] + s * fwd + c * _OFFSETS[None, :, 1]
    z = centre[:, None, 2] + _OFFSETS[None, :, 2] + 0 * fwd
    return np.stack([x, y, z], axis=-1) + rng.normal(0, 0.001, size=(n, 21, 3))


def _raw(world: np.ndarray, src_from_world: np.ndarray, *, units: str = "mm", rate: float = 100.0,
         up_axis: str | None = None) -> RawCapture:
    scale = {"mm": 1000.0, "m": 1.0}[units]
    n, m, _ = world.shape
    return RawCapture(path="synthetic.csv", source_format="phasespace_csv_wide", labels=tuple(str(i) for i in range(m)),
                      label_kind="led_id", positions=world @ src_from_world.T * scale, time_s=np.arange(n) / rate,
                      frames=np.arange(n), nominal_rate_hz=rate, units=units, up_axis=up_axis)


# PhaseSpace: X left, Y up, Z forward (world forward/left/up -> source)
PS_FROM_WORLD = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=float)


def _check_walk(res, *, heading_world_deg: float | None = None) -> None:
    df = res.frame
    assert list(df.columns[:2]) == ["frame", "time_s"]
    asis_z = df["asis_l_z"].to_numpy()
    assert np.nanmedian(asis_z) == pytest.approx(0.95, abs=0.03)
    dx = df["sacrum_x"].iloc[-1] - df["sacrum_x"].iloc[0]
    dy = df["sacrum_y"].iloc[-1] - df["sacrum_y"].iloc[0]
    assert dx > 3.0 and abs(dy) < 0.05 * dx
    assert np.nanmedian(df["asis_l_y"] - df["asis_r_y"]) == pytest.approx(0.24, abs=0.02)
    assert np.nanmedian(df["heel_l_z"]) < 0.1


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 180.0, -100.0])
def test_phasespace_walk_is_mapped_to_world(heading_deg: float) -> None:
    """A Y-up PhaseSpace walk in any direction ends up Z up, walking +X, left markers at +Y, in metres."""
    raw = _raw(walker(heading_deg=heading_deg), PS_FROM_WORLD, up_axis="+y")
    res = ingest_capture(raw, load_marker_set("phasespace_gorobot"), IngestConfig())
    _check_walk(res)
    assert res.meta["axes"]["up_source_axis"] == "+y"
    applied = math.radians(res.meta["heading_deg"])  # rotation about Z that undoes the walking direction
    assert math.cos(applied + math.radians(heading_deg)) == pytest.approx(1.0, abs=1e-3)
    assert res.meta["turning"] is False and res.meta["turning_deg"] < 15
    assert res.meta["warnings"] == []


@pytest.mark.parametrize(
    "src_from_world",
    [np.eye(3), np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]]), np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]),
     np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]])],
    ids=["z_up", "y_up", "minus_y_up", "x_up"],
)
def test_vertical_axis_is_detected(src_from_world: np.ndarray) -> None:
    """Whichever source axis (and sign) is up, detection finds it and the result is the same walk."""
    raw = _raw(walker(heading_deg=20.0), src_from_world.astype(float), units="m")
    res = ingest_capture(raw, load_marker_set("phasespace_gorobot"), IngestConfig())
    _check_walk(res)
    up = src_from_world[:, 2]
    k = int(np.flatnonzero(up)[0])
    assert res.meta["axes"]["up_source_axis"] == ("+" if up[k] > 0 else "-") + "xyz"[k]
    rot = np.array(res.meta["axes"]["source_to_world"])
    assert np.linalg.det(rot) == pytest.approx(1.0)


def test_up_detection_without_marker_set() -> None:
    """Without segments the vertical axis still comes out of the spread/travel score (floor at the origin)."""
    P = walker() @ np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=float).T
    k, sign, ev = detect_up_axis(P, [f"led_{i}" for i in range(21)], {})
    assert (k, sign) == (1, 1.0) and ev["scores_m"]["y"] > ev["scores_m"]["x"]
    assert np.allclose(up_rotation(1, 1.0) @ np.array([0, 1, 0]), [0, 0, 1])


def test_turning_trial_is_flagged() -> None:
    """A walk round a circle is flagged turning with its heading span and a warning; a straight one is not."""
    raw = _raw(walker(n=1200, speed=1.0, turn_deg_per_s=30.0), PS_FROM_WORLD)
    res = ingest_capture(raw, load_marker_set("phasespace_gorobot"), IngestConfig())
    assert res.meta["turning"] is True and res.meta["turning_deg"] > 250
    assert any("turns" in w for w in res.meta["warnings"])


def test_columns_follow_the_contract() -> None:
    """frame int64 0..n-1, time_s from 0 at the rate, canonical markers first in order, float64 metres."""
    raw = _raw(walker(n=50), PS_FROM_WORLD, up_axis="+y")
    raw.labels = raw.labels[:20] + ("99",)
    res = ingest_capture(raw, load_marker_set("phasespace_gorobot"), IngestConfig(up_axis="+y"))
    df = res.frame
    assert df["frame"].dtype == np.int64 and (df["frame"].to_numpy() == np.arange(50)).all()
    np.testing.assert_allclose(df["time_s"], np.arange(50) / 100.0)
    markers = res.meta["markers"]
    canon = [m for m in CANONICAL_MARKERS if m in markers]
    assert markers[: len(canon)] == canon and markers[-1] == "led_99"
    assert list(df.columns[2:]) == [f"{m}_{a}" for m in markers for a in "xyz"]
    assert all(df[c].dtype == np.float64 for c in df.columns[1:])
    for key in ("rate_hz", "n_frames", "markers", "source_file", "source_format", "marker_set", "axes",
                "heading_deg", "turning", "turning_deg", "warnings"):
        assert key in res.meta
    assert res.meta["segments"]["heel_l"] == "foot_l" and res.meta["axes"]["up"]["method"] == "config"


# --- CLI ------------------------------------------------------------------------------------------------

def _write_walk_csv(path: Path, world: np.ndarray, rate: float = 100.0) -> Path:
    """A wide PhaseSpace CSV (mm, Y up) of a walker, LEDs 0..20."""
    ps = world @ PS_FROM_WORLD.T * 1000.0
    n, m, _ = ps.shape
    head = "frame,time_s," + ",".join(f"{i}_{a}" for i in range(m) for a in ("x", "y", "z", "cond"))
    lines = [head]
    for k in range(n):
        cells = [str(k), f"{k / rate:.6f}"]
        for j in range(m):
            cells += [f"{ps[k, j, 0]:.3f}", f"{ps[k, j, 1]:.3f}", f"{ps[k, j, 2]:.3f}", "1"]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_ingests_and_is_deterministic(tmp_path: Path) -> None:
    """`walklib ingest x.csv -o y.parquet` writes the contract file; twice gives the same sha256."""
    src = _write_walk_csv(tmp_path / "walk.csv", walker(n=300, heading_deg=70.0))
    out1, out2 = tmp_path / "a" / "walk.parquet", tmp_path / "b" / "walk.parquet"
    for out in (out1, out2):
        r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(out)])
        assert r.exit_code == 0, r.output
    assert sha256_file(out1) == sha256_file(out2)
    df, meta = read_parquet(out1)
    assert meta["marker_set"] == "phasespace_gorobot" and meta["source_file"] == "walk.csv"
    assert meta["provenance"]["stage"] == "ingest" and "marker_set" in meta["provenance"]["inputs"]
    assert str(tmp_path) not in str(meta)
    assert df["sacrum_x"].iloc[-1] - df["sacrum_x"].iloc[0] > 3.0


def test_cli_marker_set_override(tmp_path: Path) -> None:
    """--marker-set chooses the set; an unknown name is one error line naming the file, no output."""
    src = _write_walk_csv(tmp_path / "walk.csv", walker(n=100))
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(tmp_path / "o.parquet"), "--marker-set", "nosuchset"])
    assert r.exit_code == 1 and "unknown marker set 'nosuchset'" in r.output and "walk.csv" in r.output
    assert not (tmp_path / "o.parquet").exists()
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(tmp_path / "o.parquet"), "--marker-set", "plugin_gait"])
    assert r.exit_code == 1 and "maps marker labels, but the capture has LED ids" in r.output
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(tmp_path / "o.parquet"), "--marker-set",
                                  "phasespace_gorobot"])
    assert r.exit_code == 0, r.output
    assert read_parquet(tmp_path / "o.parquet")[1]["marker_set_choice"]["method"] == "option"


BAD_FILES = sorted(p.name for p in BAD.iterdir() if p.name not in ("README.md", "led_never_seen.csv"))


@pytest.mark.parametrize("name", BAD_FILES)
def test_bad_input_corpus(tmp_path: Path, name: str) -> None:
    """Each broken file gives one error line naming it (and its line or frame), no traceback, no output."""
    out = tmp_path / "out.parquet"
    args = ["ingest", str(BAD / name), "-o", str(out)]
    if name == "unknown_marker_set.csv":
        args += ["--marker-set", "nosuchset"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1, r.output
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and name in errors[0], r.output
    assert "Traceback" not in r.output and "internal error" not in r.output
    assert not out.exists() and not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
    text_with_lines = {"truncated_row.csv", "non_numeric_cell.csv", "duplicated_frame.csv", "backwards_frames.csv",
                       "nan_time.csv", "inf_frame.csv", "truncated_row.trc", "unknown_column.csv",
                       "long_duplicate_led.csv", "wrong_units.trc"}
    if name in text_with_lines:
        assert ": line " in errors[0]


def test_led_never_seen_is_a_warning(tmp_path: Path) -> None:
    """An LED never seen is a warning; its columns are all NaN in the output."""
    out = tmp_path / "o.parquet"
    r = CliRunner().invoke(main, ["ingest", str(BAD / "led_never_seen.csv"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "never seen" in r.output
    df, _ = read_parquet(out)
    assert df["led_2_x"].isna().all() and df["led_0_x"].notna().all()


def test_folder_with_good_and_bad_files(tmp_path: Path) -> None:
    """A folder: the good files are written, each bad one is one line, exit 1 with a summary."""
    src = tmp_path / "in"
    src.mkdir()
    _write_walk_csv(src / "good1.csv", walker(n=150))
    plain = _write_walk_csv(tmp_path / "good2.csv", walker(n=150, heading_deg=90.0))
    (src / "good2.csv.gz").write_bytes(gzip.compress(plain.read_bytes(), mtime=0))
    for name in ("empty.csv", "truncated_row.csv", "binary_garbage.c3d"):
        shutil.copy(BAD / name, src / name)
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(out), "--jobs", "2"])
    assert r.exit_code == 1
    assert sorted(p.name for p in out.iterdir()) == ["good1.parquet", "good2.parquet"]
    assert len([ln for ln in r.output.splitlines() if ln.startswith("error:")]) == 3
    assert "ingest: 2 ok, 3 failed" in r.output


# --- real captures --------------------------------------------------------------------------------------

@pytest.mark.realdata
@pytest.mark.parametrize("rel", CAPTURES)
def test_real_captures_ingest(shared_data: Path, rel: str) -> None:
    """Every real capture ingests; labelled walks have the pelvis 0.8-1.2 m up, moving along +X."""
    cfg = IngestConfig()
    raw = read_capture(shared_data / rel, cfg)
    mset, choice, _ = choose_marker_set(raw, None, cfg, markers_dir_for(None))
    res = ingest_capture(raw, mset, cfg, set_choice=choice)
    df, meta = res.frame, res.meta
    assert meta["n_frames"] == len(df) > 100
    if rel in UNLABELLED:
        assert meta["marker_set"] is None and meta["markers"][0] == "point_01"
        return
    pelvis = [m for m in meta["markers"] if m in PELVIS_MARKERS]
    assert len(pelvis) >= 3
    z = np.concatenate([df[f"{m}_z"].to_numpy() for m in pelvis])
    assert 0.8 <= np.nanmedian(z) <= 1.2
    assert np.nanpercentile(z, 5) > 0.7 and np.nanpercentile(z, 95) < 1.3
    assert meta["turning"] is (rel in TURNING)
    if rel in TURNING:
        return
    rate = meta["rate_hz"]
    lag = max(1, round(0.1 * rate))
    vx = np.concatenate([(df[f"{m}_x"].to_numpy()[lag:] - df[f"{m}_x"].to_numpy()[:-lag]) * rate / lag for m in pelvis])
    vy = np.concatenate([(df[f"{m}_y"].to_numpy()[lag:] - df[f"{m}_y"].to_numpy()[:-lag]) * rate / lag for m in pelvis])
    ok = np.isfinite(vx) & np.isfinite(vy)
    assert np.median(vx[ok]) > 0.8  # all these walks are 1.1-1.7 m/s overground
    assert abs(math.degrees(math.atan2(np.median(vy[ok]), np.median(vx[ok])))) < 5.0
    # left markers to the left (+Y) of the right ones
    assert np.nanmedian(df["asis_l_y"] - df["asis_r_y"]) > 0.1


def test_cli_uneven_unix_timestamps_are_resampled(tmp_path: Path) -> None:
    """A wide CSV with jittered Unix timestamps and a dropped frame comes out on a uniform grid."""
    rng = np.random.default_rng(5)
    world = walker(n=300, rate=200.0, speed=1.2)
    t = 1.7e9 + np.arange(300) / 200.0 + rng.uniform(-0.2, 0.2, 300) / 200.0
    keep = np.ones(300, bool)
    keep[150] = False  # a dropped frame
    ps = world[keep] @ PS_FROM_WORLD.T * 1000.0
    head = "frame,timestamp," + ",".join(f"{i}_{a}" for i in range(21) for a in ("x", "y", "z", "cond"))
    lines = [head]
    for k, (fr, stamp) in enumerate(zip(np.flatnonzero(keep), t[keep], strict=True)):
        cells = [str(fr), f"{stamp:.6f}"] + [f"{v:.3f}" for j in range(21) for v in (*ps[k, j], 1)]
        lines.append(",".join(cells))
    src = tmp_path / "jitter.csv"
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "jitter.parquet"
    r = CliRunner().invoke(main, ["ingest", str(src), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "resampled onto a uniform" in r.output
    df, meta = read_parquet(out)
    assert meta["time"]["resampled"] is True and meta["rate_hz"] == pytest.approx(200.0, rel=0.01)
    np.testing.assert_allclose(np.diff(df["time_s"]), 1.0 / meta["rate_hz"], rtol=1e-9)
    assert df["sacrum_x"].isna().sum() >= 1  # the dropped frame is a gap, not bridged
    assert df["sacrum_x"].isna().mean() < 0.02


def test_absent_leds_of_the_layout_become_nan_columns() -> None:
    """LEDs of the detected layout that the file lacks are all-NaN columns, with a warning."""
    world = walker(n=80)
    raw = _raw(np.delete(world, 4, axis=1), PS_FROM_WORLD, up_axis="+y")
    raw.labels = tuple(str(i) for i in range(21) if i != 4)
    res = ingest_capture(raw, load_marker_set("phasespace_gorobot"), IngestConfig())
    assert res.frame["sacrum_x"].isna().all() and res.frame["asis_l_x"].notna().all()
    assert res.meta["markers"][:5] == ["asis_l", "asis_r", "psis_l", "psis_r", "sacrum"]
    assert any("absent from the file" in w and "sacrum (4)" in w for w in res.meta["warnings"])
