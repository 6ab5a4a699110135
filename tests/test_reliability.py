"""Reliability: concurrent library builds on one output, byte-identical stage outputs of two clean runs,
and library --check on a corrupted copy. (Kills: bench/kill_build.py; bad input: test_fuzz_readers.py.)"""

from __future__ import annotations

import fcntl
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline import library
from pipeline.cli import main
from pipeline.io.artifacts import sha256_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_library import _sample  # noqa: E402

WALKLIB = Path(sys.executable).parent / "walklib"


@pytest.fixture()
def tree(tmp_path: Path) -> Path:
    """24 verified samples (so that two builds can overlap in time) and one rejected."""
    for k in range(24):
        _sample(tmp_path, f"s{k:02d}", step=0.1 + 0.002 * k, period=1.0 + 0.05 * k, height=1.6 + 0.005 * k, n=200)
    _sample(tmp_path, "z_fell", step=0.15, period=0.5, height=1.7, passed=False)
    return tmp_path


def test_concurrent_library_builds_give_one_complete_library(tree: Path) -> None:
    """Two `walklib library` runs started at once on the same output: each succeeds or refuses with one line
    saying another build holds the lock; the library is complete and passes --check."""
    cmd = [str(WALKLIB), "library", str(tree / "verified"), "-o", str(tree / "library")]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [(p.wait(timeout=120), *p.communicate()) for p in procs]
    assert any(rc == 0 for rc, _, _ in outs), outs
    for rc, out, err in outs:
        assert "Traceback" not in err
        if rc != 0:
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert len(lines) == 1 and "holds the lock" in lines[0], err
    assert library.check_library(tree / "library") == []
    assert len(library.read_index(tree / "library")) == 24
    assert [d.name for d in library.versions_dir(tree / "library").iterdir() if d.name.startswith(".build")] == []


def test_library_build_refused_while_locked(tree: Path) -> None:
    """While another process holds the library's lock the CLI exits 1 with one line, and writes nothing."""
    versions = library.versions_dir(tree / "library")
    versions.mkdir()
    with open(versions / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        res = subprocess.run([str(WALKLIB), "library", str(tree / "verified"), "-o", str(tree / "library")],
                             capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "another walklib library build holds the lock" in lines[0], res.stderr
    assert not (tree / "library").exists()
    assert sorted(p.name for p in versions.iterdir()) == [".lock"]


@pytest.mark.parametrize("where", ["index.parquet", "samples.parquet", "rejected.parquet", "manifest.json"])
def test_check_detects_a_flipped_byte_in_a_copy(tree: Path, where: str) -> None:
    """A copy of a sound library with one byte flipped in any of its files fails --check (exit 1)."""
    runner = CliRunner()
    assert runner.invoke(main, ["library", str(tree / "verified"), "-o", str(tree / "library")]).exit_code == 0
    src = library.resolve_library(tree / "library")
    assert runner.invoke(main, ["library", "--check", str(src)]).exit_code == 0
    copy = tree / "copy"
    shutil.copytree(src, copy)
    f = copy / where
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x5A
    f.write_bytes(bytes(data))
    res = runner.invoke(main, ["library", "--check", str(copy)])
    assert res.exit_code != 0 and "Traceback" not in res.output, res.output
    assert "error:" in res.output


def test_check_detects_swapped_rows_of_two_samples(tree: Path) -> None:
    """Renaming one sample's rows to another id (a consistent-looking edit) is caught by --check."""
    import pandas as pd

    res = library.build_library(library.collect_entries(tree / "verified"), tree / "library", cfg=library.LibraryConfig(),
                                config_sha256="c")
    f = res.version_dir / "samples.parquet"
    df = pd.read_parquet(f)
    df.loc[df["sample_id"] == "s01", "sample_id"] = "s00"
    df.to_parquet(f, row_group_size=200)
    problems = library.check_library(tree / "library")
    assert problems and any("samples.parquet" in p for p in problems)


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("raw") / "det.csv.gz"
    res = CliRunner().invoke(main, ["synth", "-o", str(out), "--rate-hz", "30", "--seed", "5"])
    assert res.exit_code == 0, res.output
    return out


def _chain(capture: Path, work: Path) -> dict[str, str]:
    runner = CliRunner()
    steps = [("ingest", capture, work / "ingested" / "det.parquet"),
             ("clean", work / "ingested" / "det.parquet", work / "tracks" / "det.parquet"),
             ("kinematics", work / "tracks" / "det.parquet", work / "kinematics" / "det.parquet")]
    for stage, src, dst in steps:
        res = runner.invoke(main, [stage, str(src), "-o", str(dst)])
        assert res.exit_code == 0, res.output
    return {str(p.relative_to(work)): sha256_file(p) for p in sorted(work.rglob("*")) if p.is_file()}


def test_two_clean_runs_give_identical_bytes(capture: Path, tmp_path: Path) -> None:
    """ingest, clean and kinematics run twice from scratch (different folders) give byte-identical files:
    Parquet and JSON (no times, paths or unseeded randomness in them). Retarget's and verify's are pinned
    by their own tests and, with the library, by bench/kill_build.py."""
    a = _chain(capture, tmp_path / "a")
    b = _chain(capture, tmp_path / "b")
    assert set(a) == {"ingested/det.parquet", "tracks/det.parquet", "tracks/det.qc.json", "kinematics/det.parquet",
                      "kinematics/det.json"}
    assert a == b
