"""Tests of the shared foundation: config validation, atomic artefacts, trial ids, the CLI group."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.cli import COMMANDS, main
from pipeline.config import load_section, param, section_sha256
from pipeline.errors import ConfigError, InputError
from pipeline.io.artifacts import check_trial_id, read_parquet, sha256_file, trial_id, write_json, write_parquet


@dataclass(frozen=True)
class _Demo:
    cutoff_hz: float = param(6.0, unit="Hz", min=0.1, max=100.0)
    order: int = param(4, min=1)
    method: str = param("pchip", choices=("linear", "pchip"))


def _toml(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(textwrap.dedent(text))
    return p


def test_config_reads_values(tmp_path: Path) -> None:
    """A valid table is read into the dataclass, ints promoted to floats."""
    cfg = load_section(_toml(tmp_path, "[demo]\ncutoff_hz = 8\n"), "demo", _Demo)
    assert cfg.cutoff_hz == 8.0 and cfg.order == 4 and cfg.method == "pchip"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[demo]\ncutoff_hs = 8\n", "demo.cutoff_hs"),
        ("[demo]\ncutoff_hz = 800\n", "demo.cutoff_hz"),
        ("[demo]\ncutoff_hz = 'six'\n", "demo.cutoff_hz"),
        ("[demo]\nmethod = 'spline'\n", "demo.method"),
        ("[demo]\norder = 1.5\n", "demo.order"),
    ],
)
def test_config_errors_name_the_key(tmp_path: Path, text: str, key: str) -> None:
    """Unknown keys, out-of-range values and wrong types raise ConfigError naming the key."""
    with pytest.raises(ConfigError) as info:
        load_section(_toml(tmp_path, text), "demo", _Demo)
    assert info.value.key == key
    assert key in str(info.value)


def test_section_hash_changes_only_with_its_section(tmp_path: Path) -> None:
    """Editing one table changes that table's hash and no other."""
    p = _toml(tmp_path, "[a]\nx = 1\n[b]\ny = 2\n")
    a0, b0 = section_sha256(p, "a"), section_sha256(p, "b")
    p.write_text("[a]\nx = 1\n[b]\ny = 3\n")
    assert section_sha256(p, "a") == a0 and section_sha256(p, "b") != b0


def test_parquet_roundtrip_and_determinism(tmp_path: Path) -> None:
    """Parquet written twice from the same frame is byte-identical and keeps its metadata."""
    df = pd.DataFrame({"time_s": [0.0, 0.1], "a_x": [1.0, float("nan")]})
    write_parquet(df, tmp_path / "a.parquet", {"rate_hz": 10.0})
    write_parquet(df, tmp_path / "b.parquet", {"rate_hz": 10.0})
    assert sha256_file(tmp_path / "a.parquet") == sha256_file(tmp_path / "b.parquet")
    back, meta = read_parquet(tmp_path / "a.parquet")
    assert meta == {"rate_hz": 10.0}
    pd.testing.assert_frame_equal(back, df)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_json_nan_becomes_null(tmp_path: Path) -> None:
    """Non-finite floats are written as null, keys sorted."""
    write_json({"b": float("nan"), "a": 1}, tmp_path / "x.json")
    assert (tmp_path / "x.json").read_text() == '{\n  "a": 1,\n  "b": null\n}\n'


def test_killed_writer_leaves_no_file(tmp_path: Path) -> None:
    """A process killed in the middle of an atomic write leaves no file under the target name."""
    target = tmp_path / "out.json"
    code = textwrap.dedent(f"""
        import os, signal
        from pipeline.io.artifacts import atomic_path
        with atomic_path({str(target)!r}) as tmp:
            tmp.write_text("half")
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", code], check=False)
    assert proc.returncode == -signal.SIGKILL
    assert not target.exists()


@pytest.mark.parametrize("name", ["..csv.csv", ".hidden.csv", "a b.csv", "x..y.trc"])
def test_bad_trial_ids_are_refused(name: str) -> None:
    """File names giving ids with '..', spaces or a leading dot are refused."""
    with pytest.raises(InputError):
        trial_id(Path("/data") / name)


@pytest.mark.parametrize("tid", ["../x", "a/b", "a\\b", ""])
def test_ids_with_separators_are_refused(tid: str) -> None:
    """Ids with path separators or '..' are refused."""
    with pytest.raises(InputError):
        check_trial_id(tid)


def test_trial_id_strips_capture_suffixes() -> None:
    """The trial id is the file stem without .csv.gz/.c3d/.trc/.parquet/.qc.json."""
    assert trial_id("raw/p175_slow.csv.gz") == "p175_slow"
    assert trial_id("processed/tracks/walk.qc.json") == "walk"
    assert trial_id("x/Gait.trc") == "Gait"


def test_cli_lists_every_stage() -> None:
    """`walklib --help` lists every stage command."""
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0, result.output
    for name in COMMANDS:
        assert name in result.output


def test_config_stamp_only_rewrites_on_change(tmp_path: Path, config_path: Path) -> None:
    """`walklib config stamp` leaves the stamp untouched when the section did not change."""
    out = tmp_path / "clean.stamp"
    r = CliRunner().invoke(main, ["config", "stamp", "clean", "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    os.utime(out, (1, 1))
    r = CliRunner().invoke(main, ["config", "stamp", "clean", "-o", str(out), "--config", str(config_path)])
    assert r.exit_code == 0, r.output
    assert out.stat().st_mtime == 1
