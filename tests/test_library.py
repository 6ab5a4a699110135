"""Tests of pipeline.library: build, check, corruption detection, atomic swap, determinism, query, CLI."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from pipeline import library
from pipeline.cli import main
from pipeline.io.artifacts import read_json, sha256_file, write_json, write_parquet

JOINTS = [f"{j}_{s}" for s in "lr" for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch",
                                             "ankle_roll")]
CFG = library.LibraryConfig()


def _sample(root: Path, sid: str, *, step: float, period: float, height: float, passed: bool = True,
            n: int = 50, robot: str = "gorobot2") -> None:
    """A small contract-shaped sample Parquet and its verify JSON under root/samples, root/verified."""
    t = np.arange(n) * 0.01
    df = pd.DataFrame({"time_s": t})
    for k, j in enumerate(JOINTS):
        df[j] = 0.1 * np.sin(2 * np.pi * t / period + k)
    df["phase"] = np.where(t < 0.1, "squat", "steady")
    df["support"] = np.where(np.arange(n) % 20 < 10, "double", "left")
    for c in ("com_x_m", "com_y_m", "com_z_m", "zmp_x_m", "zmp_y_m"):
        df[c] = 0.0
    meta = {"robot": {"name": robot}, "source_trial": sid + "_src", "source_sha256": "ab" * 32,
            "body": {"height_m": height, "leg_length_m": height * 0.52},
            "params": {"step_length_m": step, "step_height_m": 0.03, "period_s": period,
                       "speed_mps": step / period, "duty_ratio": 2.0},
            "fit": {"chosen": "sines", "stored": "sines",
                    "table": {j: {"sines": {"r2": 0.99 - 0.001 * k, "rmse": 0.001 * (k + 1)},
                                  "fourier": {"r2": 0.5, "rmse": 0.1}} for k, j in enumerate(JOINTS)}}}
    sp = root / "samples" / f"{sid}.parquet"
    write_parquet(df, sp, meta)
    rec = {"passed": passed, "fell": not passed, "reason": "ok" if passed else "fell at 1.2 s",
           "max_tracking_error_deg": 0.05, "rms_tracking_error_deg": 0.02, "min_cop_margin_mm": 20.0,
           "max_foot_slip_mm": 0.5, "max_trunk_tilt_deg": 1.0, "distance_walked_m": 0.6,
           "planned_distance_m": 0.6, "final_position_error_mm": 3.0,
           "by_friction": {"0.8": {"passed": passed}, "0.3": {"passed": passed}},
           "sample": {"file": f"../samples/{sid}.parquet", "sha256": sha256_file(sp)}}
    write_json(rec, root / "verified" / f"{sid}.json")


@pytest.fixture()
def tree(tmp_path: Path) -> Path:
    _sample(tmp_path, "p175_slow", step=0.2, period=7.2, height=1.75)
    _sample(tmp_path, "a_fast", step=0.2, period=0.8, height=1.80)
    _sample(tmp_path, "m_fell", step=0.15, period=0.5, height=1.70, passed=False)
    return tmp_path


def _build(tree: Path, out: str = "library") -> library.BuildResult:
    return library.build_library(library.collect_entries(tree / "verified"), tree / out, cfg=CFG, config_sha256="c")


def test_build_accepts_passed_and_lists_rejected(tree: Path) -> None:
    """Passed samples go in sorted by id, one row group each; failed ones are rejected with the reason."""
    res = _build(tree)
    assert res.accepted == ["a_fast", "p175_slow"]
    lib = tree / "library"
    assert lib.is_symlink() and not os.path.isabs(os.readlink(lib))
    index = library.read_index(lib)
    assert index["sample_id"].tolist() == ["a_fast", "p175_slow"]
    assert list(index.columns) == list(library.INDEX_COLUMNS)
    assert index.loc[1, "period_s"] == 7.2 and index.loc[1, "height_m"] == 1.75
    assert index.loc[0, "fit_family"] == "sines" and index.loc[0, "min_friction_passed"] == 0.3
    assert index.loc[0, "fit_r2_min"] == pytest.approx(0.979)
    assert index.loc[0, "fit_rmse_max_deg"] == pytest.approx(np.degrees(0.012))
    pf = pq.ParquetFile(lib / "samples.parquet")
    assert pf.num_row_groups == 2
    assert pf.schema_arrow.names == ["sample_id", "time_s", *JOINTS, "phase", "support"]
    rows = library.read_sample(lib, "p175_slow")
    assert len(rows) == 50 and set(rows["sample_id"]) == {"p175_slow"}
    rej = pd.read_parquet(lib / "rejected.parquet")
    assert rej["sample_id"].tolist() == ["m_fell"] and "fell at 1.2 s" in rej.loc[0, "reason"]
    assert library.check_library(lib) == []


def test_build_is_deterministic(tree: Path) -> None:
    """Two builds of the same inputs give byte-identical files and the same version name."""
    a, b = _build(tree, "lib_a"), _build(tree, "lib_b")
    assert a.version == b.version
    for name in ("index.parquet", "samples.parquet", "rejected.parquet", "manifest.json"):
        assert sha256_file(a.version_dir / name) == sha256_file(b.version_dir / name)
    again = _build(tree, "lib_a")
    assert again.reused and again.version == a.version


def test_changed_sample_is_rejected(tree: Path) -> None:
    """A sample file edited after verification is rejected (its sha256 no longer matches)."""
    sp = tree / "samples" / "a_fast.parquet"
    df = pd.read_parquet(sp)
    df.loc[3, "knee_pitch_l"] += 0.01
    df.to_parquet(sp)
    res = _build(tree)
    assert res.accepted == ["p175_slow"]
    assert any(sid == "a_fast" and "sha256" in why for sid, why in res.rejected)


def test_check_detects_corruption(tree: Path) -> None:
    """A flipped byte in samples.parquet, or a rewritten samples file, is reported by the check."""
    res = _build(tree)
    f = res.version_dir / "samples.parquet"
    data = bytearray(f.read_bytes())
    data[len(data) // 3] ^= 0xFF
    f.write_bytes(bytes(data))
    problems = library.check_library(tree / "library")
    assert any("samples.parquet: sha256 differs" in p for p in problems)
    # a consistent-looking rewrite with one changed value: manifest and per-sample hashes both catch it
    t = pq.read_table(res.version_dir / "index.parquet")
    _build(tree, "lib2")
    v2 = library.resolve_library(tree / "lib2")
    df = pd.read_parquet(v2 / "samples.parquet")
    df.loc[5, "hip_pitch_l"] = 1.0
    df.to_parquet(v2 / "samples.parquet", row_group_size=50)
    problems = library.check_library(tree / "lib2")
    assert any("rows differ" in p for p in problems) and t.num_rows == 2


def test_check_detects_missing_rows(tree: Path) -> None:
    """An index row without its samples is reported."""
    _build(tree)
    v = library.resolve_library(tree / "library")
    df = pd.read_parquet(v / "samples.parquet")
    df[df["sample_id"] == "a_fast"].to_parquet(v / "samples.parquet")
    problems = library.check_library(tree / "library")
    assert "index row p175_slow has no rows in samples.parquet" in problems


def test_crash_during_build_leaves_old_library(tree: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A build that dies half-way leaves the previous library intact and current, and no temp dir."""
    first = _build(tree)
    before = {p.name: sha256_file(p) for p in first.version_dir.iterdir()}
    _sample(tree, "z_new", step=0.1, period=1.0, height=1.6)
    real = library.index_row
    calls = {"n": 0}

    def dying(*a: object, **k: object) -> dict[str, object]:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # a kill, mid-way through the samples
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(library, "index_row", dying)
    with pytest.raises(KeyboardInterrupt):
        _build(tree)
    assert library.resolve_library(tree / "library") == first.version_dir.resolve()
    assert {p.name: sha256_file(p) for p in first.version_dir.iterdir()} == before
    assert [d.name for d in library.versions_dir(tree / "library").iterdir() if d.name.startswith(".build")] == []
    monkeypatch.setattr(library, "index_row", real)
    killed = library.versions_dir(tree / "library") / ".build-killed"  # what a SIGKILL would leave
    (killed / "x").mkdir(parents=True)
    second = _build(tree)
    assert not killed.exists()
    assert "z_new" in second.accepted and library.check_library(tree / "library") == []
    assert first.version_dir.is_dir()  # kept for readers that resolved it (keep_versions = 2)


def test_concurrent_build_is_refused(tree: Path) -> None:
    """A second build of the same library while one holds the lock raises LockedError."""
    import fcntl

    from pipeline.errors import LockedError

    versions = library.versions_dir(tree / "library")
    versions.mkdir()
    with open(versions / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        with pytest.raises(LockedError):
            _build(tree)


def test_query_ranks_by_s_ret(tree: Path) -> None:
    """The query ranks the sample with the matching period and speed first."""
    index = library.read_index(_build(tree).version_dir)
    r = library.query(index, library.Target(0.2, 0.8, 0.25), weights=CFG.weights)
    assert r["sample_id"].tolist() == ["a_fast", "p175_slow"] and r.loc[0, "s_ret"] == pytest.approx(1.0)
    assert r["rank"].tolist() == [1, 2]


def test_query_tie_break_by_body(tmp_path: Path) -> None:
    """Samples with equal walking parameters are ordered by how close the person's body is."""
    for sid, h in (("s1", 1.55), ("s2", 1.78), ("s3", 1.90)):
        _sample(tmp_path, sid, step=0.2, period=7.2, height=h)
    index = library.read_index(_build(tmp_path).version_dir)
    r = library.query(index, library.Target(0.2, 7.2, 0.2 / 7.2, {"height_m": 1.75}), weights=CFG.weights)
    assert r["sample_id"].tolist() == ["s2", "s3", "s1"]
    r = library.query(index, library.Target(0.2, 7.2, 0.2 / 7.2), weights=CFG.weights)
    assert r["sample_id"].tolist() == ["s1", "s2", "s3"]


def test_readers_read_as_is(tree: Path) -> None:
    """pandas (and DuckDB / Polars when installed) read the library files with the documented columns."""
    v = _build(tree).version_dir
    assert pd.read_parquet(v / "index.parquet").columns.tolist() == list(library.INDEX_COLUMNS)
    for mod in ("duckdb", "polars"):
        try:
            m = __import__(mod)
        except ImportError:
            continue
        if mod == "duckdb":
            n = m.sql(f"select count(*) from '{v / 'samples.parquet'}'").fetchone()[0]
        else:
            n = m.read_parquet(v / "samples.parquet").height
        assert n == 100


def test_config_weights_validated(tmp_path: Path) -> None:
    """A [library] table whose a3 is not the largest weight is a config error naming the table."""
    from pipeline.config import load_section
    from pipeline.errors import ConfigError

    p = tmp_path / "c.toml"
    p.write_text("[library]\na1_step_length = 0.5\na2_period = 0.25\na3_speed = 0.25\n")
    with pytest.raises(ConfigError, match="a3"):
        load_section(p, "library", library.LibraryConfig)


def test_cli_build_check_query(tree: Path) -> None:
    """walklib library builds, --check passes (and fails on corruption), walklib query ranks."""
    runner = CliRunner()
    out = tree / "lib"
    res = runner.invoke(main, ["library", str(tree / "verified"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "2 samples, 1 rejected" in res.output
    res = runner.invoke(main, ["library", "--check", str(out)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["query", "--library", str(out), "--speed-mps", "0.028", "--step-length-m", "0.2",
                               "--period-s", "7.2", "--height-m", "1.75", "--json"])
    assert res.exit_code == 0, res.output
    first = res.output.splitlines()[0]
    assert '"sample_id": "p175_slow"' in first
    res = runner.invoke(main, ["query", "--library", str(out), "--speed-mps", "-1", "--step-length-m", "0.2",
                               "--period-s", "7.2"])
    assert res.exit_code != 0 and "speed_mps must be a positive number" in res.output
    idx = library.resolve_library(out) / "index.parquet"
    idx.write_bytes(idx.read_bytes()[:-10])
    res = runner.invoke(main, ["library", "--check", str(out)])
    assert res.exit_code == 1 and "index.parquet" in res.output
    assert read_json(library.resolve_library(out) / "manifest.json")["n_samples"] == 2
