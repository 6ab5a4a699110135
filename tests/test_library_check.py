"""walklib library --check: the library's own files (corruption, truncation, row counts, order, schema drift)
and the source files it was built from (samples/, verified/, kinematics/ under processed/)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from pipeline import library
from pipeline.cli import main
from pipeline.io.artifacts import read_json, read_parquet, sha256_file, write_json, write_parquet

JOINTS = [f"{j}_{s}" for s in "lr" for j in ("hip_pitch", "knee_pitch", "ankle_pitch")]


def _trial(processed: Path, sid: str, period_s: float, n: int = 40) -> None:
    """kinematics/<sid>_k.parquet, samples/<sid>.parquet recording its sha256, verified/<sid>.json (passed)."""
    kin = processed / "kinematics" / f"{sid}_k.parquet"
    write_parquet(pd.DataFrame({"time_s": np.arange(n) * 0.01, "knee_pitch_l": np.linspace(0, 0.5, n)}), kin, {})
    t = np.arange(n) * 0.01
    df = pd.DataFrame({"time_s": t, **{j: 0.1 * np.sin(2 * np.pi * t / period_s + k) for k, j in enumerate(JOINTS)}})
    df["phase"] = "steady"
    df["support"] = np.where(np.arange(n) % 10 < 5, "double", "left")
    meta = {"robot": {"name": "gorobot2"}, "source_trial": f"{sid}_k", "source_sha256": sha256_file(kin),
            "body": {"height_m": 1.75, "leg_length_m": 0.9},
            "params": {"step_length_m": 0.2, "step_height_m": 0.03, "period_s": period_s,
                       "speed_mps": 0.2 / period_s, "duty_ratio": 2.0}}
    sp = processed / "samples" / f"{sid}.parquet"
    write_parquet(df, sp, meta)
    write_json({"passed": True, "reason": "ok", "by_friction": {"0.8": {"passed": True}},
                "sample": {"file": f"../samples/{sid}.parquet", "sha256": sha256_file(sp)}},
               processed / "verified" / f"{sid}.json")


@pytest.fixture()
def processed(tmp_path: Path) -> Path:
    """processed/ with three trials and the library built from them (processed/library)."""
    root = tmp_path / "processed"
    for sid, period in (("a_walk", 1.0), ("b_walk", 1.2), ("c_walk", 1.4)):
        _trial(root, sid, period)
    res = library.build_library(library.collect_entries(root / "verified"), root / "library",
                                cfg=library.LibraryConfig(), config_sha256="c")
    assert res.accepted == ["a_walk", "b_walk", "c_walk"]
    return root


def _cli_check(*args: str) -> tuple[int, list[str], str]:
    res = CliRunner().invoke(main, ["library", "--check", *args])
    assert "Traceback" not in res.output and "internal error" not in res.output, res.output
    return res.exit_code, [ln for ln in res.output.splitlines() if ln.startswith("error:")], res.output


def _rewrite(vdir: Path, name: str, table: pa.Table) -> None:
    """Replace one library table and update the manifest (hash and version) as a careful forger would,
    so that only the content checks can catch the edit."""
    pq.write_table(table, vdir / name, compression="zstd")
    man = json.loads((vdir / "manifest.json").read_text())
    man["files"][name] = sha256_file(vdir / name)
    man["version"] = hashlib.sha256(json.dumps(man["files"], sort_keys=True).encode()).hexdigest()[:16]
    (vdir / "manifest.json").write_text(json.dumps(man))


def test_untouched_library_passes_with_its_sources(processed: Path) -> None:
    """A freshly built library has no problem; the CLI compares 9 source files (3 per sample) by default."""
    lib = processed / "library"
    assert library.check_library(lib, sources=processed) == []
    assert library.default_sources(lib) == processed.resolve()
    assert library.default_sources(library.resolve_library(lib)) == processed.resolve()
    code, errors, out = _cli_check(str(lib))
    assert code == 0 and errors == [], out
    assert "3 samples, ok; 9 source files match" in out


def test_corrupted_byte_in_samples_parquet(processed: Path) -> None:
    """One byte of samples.parquet changed: the manifest hash line, and the damaged sample's rows or row group."""
    f = library.resolve_library(processed / "library") / "samples.parquet"
    data = bytearray(f.read_bytes())
    data[len(data) // 4] ^= 0x10
    f.write_bytes(bytes(data))
    code, errors, out = _cli_check(str(processed / "library"))
    assert code == 1
    assert "error: samples.parquet: sha256 differs from manifest.json (file changed or corrupted)" in errors


def test_truncated_index_parquet(processed: Path) -> None:
    """index.parquet cut short: one line says it is unreadable (truncated or corrupted), no traceback."""
    f = library.resolve_library(processed / "library") / "index.parquet"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    problems = library.check_library(processed / "library", sources=processed)
    assert any(p.startswith("index.parquet: unreadable Parquet, truncated or corrupted") for p in problems)
    assert "index.parquet: sha256 differs from manifest.json (file changed or corrupted)" in problems
    code, errors, _ = _cli_check(str(processed / "library"))
    assert code == 1 and sum("index.parquet: unreadable" in e for e in errors) == 1
    assert all("\n" not in p for p in problems)


def test_source_sample_edited_after_the_build(processed: Path) -> None:
    """A sample Parquet rewritten after the build (one value changed) is named in one line; the library's
    own files are still sound."""
    sp = processed / "samples" / "b_walk.parquet"
    df, meta = read_parquet(sp)
    df.loc[3, "knee_pitch_l"] += 0.01
    write_parquet(df, sp, meta)
    assert library.check_library(processed / "library") == []
    code, errors, _ = _cli_check(str(processed / "library"))
    assert code == 1 and len(errors) == 1
    assert errors[0].startswith("error: sample b_walk: sample samples/b_walk.parquet changed since the library "
                                "was built")


def test_deleted_and_edited_sources(processed: Path) -> None:
    """A deleted kinematics file and an edited verify JSON: one line each, naming the sample and the file."""
    (processed / "kinematics" / "a_walk_k.parquet").unlink()
    rec = read_json(processed / "verified" / "c_walk.json")
    rec["reason"] = "edited"
    write_json(rec, processed / "verified" / "c_walk.json")
    check = library.check_sources(processed / "library")
    assert check.problems == [
        f"sample a_walk: source trial kinematics/a_walk_k.parquet is missing (under {processed.resolve()})",
        check.problems[1],
    ]
    assert check.problems[1].startswith("sample c_walk: verify record verified/c_walk.json changed since")
    assert check.matched == 7
    code, errors, _ = _cli_check(str(processed / "library"))
    assert code == 1 and len(errors) == 2


def test_sources_elsewhere(processed: Path, tmp_path: Path) -> None:
    """A library moved away from processed/: the default finds no source folders (notes, exit 0);
    --sources DIR checks them there; --sources without one of the folders is an error."""
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    vdir = library.resolve_library(processed / "library")
    copy = moved / "lib"
    copy.mkdir()
    for f in vdir.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    code, errors, out = _cli_check(str(copy))
    assert code == 0 and errors == [] and out.count("note: sources: no ") == 3, out
    code, errors, out = _cli_check(str(copy), "--sources", str(processed))
    assert code == 0 and "9 source files match" in out, out
    code, errors, out = _cli_check(str(copy), "--no-sources")
    assert code == 0 and "note:" not in out
    (processed / "kinematics" / "a_walk_k.parquet").unlink()
    (processed / "kinematics" / "b_walk_k.parquet").unlink()
    (processed / "kinematics" / "c_walk_k.parquet").unlink()
    (processed / "kinematics").rmdir()
    code, errors, _ = _cli_check(str(copy), "--sources", str(processed))
    assert code == 1 and errors == [f"error: sources: no kinematics/ folder under {processed}: source trial files "
                                    "not checked"]


def test_row_count_mismatch(processed: Path) -> None:
    """An index with a row dropped (manifest re-hashed to match): the count lines and the orphan rows."""
    vdir = library.resolve_library(processed / "library")
    index = pq.read_table(vdir / "index.parquet")
    _rewrite(vdir, "index.parquet", index.slice(0, 2))
    problems = library.check_library(processed / "library")
    assert "row count: index.parquet has 2 rows, manifest.json says 3 samples" in problems
    assert "row count: index.parquet has 2 rows, the index metadata says 3 samples" in problems
    assert "samples.parquet: sample c_walk has no index row" in problems
    assert not any("sha256 differs" in p for p in problems)


def test_unsorted_ids(processed: Path) -> None:
    """Index rows out of order (manifest re-hashed): named by the first pair out of order."""
    vdir = library.resolve_library(processed / "library")
    index = pq.read_table(vdir / "index.parquet")
    _rewrite(vdir, "index.parquet", index.take([1, 0, 2]))
    problems = library.check_library(processed / "library")
    assert "index.parquet: sample_id not sorted and unique: 'b_walk' then 'a_walk' (rows 0, 1)" in problems


@pytest.mark.parametrize("drift", ["extra_column", "retyped_column", "dropped_column"])
def test_schema_drift(processed: Path, drift: str) -> None:
    """An index with an unexpected, retyped or missing column (manifest re-hashed) is schema drift."""
    vdir = library.resolve_library(processed / "library")
    index = pq.read_table(vdir / "index.parquet")
    want = {"extra_column": "index.parquet: unexpected column(s) speed_kmh",
            "retyped_column": "index.parquet: column n_rows is double, expected int64",
            "dropped_column": "index.parquet: column data_sha256 missing"}[drift]
    if drift == "extra_column":
        index = index.append_column("speed_kmh", pa.array([1.0, 2.0, 3.0]))
    elif drift == "retyped_column":
        i = index.schema.get_field_index("n_rows")
        index = index.set_column(i, "n_rows", index.column("n_rows").cast(pa.float64()))
    else:
        index = index.drop(["data_sha256"])
    _rewrite(vdir, "index.parquet", index)
    problems = library.check_library(processed / "library")
    assert any(p.startswith(want) for p in problems), problems


def test_manifest_edit_is_caught(processed: Path) -> None:
    """A manifest whose counts were edited no longer hashes to its version name."""
    vdir = library.resolve_library(processed / "library")
    man = json.loads((vdir / "manifest.json").read_text())
    man["files"]["rejected.parquet"] = "0" * 64
    (vdir / "manifest.json").write_text(json.dumps(man))
    problems = library.check_library(processed / "library")
    assert any(p.startswith("manifest.json: version ") and "the manifest was edited" in p for p in problems)
    assert "rejected.parquet: sha256 differs from manifest.json (file changed or corrupted)" in problems
