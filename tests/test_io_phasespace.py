"""PhaseSpace readers: wide CSV (time_s / Unix timestamp, gzip), long CSV, MHAD text, not-seen rules."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.ingest import IngestConfig, to_uniform_grid
from pipeline.io.phasespace import read_phasespace, sniff_layout

RNG_SEED = 7


def _positions(n: int, n_leds: int) -> np.ndarray:
    """(n, n_leds, 3) smooth, distinct LED tracks [mm] (never exactly 0 0 0)."""
    t = np.arange(n)[:, None]
    led = np.arange(n_leds)[None, :]
    x = 100.0 + 10.0 * led + 5.0 * np.sin(0.1 * t + led)
    y = 900.0 - 40.0 * led + 3.0 * np.cos(0.07 * t)
    z = 2.0 * t + 7.0 * led
    return np.stack([x, y, z], axis=-1).astype(float)


def _write_wide(path: Path, pos: np.ndarray, time: np.ndarray, *, time_col: str = "time_s",
                cond: np.ndarray | None = None, ids: list[int] | None = None, header_extra: str = "") -> Path:
    n, m, _ = pos.shape
    ids = ids or list(range(m))
    cond = np.ones((n, m)) if cond is None else cond
    head = ["frame", time_col] + [f"{i}_{a}" for i in ids for a in ("x", "y", "z", "cond")]
    rows = [",".join(head)]
    for k in range(n):
        cells = [str(k + 1), repr(float(time[k]))]
        for j in range(m):
            cells += [f"{pos[k, j, 0]:.4f}", f"{pos[k, j, 1]:.4f}", f"{pos[k, j, 2]:.4f}", f"{cond[k, j]:g}"]
        rows.append(",".join(cells))
    text = header_extra + "\n".join(rows) + "\n"
    if path.name.endswith(".gz"):
        path.write_bytes(gzip.compress(text.encode(), mtime=0))
    else:
        path.write_text(text)
    return path


def test_wide_layout_reads_positions_and_times(tmp_path: Path) -> None:
    """A wide CSV gives LED ids as labels, (N, M, 3) mm positions and times from 0, Y up."""
    pos = _positions(50, 4)
    t = 12.5 + np.arange(50) / 480.0
    raw = read_phasespace(_write_wide(tmp_path / "w.csv", pos, t, ids=[3, 5, 7, 11]))
    assert raw.source_format == "phasespace_csv_wide"
    assert raw.labels == ("3", "5", "7", "11") and raw.label_kind == "led_id"
    assert raw.positions.shape == (50, 4, 3)
    np.testing.assert_allclose(raw.positions, pos, atol=1e-4)
    np.testing.assert_allclose(raw.time_s, np.arange(50) / 480.0, atol=1e-9)
    assert raw.units == "mm" and raw.up_axis == "+y"


def test_not_seen_rules(tmp_path: Path) -> None:
    """cond <= 0, exactly 0 0 0, NaN and Inf all become NaN; other samples stay."""
    pos = _positions(20, 3)
    cond = np.ones((20, 3))
    cond[2, 0] = 0.0
    cond[3, 0] = -1.0
    pos[4, 1] = 0.0
    pos[5, 2, 1] = np.nan
    pos[6, 2, 0] = np.inf
    raw = read_phasespace(_write_wide(tmp_path / "w.csv", pos, np.arange(20) / 100.0, cond=cond))
    nan = np.isnan(raw.positions[..., 0])
    expected = np.zeros((20, 3), bool)
    expected[[2, 3], 0] = True
    expected[4, 1] = True
    expected[[5, 6], 2] = True
    np.testing.assert_array_equal(nan, expected)
    assert any("NaN/Inf" in w for w in raw.warnings)


def test_wide_unix_timestamp_and_gzip(tmp_path: Path) -> None:
    """A Unix `timestamp` column (seconds or milliseconds) gives times from 0; .csv.gz is read the same."""
    pos = _positions(30, 2)
    t = 1_331_765_430.25 + np.arange(30) / 480.0
    raw = read_phasespace(_write_wide(tmp_path / "w.csv.gz", pos, t, time_col="timestamp"))
    np.testing.assert_allclose(raw.time_s, np.arange(30) / 480.0, atol=2e-6)
    raw_ms = read_phasespace(_write_wide(tmp_path / "ms.csv", pos, t * 1000.0, time_col="timestamp"))
    np.testing.assert_allclose(raw_ms.time_s, np.arange(30) / 480.0, atol=2e-6)


def test_comment_gives_nominal_rate(tmp_path: Path) -> None:
    """A `# rate_hz = 480` comment before the header is the nominal rate."""
    raw = read_phasespace(_write_wide(tmp_path / "w.csv", _positions(5, 1), np.arange(5) / 480.0,
                                      header_extra="# PhaseSpace OWL log\n# rate_hz = 480\n"))
    assert raw.nominal_rate_hz == 480.0


def test_long_layout_matches_wide(tmp_path: Path) -> None:
    """The long layout (row per LED per frame, LEDs missing from a frame = not seen) equals the wide one."""
    pos = _positions(10, 3)
    t = np.arange(10) / 240.0
    lines = ["frame,time,id,x,y,z,cond"]
    for k in range(10):
        for j, led in enumerate([0, 4, 9]):
            if (k, led) == (5, 4):
                continue  # not reported in this frame
            c = -1 if (k, led) == (6, 9) else 1
            lines.append(f"{k},{float(t[k])!r},{led},{pos[k, j, 0]},{pos[k, j, 1]},{pos[k, j, 2]},{c}")
    p = tmp_path / "long.csv"
    p.write_text("\n".join(lines) + "\n")
    raw = read_phasespace(p)
    assert raw.source_format == "phasespace_csv_long" and raw.labels == ("0", "4", "9")
    exp = pos.copy()
    exp[5, 1] = np.nan
    exp[6, 2] = np.nan
    np.testing.assert_allclose(raw.positions, exp, atol=1e-9)
    np.testing.assert_allclose(raw.time_s, t)


def _write_mhad(path: Path, pos: np.ndarray, stamps: np.ndarray) -> Path:
    lines = []
    for k in range(pos.shape[0]):
        coords = " ".join(f"{v:.3f}" for v in pos[k].ravel())
        lines.append(f"{coords} {k} {stamps[k]:.6f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_mhad_text_with_uneven_stamps(tmp_path: Path) -> None:
    """MHAD text: 43 LEDs x (x y z), frame, Unix timestamp; occluded LEDs (0 0 0) are NaN."""
    rng = np.random.default_rng(RNG_SEED)
    n = 200
    pos = _positions(n, 43)
    pos[10:20, 5] = 0.0
    stamps = 1.3e9 + np.cumsum(np.r_[0.0, rng.uniform(0.8, 1.2, n - 1) / 471.0])
    raw = read_phasespace(_write_mhad(tmp_path / "moc_s01_a01_r01.txt", pos, stamps))
    assert raw.source_format == "phasespace_mhad" and len(raw.labels) == 43
    assert raw.nominal_rate_hz == 480.0
    assert np.isnan(raw.positions[10:20, 5]).all() and not np.isnan(raw.positions[20:, 5]).any()
    np.testing.assert_allclose(raw.time_s, stamps - stamps[0], atol=2e-6)


def test_uneven_stamps_are_resampled_linearly_without_bridging() -> None:
    """Jittered stamps with a dropped frame: linear motion is reproduced on the grid, gaps stay NaN."""
    rng = np.random.default_rng(RNG_SEED)
    n = 400
    dt = 1 / 471.0
    t = np.arange(n) * dt + rng.uniform(-0.2, 0.2, n) * dt  # intervals 0.6-1.4 dt
    t[0] = 0.0
    t = np.delete(t, 200)  # a dropped frame: a 2-interval hole
    pos = np.stack([1.0 + 2.0 * t, -3.0 * t, 0.5 + 0 * t], axis=-1)[:, None, :].repeat(2, axis=1)
    pos[100, 1] = np.nan  # a not-seen sample of marker 1
    out, rate, info = to_uniform_grid(t, pos, 480.0, IngestConfig())
    assert info["resampled"] is True
    assert rate == pytest.approx(1 / np.median(np.diff(t)), rel=1e-9)
    grid = np.arange(out.shape[0]) / rate
    ok = np.isfinite(out[:, 0, 0])
    np.testing.assert_allclose(out[ok, 0, 0], 1.0 + 2.0 * grid[ok], atol=1e-12)
    # the hole of the dropped frame is not bridged, the not-seen sample is not bridged
    hole = (grid > t[199]) & (grid < t[200])
    assert hole.any() and np.isnan(out[hole, 0, 0]).all()
    near = (grid > t[99]) & (grid < t[101])
    assert np.isnan(out[near, 1, 0]).all() and np.isfinite(out[near, 0, 0]).all()
    assert ok.mean() > 0.98


def test_even_stamps_are_kept_at_the_nominal_rate() -> None:
    """Stamps within a quarter interval of a 480 Hz grid are not resampled; the rate is the nominal."""
    rng = np.random.default_rng(RNG_SEED)
    t = np.arange(300) / 480.0 + rng.uniform(-0.1, 0.1, 300) / 480.0
    t -= t[0]
    pos = rng.normal(size=(300, 2, 3))
    out, rate, info = to_uniform_grid(t, pos, 480.0, IngestConfig())
    assert info["resampled"] is False and rate == 480.0
    np.testing.assert_array_equal(out, pos)


def test_mhad_rate_is_measured_not_nominal() -> None:
    """MHAD-like stamps at 471 Hz (nominal 480) keep the measured 471 Hz, not the nominal."""
    t = np.arange(1000) / 471.0
    _, rate, info = to_uniform_grid(t, np.zeros((1000, 1, 3)), 480.0, IngestConfig())
    assert info["resampled"] is False and rate == pytest.approx(471.0, rel=1e-9)


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("frame,time_s,0_x,0_y,0_z,0_cond\n1,0.0,1,2,3,1\n2,0.01,1,2\n", 3, "truncated"),
        ("frame,time_s,0_x,0_y,0_z,0_cond\n1,0.0,1,2,3,1\n2,0.01,1,abc,3,1\n", 3, "not a number"),
        ("frame,time_s,0_x,0_y,0_z,0_cond\n1,0.0,1,2,3,1\n1,0.01,1,2,3,1\n", 3, "repeats"),
        ("frame,time_s,0_x,0_y,0_z,0_cond\n2,0.0,1,2,3,1\n1,0.01,1,2,3,1\n", 3, "backwards"),
        ("frame,time_s,0_x,0_y,0_z,0_cond\n1,0.0,1,2,3,1\n2,nan,1,2,3,1\n", 3, "time is nan"),
        ("frame,time_s,0_x,0_y,0_z,0_cond\n1,0.0,1,2,3,1\n2,0.0,1,2,3,1\n", 3, "time repeats"),
        ("frame,time_s,0_x,0_y,0_q\n", 1, "is not <led>_x"),
        ("frame,time,id,x,y,z,cond\n1,0.0,3,1,2,3,1\n1,0.0,3,1,2,3,1\n", 3, "appears twice"),
        ("frame,time,id,x,y,z,cond\n2,0.0,3,1,2,3,1\n1,0.01,3,1,2,3,1\n", 3, "backwards"),
    ],
)
def test_malformed_lines_name_the_line(tmp_path: Path, text: str, line: int, what: str) -> None:
    """Each malformed CSV raises InputError naming the line and what is wrong."""
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError) as info:
        read_phasespace(p)
    assert info.value.line == line, str(info.value)
    assert what in str(info.value)


def test_sniffing_layouts() -> None:
    """The layout is told from the first non-comment line."""
    assert sniff_layout("frame,time_s,0_x\n") == "phasespace_csv_wide"
    assert sniff_layout("# c\nframe,time,id,x,y,z,cond\n") == "phasespace_csv_long"
    assert sniff_layout("1 2 3 4 5 6 0 1.3e9\n") == "phasespace_mhad"
    assert sniff_layout("hello world\n") == "unknown"


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(min_value=1, max_value=12),
    ids=st.lists(st.integers(min_value=0, max_value=60), min_size=1, max_size=5, unique=True),
    seed=st.integers(min_value=0, max_value=2**16),
)
def test_wide_roundtrip_property(tmp_path_factory: pytest.TempPathFactory, n: int, ids: list[int], seed: int) -> None:
    """Any wide CSV reads back its seen samples exactly and NaN exactly where cond <= 0."""
    rng = np.random.default_rng(seed)
    pos = np.round(rng.uniform(-3000, 3000, size=(n, len(ids), 3)), 4)
    cond = rng.choice([-1.0, 0.0, 1.0, 7.5], size=(n, len(ids)))
    path = tmp_path_factory.mktemp("prop") / "w.csv"
    raw = read_phasespace(_write_wide(path, pos, np.arange(n) / 100.0, cond=cond, ids=ids))
    order = np.argsort(ids)
    seen = cond[:, order] > 0
    assert raw.labels == tuple(str(i) for i in sorted(ids))
    np.testing.assert_array_equal(np.isnan(raw.positions[..., 0]), ~seen)
    np.testing.assert_allclose(raw.positions[seen], pos[:, order][seen], atol=1e-9)
