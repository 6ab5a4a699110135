"""C3D reader: labels, rate, units, invalid residuals, model outputs dropped, duplicates, no parameters."""

from __future__ import annotations

from pathlib import Path

import ezc3d
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.io.c3d import read_c3d


def _write_c3d(path: Path, labels: tuple[str, ...], pts: np.ndarray, *, rate: float = 100.0,
               units: str = "mm", residual: np.ndarray | None = None, angles: tuple[str, ...] = ()) -> Path:
    """A small C3D with ezc3d: pts (N, M, 3)."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    n, m, _ = pts.shape
    data = np.ones((4, m, n))
    data[:3] = np.transpose(pts, (2, 1, 0))
    c["data"]["points"] = data
    res = np.zeros((1, m, n)) if residual is None else residual.T[None]
    c["data"]["meta_points"] = {"residuals": res, "camera_masks": np.zeros((7, m, n), dtype=bool)}
    if angles:
        c.add_parameter("POINT", "ANGLES", list(angles))
    c.write(str(path))
    return path


def test_labels_rate_units_residuals(tmp_path: Path) -> None:
    """Labels, rate and units come from the parameters; residual < 0 and 0 0 0 are not seen."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(100, 1000, size=(20, 3, 3))
    pts[4, 2] = 0.0
    res = np.zeros((20, 3))
    res[7, 1] = -1.0
    raw = read_c3d(_write_c3d(tmp_path / "a.c3d", ("LASI", "RASI", "LHEE"), pts, rate=250.0, units="m", residual=res))
    assert raw.labels == ("LASI", "RASI", "LHEE") and raw.source_format == "c3d"
    assert raw.nominal_rate_hz == 250.0 and raw.units == "m"
    np.testing.assert_allclose(raw.time_s, np.arange(20) / 250.0)
    nan = np.isnan(raw.positions[..., 0])
    assert nan[4, 2] and nan[7, 1] and nan.sum() == 2
    ok = ~np.isnan(raw.positions)
    np.testing.assert_allclose(raw.positions[ok], pts[ok], rtol=1e-6)


def test_duplicates_made_unique_and_model_outputs_dropped(tmp_path: Path) -> None:
    """Duplicated labels become LASI, LASI_2 with a warning; labels in POINT:ANGLES are dropped."""
    pts = np.full((5, 4, 3), 500.0)
    raw = read_c3d(_write_c3d(tmp_path / "d.c3d", ("LASI", "LASI", "RASI", "LHipAngles"), pts,
                              angles=("LHipAngles",)))
    assert raw.labels == ("LASI", "LASI_2", "RASI")
    assert any("duplicated" in w for w in raw.warnings)


def test_plugin_gait_model_outputs_dropped(shared_data: Path) -> None:
    """The Plug-in Gait file keeps its markers and none of the angles, forces, moments or powers."""
    raw = read_c3d(shared_data / "btkdata" / "PiG_Motion-FlatFoot-Full.c3d")
    assert {"LASI", "RASI", "LPSI", "RPSI", "LKNE", "LANK", "LHEE", "LTOE"} <= set(raw.labels)
    assert not any(lab.endswith(("Angles", "Angle", "Force", "GRF", "Moment", "Power")) for lab in raw.labels)
    assert len(raw.labels) == 193 - 26 - 20 - 18 - 16
    assert raw.nominal_rate_hz == 100.0 and raw.units == "mm" and raw.positions.shape[0] == 315


def test_walking2_residuals(shared_data: Path) -> None:
    """walking2.c3d: 44 labelled markers at 250 Hz, every sample with residual < 0 is NaN."""
    raw = read_c3d(shared_data / "opensim-core" / "walking2.c3d")
    c = ezc3d.c3d(str(shared_data / "opensim-core" / "walking2.c3d"))
    res = c["data"]["meta_points"]["residuals"][0].T
    assert raw.positions.shape == (1249, 44, 3) and raw.nominal_rate_hz == 250.0
    assert np.isnan(raw.positions[res < 0][:, 0]).all()
    assert np.isnan(raw.positions[..., 0]).mean() == pytest.approx(0.50, abs=0.02)


def test_file_without_parameters_reads_numbered(shared_data: Path) -> None:
    """PhaseSpace's sample without a parameter section: 40 numbered points, 30 Hz, point 40 never valid."""
    raw = read_c3d(shared_data / "btkdata" / "phasespace_sample.c3d")
    assert raw.labels == tuple(f"point_{i:02d}" for i in range(1, 41))
    assert raw.positions.shape == (701, 40, 3) and raw.nominal_rate_hz == 30.0
    assert np.isnan(raw.positions[:, 39]).all()
    assert np.isnan(raw.positions[..., 0]).mean() == pytest.approx(0.046, abs=0.005)
    assert any("no parameter section" in w for w in raw.warnings)


@pytest.mark.parametrize("content", [b"", b"\x00" * 600, bytes(range(256)) * 4])
def test_garbage_is_an_input_error(tmp_path: Path, content: bytes) -> None:
    """Empty or garbage .c3d files raise InputError, not a crash."""
    p = tmp_path / "g.c3d"
    p.write_bytes(content)
    with pytest.raises(InputError):
        read_c3d(p)


# --- damaged files: checked before ezc3d, ezc3d in a child process with a time limit -------------------

BAD = Path(__file__).resolve().parent / "data" / "bad"


def _small_c3d(tmp_path: Path) -> bytes:
    """Bytes of a valid 3-marker, 5-frame C3D written by ezc3d (Intel, float frames)."""
    pts = np.full((5, 3, 3), 500.0)
    return _write_c3d(tmp_path / "ok.c3d", ("LASI", "RASI", "LHEE"), pts).read_bytes()


def _record(data: bytes, name: bytes) -> int:
    """Byte offset of the parameter record called ``name`` (its name-length byte)."""
    return data.index(name, 512) - 2


@pytest.fixture()
def hang_c3d(tmp_path: Path) -> tuple[Path, int]:
    """(file, record offset): a small C3D whose ANALOG:FORMAT dimension count and first dimensions are
    overwritten with 7f 80 ff 80, as the fuzzer did to a cut of walking2.c3d: 127 dimensions, which made
    ``ezc3d.c3d()`` loop for hours. Built here from a synthetic C3D (no real capture is copied)."""
    data = _write_c3d(tmp_path / "ok.c3d", ("LASI", "RASI", "LHEE"), np.full((5, 3, 3), 500.0)).read_bytes()
    off = _record(data, b"FORMAT")
    dims = off + 2 + (data[off] & 0x7F) + 2 + 1   # name length, group id, name, next pointer, type
    out = tmp_path / "ezc3d_hang_dimensions.c3d"
    out.write_bytes(data[:dims] + bytes([0x7F, 0x80, 0xFF, 0x80]) + data[dims + 4:])
    return out, off


def test_ezc3d_hang_is_refused_before_ezc3d(hang_c3d: tuple[Path, int]) -> None:
    """Regression (fuzzer): the C3D whose ANALOG:FORMAT dimension count was overwritten (127 dimensions,
    ezc3d loops for hours) is an InputError naming the record's byte offset, without calling ezc3d."""
    path, off = hang_c3d
    with pytest.raises(InputError) as info:
        read_c3d(path, timeout_s=5.0)
    msg = str(info.value)
    assert f"byte offset {off}" in msg and "'FORMAT'" in msg and "127 dimensions" in msg


def test_reader_that_hangs_is_stopped_by_the_configured_timeout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               config_path: Path,
                                                               hang_c3d: tuple[Path, int]) -> None:
    """With the parameter check switched off, ezc3d hangs on the damaged file: walklib ingest stops it
    after [ingest] c3d_read_timeout_s and reports one error line naming the file; no output."""
    from click.testing import CliRunner

    from pipeline.cli import main

    monkeypatch.setattr("pipeline.io.c3d._check_parameters", lambda *a: None)
    cfg = tmp_path / "pipeline.toml"
    text = config_path.read_text()
    assert "c3d_read_timeout_s = 60.0" in text
    cfg.write_text(text.replace("c3d_read_timeout_s = 60.0", "c3d_read_timeout_s = 1.5"))
    out = tmp_path / "o.parquet"
    r = CliRunner().invoke(main, ["ingest", str(hang_c3d[0]), "-o", str(out),
                                  "--config", str(cfg)])
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert r.exit_code == 1 and len(errors) == 1, r.output
    assert "ezc3d_hang_dimensions.c3d" in errors[0] and "did not finish within 1.5 s" in errors[0]
    assert not out.exists()


def test_reader_crash_in_the_child_is_an_input_error() -> None:
    """A reader that segfaults kills only its child process: the caller gets an InputError naming the signal."""
    import faulthandler

    from pipeline.io.c3d import run_isolated

    with pytest.raises(InputError, match="crashed \\(SIGSEGV\\)"):
        run_isolated(faulthandler._sigsegv, (), timeout_s=30.0, path="x.c3d", what="ezc3d")
    assert run_isolated(sum, ([1, 2, 3],), timeout_s=30.0, path="x.c3d", what="sum") == 6


def test_truncated_frame_data_names_the_frame(tmp_path: Path) -> None:
    """A C3D cut inside its frame data names the first incomplete frame (ezc3d silently returned fewer frames)."""
    data = _write_c3d(tmp_path / "ok.c3d", ("LASI", "RASI", "LHEE"), np.full((5, 3, 3), 500.0)).read_bytes()
    start = (int.from_bytes(data[16:18], "little") - 1) * 512   # header word 9: first data block
    frame_bytes = 3 * 4 * 4                                      # 3 points x (x, y, z, residual) x float32
    cut = tmp_path / "truncated_frames.c3d"
    cut.write_bytes(data[:start + 2 * frame_bytes + 20])          # inside frame 3
    with pytest.raises(InputError) as info:
        read_c3d(cut)
    assert info.value.frame == 3 and "truncated" in str(info.value)


def _set(data: bytes, offset: int, value: bytes) -> bytes:
    return data[:offset] + value + data[offset + len(value):]


DAMAGE = {
    # name: (how to damage the bytes of _small_c3d, words the message must hold)
    "parameter pointer 1": (lambda d: _set(d, 0, b"\x01"), "parameter section pointer 1"),
    "parameter section past the end": (lambda d: _set(d, 512 + 2, b"\xff"), "has 255 blocks"),
    "processor type": (lambda d: _set(d, 512 + 3, b"\x07"), "processor type 7"),
    "group id 0": (lambda d: _set(d, _record(d, b"RATE") + 1, b"\x00"), "group id 0"),
    "data type 3": (lambda d: _set(d, _record(d, b"UNITS") + 2 + 5 + 2, b"\x03"), "data type 3"),
    "8 dimensions": (lambda d: _set(d, _record(d, b"UNITS") + 2 + 5 + 3, b"\x08"), "8 dimensions"),
    "huge dimensions": (lambda d: _set(d, _record(d, b"LABELS") + 2 + 6 + 4, b"\xff\xff"), "run past the end"),
    "offset outside": (lambda d: _set(d, _record(d, b"UNITS") + 2 + 5, b"\xff\x7f"), "offset to the next record"),
    "data inside parameters": (lambda d: _set(d, 16, b"\x02\x00"), "inside the parameter section"),
    "analog channels 0": (lambda d: _set(_set(d, 4, b"\x04\x00"), 18, b"\x00\x00"), "0 per channel"),
    "last before first": (lambda d: _set(d, 6, b"\x09\x00"), "is before first frame"),
    "scale factor NaN": (lambda d: _set(d, 12, b"\x00\x00\xc0\x7f"), "scale factor nan"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_header_or_parameters_name_the_byte(tmp_path: Path, damage: str) -> None:
    """One impossible header or parameter field is an InputError naming its byte offset (or frame)."""
    good = _small_c3d(tmp_path)
    fn, words = DAMAGE[damage]
    bad = fn(good)
    assert bad != good and len(bad) == len(good)
    p = tmp_path / "bad.c3d"
    p.write_bytes(bad)
    with pytest.raises(InputError) as info:
        read_c3d(p)
    assert words in str(info.value) and ("byte offset" in str(info.value) or info.value.frame is not None)


def test_in_process_reading_gives_the_same_capture(shared_data: Path) -> None:
    """c3d_read_timeout_s = 0 reads in this process: the same capture as through the child process."""
    f = shared_data / "opensim-core" / "walking2.c3d"
    a, b = read_c3d(f), read_c3d(f, timeout_s=0)
    assert a.labels == b.labels and a.nominal_rate_hz == b.nominal_rate_hz
    np.testing.assert_array_equal(a.positions, b.positions)


@pytest.mark.parametrize("rate", [b"\x00\x00\x00\x00", b"\x00\x00\xc0\x7f", b"\x00\x00\x80\xbf"])
def test_parameterless_file_needs_a_header_rate(shared_data: Path, tmp_path: Path, rate: bytes) -> None:
    """Regression (fuzzer): PhaseSpace's parameterless C3D with a header frame rate of 0, NaN or -1 made the
    c3d package divide by zero or assert; now an InputError naming the header bytes."""
    data = (shared_data / "btkdata" / "phasespace_sample.c3d").read_bytes()
    p = tmp_path / "norate.c3d"
    p.write_bytes(_set(data, 20, rate))
    with pytest.raises(InputError, match="header byte offset 20: frame rate"):
        read_c3d(p)
