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
