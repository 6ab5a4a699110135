"""Scale: the dask backend of the per-file stages gives the serial run's bytes; the library builds in bounded memory."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.capture.synth import SynthConfig
from pipeline.cli import main
from pipeline.commands.synth import write_capture
from pipeline.io import artifacts

ROOT = Path(__file__).resolve().parent.parent


def _sha(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _pin_code_version(version: str) -> None:
    """Run on each dask worker: the provenance code version the test process recorded (see below)."""
    artifacts._VERSION_CACHE = version  # noqa: SLF001


@pytest.fixture(scope="module")
def captures(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three short, low-rate synthetic captures (different people, speeds, seeds)."""
    raw = tmp_path_factory.mktemp("raw")
    for i, (h, v) in enumerate([(1.60, 0.9), (1.75, 1.1), (1.85, 1.3)]):
        cfg = SynthConfig(height_m=h, speed_mps=v, seed=i, rate_hz=60.0, steady_cycles=1, stand_s=0.5)
        write_capture(cfg, [], raw / f"p{int(h * 100)}_s{i}.csv.gz", "test")
    return raw


def _run(*args: str) -> None:
    res = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert res.exit_code == 0, res.output


def test_dask_backend_is_byte_identical_to_serial(captures: Path, tmp_path: Path) -> None:
    """ingest and clean of 3 captures on a 2-worker LocalCluster write the serial run's bytes (sha256)."""
    from dask.distributed import Client, LocalCluster

    # provenance records the git commit; other engineers commit in this tree while the test runs, so the
    # workers are given the version this process recorded (a different checkout would differ: rightly)
    version = artifacts.code_version()
    serial, dist = tmp_path / "serial", tmp_path / "dask"
    _run("ingest", str(captures), "-o", str(serial / "ingested"))
    _run("clean", str(serial / "ingested"), "-o", str(serial / "tracks"))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            assert len(client.run(_pin_code_version, version)) == 2
        addr = cluster.scheduler_address
        _run("ingest", str(captures), "-o", str(dist / "ingested"), "--backend", "dask", "--scheduler", addr)
        _run("clean", str(dist / "ingested"), "-o", str(dist / "tracks"), "--backend", "dask", "--scheduler", addr)
    for stage, n in (("ingested", 3), ("tracks", 6)):  # tracks: the Parquet and its .qc.json
        a, b = _sha(serial / stage), _sha(dist / stage)
        assert len(a) == n and a == b, stage


def test_dask_unreachable_scheduler_is_one_line(captures: Path, tmp_path: Path) -> None:
    """A scheduler that does not answer gives one error line naming it, no traceback, no output."""
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        res = CliRunner().invoke(main, ["ingest", str(captures), "-o", str(tmp_path / "out"), "--backend", "dask",
                                        "--scheduler", "tcp://127.0.0.1:9"])
    assert res.exit_code != 0
    assert "cannot reach the dask scheduler at tcp://127.0.0.1:9" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "out").exists()


def test_dask_without_scheduler_is_a_usage_error(captures: Path, tmp_path: Path) -> None:
    """--backend dask without --scheduler says what is missing."""
    res = CliRunner().invoke(main, ["ingest", str(captures), "-o", str(tmp_path / "o"), "--backend", "dask"])
    assert res.exit_code == 2 and "--scheduler" in res.output


def test_library_memory_does_not_grow_with_n(tmp_path: Path) -> None:
    """Peak memory of building a library of 40 samples grows far less than holding 32 more samples (streamed)."""
    script = ROOT / "bench" / "bench_memory.py"
    out = tmp_path / "mem.json"
    subprocess.run([sys.executable, str(script), "--sizes", "8", "40", "--rows", "10000", "--synthetic",
                    "--json", str(out), "--work", str(tmp_path / "work")], check=True, capture_output=True, cwd=ROOT)
    res = json.loads(out.read_text())
    small, large = res["runs"]
    per_sample = res["sample_in_memory_bytes"]
    # holding every sample would add (40 - 8) samples' frames; allow a quarter of that
    assert large["peak_growth_bytes"] - small["peak_growth_bytes"] < 0.25 * (40 - 8) * per_sample, res
    assert large["n_samples"] == 40 and small["n_samples"] == 8
