"""Trial ids from file names are checked, and no stage writes outside its output folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.io.artifacts import check_trial_id, trial_id

ODD_NAMES = ["a b", "..", "...", ".hidden", "-dash", "x..y", "semi;colon", "quote'", "tab\tname", "star*", "ütf",
             "back\\slash", "new\nline"]


@pytest.mark.parametrize("tid", ODD_NAMES)
def test_odd_trial_ids_are_refused(tid: str) -> None:
    """Ids with separators, '..', a leading dot or dash, blanks or shell characters raise InputError."""
    with pytest.raises(InputError):
        check_trial_id(tid)


@pytest.mark.parametrize(("name", "tid"), [("p175_slow.csv.gz", "p175_slow"), ("a.b-c_1.trc", "a.b-c_1"),
                                           ("w.truth.parquet", "w"), ("x.qc.json", "x"), ("T01.C3D", "T01")])
def test_plain_names_give_their_stem(name: str, tid: str) -> None:
    """Plain capture and artefact names give their stem (capture suffix, .qc/.truth removed)."""
    assert trial_id(Path("raw") / name) == tid


def test_path_separators_never_reach_the_id(tmp_path: Path) -> None:
    """Only the file name counts: a path with '..' components gives the plain stem, never a path."""
    assert trial_id(tmp_path / "sub" / ".." / "walk.csv") == "walk"
    with pytest.raises(InputError):
        trial_id(tmp_path / "..csv")


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def test_stages_write_only_in_their_output_folder(walk_capture: Path, tmp_path: Path) -> None:
    """ingest, clean and kinematics over folders holding oddly named files: the good file is processed,
    each odd one is an error line, and nothing appears outside the output folders."""
    raw = tmp_path / "raw"
    raw.mkdir()
    odd = ["..csv.gz", "a b.csv.gz", "-x.csv.gz", "semi;colon.csv.gz", "x..y.csv.gz", "ütf.csv.gz"]
    for n in ["good.csv.gz", *odd]:
        shutil.copy(walk_capture, raw / n)
    work = tmp_path / "work"  # the only place stages may write
    before = _tree(tmp_path)
    runner = CliRunner()
    res = runner.invoke(main, ["ingest", str(raw), "-o", str(work / "ingested")])
    assert res.exit_code == 1
    assert f"ingest: 1 ok, {len(odd)} failed" in res.output
    assert sorted(p.name for p in (work / "ingested").iterdir()) == ["good.parquet"]

    # the next stages, fed folders with oddly named copies of good artefacts
    ing = tmp_path / "ing_odd"
    ing.mkdir()
    for n in ["good", "a b", "-x", "semi;colon", "x..y"]:
        shutil.copy(work / "ingested" / "good.parquet", ing / f"{n}.parquet")
    res = runner.invoke(main, ["clean", str(ing), "-o", str(work / "tracks")])
    assert res.exit_code == 1 and "clean: 1 ok, 4 failed" in res.output, res.output
    assert {p.name for p in (work / "tracks").iterdir()} <= {"good.parquet", "good.qc.json"}
    trk = tmp_path / "trk_odd"
    trk.mkdir()
    for n in ["good", "a b", "x..y"]:
        shutil.copy(work / "tracks" / "good.parquet", trk / f"{n}.parquet")
    res = runner.invoke(main, ["kinematics", str(trk), "-o", str(work / "kinematics")])
    assert "kinematics: 1 ok, 2 failed" in res.output, res.output
    assert {p.name for p in (work / "kinematics").iterdir()} == {"good.parquet", "good.json"}

    after = _tree(tmp_path)
    new = {p for p in after - before if not (p == "work" or p.startswith("work/") or p.startswith(("ing_odd", "trk_odd")))}
    assert new == set(), new
    # no temp files left anywhere (a failed job leaves nothing under the target name or beside it)
    assert not [p for p in after if Path(p).name.endswith(".tmp")]


def test_single_file_output_stays_where_asked(walk_capture: Path, tmp_path: Path) -> None:
    """``-o x.parquet`` writes exactly that file (and its folder), nothing beside it but the output."""
    before = _tree(tmp_path)
    res = CliRunner().invoke(main, ["ingest", str(walk_capture), "-o", str(tmp_path / "o" / "walk.parquet")])
    assert res.exit_code == 0, res.output
    assert _tree(tmp_path) - before == {"o", "o/walk.parquet"}
