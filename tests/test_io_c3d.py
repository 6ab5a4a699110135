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
