"""``walklib ingest``: captures (PhaseSpace CSV/MHAD text, C3D, TRC) -> processed/ingested/<trial>.parquet."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import click

from pipeline.commands._common import config_option, parallel_options, run_stage_command
from pipeline.config import load_section, section_sha256
from pipeline.errors import InputError
from pipeline.ingest import IngestConfig, RawCapture, ingest_capture
from pipeline.io import artifacts
from pipeline.io.markersets import MARKERS_DIR, MarkerSet, detect_marker_set, load_all, load_marker_set

PATTERNS = ("*.csv", "*.csv.gz", "*.txt", "*.txt.gz", "*.c3d", "*.trc", "*.trc.gz")


def read_capture(path: str | Path, cfg: IngestConfig | None = None) -> RawCapture:
    """Read any supported capture file, choosing the reader from the name (and the content)."""
    cfg = cfg or IngestConfig()
    p = Path(path)
    name = p.name.lower()
    if not p.is_file():
        raise InputError(p, "file not found" if not p.exists() else "not a file")
    if name.endswith(".c3d"):
        from pipeline.io.c3d import read_c3d

        return read_c3d(p, timeout_s=cfg.c3d_read_timeout_s)
    if name.endswith((".trc", ".trc.gz")):
        from pipeline.io.trc import read_trc

        return read_trc(p)
    from pipeline.io.phasespace import read_phasespace

    return read_phasespace(p, mhad_nominal_rate_hz=cfg.mhad_nominal_rate_hz)


def markers_dir_for(config_path: Path | None) -> Path:
    """Marker sets live in ``markers/`` beside the pipeline config (configs/markers by default)."""
    if config_path is not None:
        d = Path(config_path).parent / "markers"
        if d.is_dir():
            return d
    return MARKERS_DIR


def choose_marker_set(raw: RawCapture, name: str | None, cfg: IngestConfig, folder: Path) -> tuple[MarkerSet | None, dict[str, Any], list[str]]:
    """The set for a capture: ``name`` when given (checked), else the detected one (or None)."""
    notes: list[str] = []
    if name:
        mset = load_marker_set(name, folder, source=raw.path)
        if mset.label_kind != raw.label_kind:
            what = {"led_id": "LED ids", "name": "marker labels"}
            raise InputError(raw.path, f"marker set {mset.name!r} maps {what[mset.label_kind]}, "
                             f"but the capture has {what[raw.label_kind]}")
        found = sum(1 for lab in raw.labels if mset.target(lab) is not None)
        if found == 0:
            notes.append(f"marker set {mset.name!r} names none of the capture's markers")
        return mset, {"method": "option", "labels_matched": found}, notes
    det = detect_marker_set(raw.labels, raw.label_kind, load_all(folder),
                            min_canonical=cfg.detect_min_canonical, min_led_fraction=cfg.detect_min_led_fraction)
    if det.marker_set is None:
        best, score = max(det.scores.items(), key=lambda kv: kv[1], default=("none", 0))
        notes.append(f"no marker set matches the labels (best: {best}, {score} canonical names; "
                     f"{cfg.detect_min_canonical} needed, LED-id sets must also match the LED layout): "
                     "markers keep their sanitised source names (use --marker-set to choose one)")
    return det.marker_set, {"method": "detected", "canonical_found": det.n_canonical, "scores": det.scores}, notes


def ingest_file(src: Path, dst: Path, *, config_path: Path, marker_set: str | None) -> list[str]:
    """The per-file job: read, choose the marker set, transform, write atomically. Returns warnings."""
    cfg = load_section(config_path, "ingest", IngestConfig)
    artifacts.trial_id(src)  # refuse unsafe names before any work
    raw = read_capture(src, cfg)
    folder = markers_dir_for(config_path)
    mset, choice, notes = choose_marker_set(raw, marker_set, cfg, folder)
    raw.warnings.extend(notes)
    result = ingest_capture(raw, mset, cfg, set_choice=choice)
    inputs: dict[str, str | Path] = {"capture": src}
    if mset is not None:
        inputs["marker_set"] = mset.path
    meta = dict(result.meta)
    meta["provenance"] = artifacts.provenance("ingest", inputs, section_sha256(config_path, "ingest"))
    artifacts.write_parquet(result.frame, dst, meta)
    return [f"{src}: {w}" for w in result.warnings]


@click.command(name="ingest")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Output .parquet (one input file) or folder (several files or a folder).")
@click.option("--marker-set", "marker_set", default=None,
              help="Marker set name in configs/markers (or a .toml path); default: detected from the labels.")
@config_option
@parallel_options
def command(inputs: tuple[Path, ...], output: Path, marker_set: str | None, config_path: Path,
            jobs: int, backend: str, scheduler: str | None) -> None:
    """Read captures (PhaseSpace CSV, MHAD text, C3D, TRC) into canonical marker tracks (metres, X forward, Z up)."""
    job = functools.partial(ingest_file, config_path=config_path, marker_set=marker_set)
    run_stage_command(job, list(inputs), output, suffix=".parquet", patterns=PATTERNS, stage="ingest",
                      jobs=jobs, backend=backend, scheduler=scheduler)
