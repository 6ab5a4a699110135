"""Property-based tests of every capture reader over mutated real and synthetic files (bench/fuzz_readers.py).

Each case runs the whole ingest job on a mutated seed: it writes an output, or raises an InputError whose
message starts with the file name. Anything else is a bug. The 10,000-case run is
``.venv/bin/python bench/fuzz_readers.py --cases 10000``; here 25 derandomised hypothesis examples per
seed file (300 cases), plus targeted regressions of what the fuzzer found.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.commands.ingest import ingest_file
from pipeline.errors import InputError

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import fuzz_readers  # noqa: E402

SEED_NAMES = ("wide.csv", "wide.csv.gz", "long.csv", "mhad.txt", "synth.trc", "real_markers_walk.trc",
              "real_dataWithBlanksForMissingMarkers.trc", "real_Gait.trc", "real_opencap_subject4_walking1.trc",
              "real_walking2.c3d", "real_PiG_Motion-FlatFoot-Full.c3d", "real_phasespace_sample.c3d")
FUZZ = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


@pytest.fixture(autouse=True, scope="module")
def _no_fsync() -> object:
    """These tests are about reading: the fsyncs of the atomic writes only cost time here."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("os.fsync", lambda fd: None)
        yield


@pytest.fixture(scope="session")
def seeds(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> dict[str, bytes]:
    return fuzz_readers.build_seeds(tmp_path_factory.mktemp("seeds"), shared_data)


def test_seeds_read_cleanly(seeds: dict[str, bytes], tmp_path: Path, config_path: Path) -> None:
    """Every unmutated seed ingests (so the mutations, not the seeds, cause the failures)."""
    assert set(SEED_NAMES) <= set(seeds)
    for name in SEED_NAMES:
        p = tmp_path / name
        p.write_bytes(seeds[name])
        assert fuzz_readers.run_case(p, tmp_path, config_path) == ("passed", None), name


@pytest.mark.parametrize("name", SEED_NAMES)
@FUZZ
@given(data=st.data())
def test_mutated_capture_reads_or_raises_input_error(name: str, seeds: dict[str, bytes], tmp_path: Path,
                                                      config_path: Path, data: st.DataObject) -> None:
    """A mutated capture gives an output or an InputError naming the file; never another exception."""
    mutated, ops = fuzz_readers.mutate(name, seeds[name], lambda n: data.draw(st.integers(0, n - 1)))
    p = tmp_path / "case" / name
    p.parent.mkdir(exist_ok=True)
    p.write_bytes(mutated)
    outcome, detail = fuzz_readers.run_case(p, tmp_path, config_path)
    assert outcome in ("passed", "input_error"), f"{'+'.join(ops)}: {outcome}: {detail}"


@pytest.mark.parametrize(("name", "row"), [("wide.csv", 5), ("long.csv", 30), ("mhad.txt", 7), ("synth.trc", 12),
                                           ("real_markers_walk.trc", 9)])
@pytest.mark.parametrize("garbage", ["abc", "1.5.2", "0x1F"])
def test_garbage_cell_names_its_line(name: str, row: int, garbage: str, seeds: dict[str, bytes], tmp_path: Path,
                                     config_path: Path) -> None:
    """A non-number in a data cell is an InputError naming the file and that cell's line."""
    lines = seeds[name].decode().split("\n")
    sep = "," if "," in lines[row] else "\t" if "\t" in lines[row] else " "
    cells = lines[row].split(sep)
    cells[3] = garbage
    lines[row] = sep.join(cells)
    p = tmp_path / name
    p.write_text("\n".join(lines))
    with pytest.raises(InputError) as info:
        ingest_file(p, tmp_path / "o.parquet", config_path=config_path, marker_set=None)
    assert info.value.line == row + 1 and str(info.value).startswith(str(p))
    assert not (tmp_path / "o.parquet").exists()


@pytest.mark.parametrize("name", ["wide.csv", "long.csv", "mhad.txt", "synth.trc"])
def test_truncated_last_row_names_its_line(name: str, seeds: dict[str, bytes], tmp_path: Path,
                                           config_path: Path) -> None:
    """A capture cut in the middle of its last row names that row's line (a half-copied file)."""
    lines = seeds[name].decode().rstrip("\n").split("\n")
    lines[-1] = lines[-1][:7]
    cut = "\n".join(lines)
    p = tmp_path / name
    p.write_text(cut)
    with pytest.raises(InputError) as info:
        ingest_file(p, tmp_path / "o.parquet", config_path=config_path, marker_set=None)
    assert info.value.line == len(cut.split("\n"))


@pytest.mark.parametrize("name", ["wide.csv", "long.csv", "synth.trc"])
@pytest.mark.parametrize("stamp", ["1e6", "3.0e9"])
def test_one_wrong_late_time_stamp_is_refused_not_resampled(name: str, stamp: str, seeds: dict[str, bytes],
                                                            tmp_path: Path, config_path: Path) -> None:
    """Regression (fuzzer, out of memory): the last row's time stamp mutated to hours later made ingest
    build a uniform grid of millions of samples (12 GB); now an InputError naming the jump."""
    lines = seeds[name].decode().rstrip("\n").split("\n")
    sep = "," if "," in lines[-1] else "\t"
    cells = lines[-1].split(sep)
    cells[1] = stamp
    if name == "long.csv":  # every row of the last frame carries the time
        frame = cells[0]
        lines = [sep.join([c[0], stamp, *c[2:]]) if c[0] == frame else ln
                 for ln, c in ((ln, ln.split(sep)) for ln in lines)]
    else:
        lines[-1] = sep.join(cells)
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as info:
        ingest_file(p, tmp_path / "o.parquet", config_path=config_path, marker_set=None)
    assert "time stamps span" in str(info.value) and str(info.value).startswith(str(p))


@pytest.mark.parametrize(("name", "row", "cell", "value"), [
    ("long.csv", 40, 2, "9" * 40), ("long.csv", 40, 2, "1e300"), ("long.csv", 40, 0, "1e300"),
    ("wide.csv", 9, 0, "1e300"), ("mhad.txt", 8, -2, "1e300"), ("synth.trc", 12, 0, "1e300"),
])
def test_huge_led_id_or_frame_number_names_its_line(name: str, row: int, cell: int, value: str,
                                                    seeds: dict[str, bytes], tmp_path: Path, config_path: Path) -> None:
    """Regression (fuzzer, OverflowError in the long-layout reader): an LED id or frame number too large for
    an int64 key is an InputError naming the line, in every layout."""
    lines = seeds[name].decode().split("\n")
    sep = "," if "," in lines[row] else "\t" if "\t" in lines[row] else " "
    cells = lines[row].split(sep)
    cells[cell] = value
    lines[row] = sep.join(cells)
    p = tmp_path / name
    p.write_text("\n".join(lines))
    with pytest.raises(InputError) as info:
        ingest_file(p, tmp_path / "o.parquet", config_path=config_path, marker_set=None)
    assert info.value.line is not None and str(info.value).startswith(str(p))


@pytest.mark.parametrize("damage", ["flip", "truncate", "crc"])
def test_damaged_gzip_names_the_compressed_byte_offset(damage: str, seeds: dict[str, bytes], tmp_path: Path,
                                                       config_path: Path) -> None:
    """A gzip capture damaged in its deflate data, cut short, or with a wrong CRC names the compressed byte
    offset where decompression fails, never before the damage (the fuzzer's most common error without a
    position)."""
    data = bytearray(seeds["wide.csv.gz"])
    at = {"flip": len(data) // 2, "truncate": len(data) - 40, "crc": len(data) - 6}[damage]
    if damage == "truncate":
        data = data[:at]
    else:
        data[at] ^= 0xFF
    p = tmp_path / "wide.csv.gz"
    p.write_bytes(bytes(data))
    with pytest.raises(InputError) as info:
        ingest_file(p, tmp_path / "o.parquet", config_path=config_path, marker_set=None)
    msg = str(info.value)
    assert "damaged gzip data: decompression fails at compressed byte offset" in msg
    offset = int(msg.split("byte offset ")[1].split()[0])
    assert at - 64 <= offset <= len(data)


@pytest.mark.parametrize("name", ["wide.csv", "long.csv", "mhad.txt"])
def test_quote_in_a_cell_names_its_line(name: str, seeds: dict[str, bytes], tmp_path: Path, config_path: Path) -> None:
    """Regression (fuzzer): a stray double quote made pandas read the rest of the file as one string
    ("EOF inside string", no line); quotes are not special in a numeric capture: the cell's line is named."""
    lines = seeds[name].decode().split("\n")
    sep = "," if "," in lines[10] else " "
    cells = lines[10].split(sep)
    cells[3] = '"' + cells[3]
    lines[10] = sep.join(cells)
    p = tmp_path / name
    p.write_text("\n".join(lines))
    with pytest.raises(InputError) as info:
        ingest_file(p, tmp_path / "o.parquet", config_path=config_path, marker_set=None)
    assert info.value.line == 11, str(info.value)
