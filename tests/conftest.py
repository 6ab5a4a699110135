"""Shared test fixtures: paths to the project, its configs and the real captures in ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("WALKLIB_SHARED_DATA", ROOT.parent / "shared" / "data"))
CONFIG = ROOT / "configs" / "pipeline.toml"

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real captures (../shared/data); CI has them beside the checkout."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real captures not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def config_path() -> Path:
    return CONFIG


@pytest.fixture(scope="session")
def walk_capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic capture (30 Hz, no occlusion) made once for the tests that only read or copy it."""
    from click.testing import CliRunner

    from pipeline.cli import main

    out = tmp_path_factory.mktemp("raw") / "walk.csv.gz"
    res = CliRunner().invoke(main, ["synth", "-o", str(out), "--rate-hz", "30", "--occlusion", "none"])
    assert res.exit_code == 0, res.output
    return out
