"""TRC reader: padded headers, blank cells, NumFrames mismatch, start time, units, extra fields."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.io.trc import read_trc

HEAD = ("PathFileType  4\t(X/Y/Z)\tx.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
        "  100.0\t\t  100.0\t\t    {nf}\t\t     2\t\t {units}\t  100.0\t      1\t    {nf}\n"
        "Frame#\tTime\tR.ASIS\t\t\tL.Heel\t\t\t\n"
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t\n\n")


def _trc(path: Path, rows: list[str], *, nf: int | None = None, units: str = "mm") -> Path:
    path.write_text(HEAD.format(nf=len(rows) if nf is None else nf, units=units) + "\n".join(rows) + "\n")
    return path


def test_padded_header_blank_cells_start_time(tmp_path: Path) -> None:
    """Space-padded values are read, blank cells are NaN, a non-zero start time is shifted to 0."""
    rows = [f"{k + 1}\t{0.5 + k / 100:.2f}\t{k}.0\t1000.0\t5.0\t" + ("\t\t" if k == 1 else f"{k}.5\t60.0\t7.0")
            for k in range(4)]
    raw = read_trc(_trc(tmp_path / "a.trc", rows))
    assert raw.labels == ("R.ASIS", "L.Heel") and raw.nominal_rate_hz == 100.0 and raw.units == "mm"
    np.testing.assert_allclose(raw.time_s, [0.0, 0.01, 0.02, 0.03], atol=1e-12)
    assert raw.source_start_s == 0.5
    assert np.isnan(raw.positions[1, 1]).all() and not np.isnan(raw.positions[[0, 2, 3], 1]).any()
    assert raw.positions[2, 0, 0] == 2.0
    assert raw.warnings == []


def test_numframes_mismatch_warns_and_trusts_rows(tmp_path: Path) -> None:
    """NumFrames disagreeing with the rows is a warning; every row is read."""
    rows = [f"{k + 1}\t{k / 100:.2f}\t1\t2\t3\t4\t5\t6" for k in range(5)]
    raw = read_trc(_trc(tmp_path / "a.trc", rows, nf=9, units="m"))
    assert raw.positions.shape == (5, 2, 3) and raw.units == "m"
    assert any("NumFrames says 9" in w for w in raw.warnings)


def test_extra_unnamed_fields_are_ignored(tmp_path: Path) -> None:
    """Values past the named markers (unnamed trajectories) are ignored with a warning."""
    rows = [f"{k + 1}\t{k / 100:.2f}\t1\t2\t3\t4\t5\t6\t\t\t\t9\t9\t9" for k in range(3)]
    raw = read_trc(_trc(tmp_path / "a.trc", rows))
    assert raw.positions.shape == (3, 2, 3)
    assert any("past the 2 named markers" in w for w in raw.warnings)


@pytest.mark.parametrize(
    ("row2", "what"),
    [("2\t0.01\t1\t2\t3", "truncated"), ("2\t0.01\t1\tx\t3\t4\t5\t6", "not a number"),
     ("1\t0.01\t1\t2\t3\t4\t5\t6", "repeats"), ("2\t0.00\t1\t2\t3\t4\t5\t6", "time")],
)
def test_bad_rows_name_the_line(tmp_path: Path, row2: str, what: str) -> None:
    """Truncated, non-numeric, repeated-frame and repeated-time rows are errors naming line 8."""
    rows = ["1\t0.00\t1\t2\t3\t4\t5\t6", row2]
    with pytest.raises(InputError) as info:
        read_trc(_trc(tmp_path / "a.trc", rows))
    assert info.value.line == 8 and what in str(info.value)


def test_markers_walk(shared_data: Path) -> None:
    """markers_walk.trc: 41 markers, 238 frames, 100 Hz, mm, no gaps."""
    raw = read_trc(shared_data / "opensim-core" / "markers_walk.trc")
    assert raw.positions.shape == (238, 41, 3) and raw.nominal_rate_hz == 100.0 and raw.units == "mm"
    assert not np.isnan(raw.positions).any()


def test_blanks_for_missing(shared_data: Path) -> None:
    """dataWithBlanksForMissingMarkers.trc: blank cells give about 81 % missing."""
    raw = read_trc(shared_data / "opensim-core" / "dataWithBlanksForMissingMarkers.trc")
    assert raw.positions.shape == (464, 40, 3)
    assert np.isnan(raw.positions[..., 0]).mean() == pytest.approx(0.81, abs=0.03)


def test_gait_trc_unnamed_trajectories(shared_data: Path) -> None:
    """Gait.trc: 33 named markers (NumMarkers says 66): extra fields ignored, about 45 % missing."""
    raw = read_trc(shared_data / "btkdata" / "Gait.trc")
    assert raw.positions.shape == (487, 33, 3)
    assert np.isnan(raw.positions[..., 0]).mean() == pytest.approx(0.45, abs=0.05)
