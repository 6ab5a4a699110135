"""``walklib clean``: ingested marker tracks -> filled, filtered tracks + ``<t>.qc.json`` beside them."""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import click
import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from pipeline.clean import (
    CleanConfig,
    clean_tracks,
    filter_description,
    gap_summary,
    qc_report,
    segments_from_names,
)
from pipeline.commands._common import config_option, parallel_options, run_stage_command
from pipeline.config import as_dict, load_section, section_sha256
from pipeline.errors import InputError, WalklibError
from pipeline.io import artifacts

#: segments that do not move rigidly with their markers' neighbours (computed points)
_NOT_RIGID = {"virtual"}


def qc_path(output: Path) -> Path:
    """``processed/tracks/<t>.parquet`` -> ``processed/tracks/<t>.qc.json``."""
    return output.with_name(f"{artifacts.trial_id(output)}.qc.json")


def markers_of(df: pd.DataFrame, meta: Mapping[str, Any], path: Path) -> list[str]:
    """The marker names of an ingested frame, checked against its columns."""
    listed = meta.get("markers")
    if listed is None:
        listed = [c[:-2] for c in df.columns if c.endswith("_x")]
    markers = [str(m) for m in listed]
    for m in markers:
        for axis in "xyz":
            col = f"{m}_{axis}"
            if col not in df.columns:
                raise InputError(path, f"column {col!r} is missing (the metadata lists marker {m!r})", marker=m)
            if not pd.api.types.is_numeric_dtype(df[col]):
                raise InputError(path, f"column {col!r} is not numeric ({df[col].dtype})", marker=m)
    return markers


def rate_of(df: pd.DataFrame, meta: Mapping[str, Any], path: Path) -> float:
    """The sample rate [Hz]: the metadata's ``rate_hz``, checked against the uniform ``time_s`` grid."""
    if "time_s" not in df.columns:
        raise InputError(path, "no time_s column (expected an ingested marker Parquet)")
    t = df["time_s"].to_numpy(dtype=float)
    if t.size < 2:
        raise InputError(path, f"{t.size} frame(s): at least 2 are needed")
    dt = np.diff(t)
    bad = ~np.isfinite(dt) | (dt <= 0)
    if bad.any():
        raise InputError(path, "time_s is not finite and strictly increasing", frame=int(np.flatnonzero(bad)[0]) + 1)
    rate = meta.get("rate_hz")
    rate = float(rate) if isinstance(rate, (int, float)) and rate > 0 else 1.0 / float(np.median(dt))
    worst = int(np.argmax(np.abs(dt * rate - 1.0)))
    if abs(dt[worst] * rate - 1.0) > 0.01:
        raise InputError(path, f"time_s is not a uniform grid at {rate:g} Hz "
                               f"(step {dt[worst]:.6g} s)", frame=worst + 1)
    return rate


def resolve_segments(markers: Sequence[str], meta: Mapping[str, Any]) -> tuple[dict[str, list[str]], str]:
    """Segment -> markers: from the trial's marker set (configs/markers), else from canonical names.

    Returns the segments and where they came from (recorded in the QC file).
    """
    assigned: dict[str, str] = {}
    source = "canonical names"
    set_name = meta.get("marker_set")
    if isinstance(set_name, str) and set_name:
        with contextlib.suppress(WalklibError, ImportError):
            from pipeline.io.markersets import load_marker_set

            assigned = dict(load_marker_set(set_name).segments)
            source = f"marker set {set_name} + canonical names"
    for seg, members in segments_from_names(markers).items():
        for m in members:
            assigned.setdefault(m, seg)
    segments: dict[str, list[str]] = {}
    for m in markers:
        seg = assigned.get(m)
        if seg is not None and seg not in _NOT_RIGID:
            segments.setdefault(seg, []).append(m)
    return dict(sorted(segments.items())), source


def clean_file(src: Path, dst: Path, *, config_path: Path) -> list[str]:
    """The clean stage on one file: read, clean, write tracks and QC atomically; returns warnings."""
    cfg = load_section(config_path, "clean", CleanConfig)
    tid = artifacts.trial_id(dst)
    df, meta = artifacts.read_parquet(src)
    if len(df) == 0:
        raise InputError(src, "no frames")
    markers = markers_of(df, meta, src)
    if not markers:
        raise InputError(src, "no marker columns (<marker>_x, _y, _z)")
    rate = rate_of(df, meta, src)
    segments, seg_source = resolve_segments(markers, meta)
    pos = np.stack([df[[f"{m}_x", f"{m}_y", f"{m}_z"]].to_numpy(dtype=np.float64) for m in markers], axis=1)

    result = clean_tracks(pos, rate, markers, segments, cfg)
    filter_done = filter_description(cfg, rate)

    frame = df["frame"].to_numpy(dtype=np.int64) if "frame" in df.columns else np.arange(len(df), dtype=np.int64)
    out = pd.DataFrame({"frame": frame, "time_s": df["time_s"].to_numpy(dtype=np.float64)})
    cols: dict[str, Any] = {}
    for j, m in enumerate(markers):
        for k, axis in enumerate("xyz"):
            cols[f"{m}_{axis}"] = result.positions[:, j, k]
    for j, m in enumerate(markers):
        cols[f"{m}_fill"] = result.fill[:, j].astype(np.int8)
    out = pd.concat([out, pd.DataFrame(cols)], axis=1)

    config_sha = section_sha256(config_path, "clean")
    prov = artifacts.provenance("clean", {"ingested": src}, config_sha)
    warnings = [f"{tid}: {g}" for g in result.too_long[:5]]
    if len(result.too_long) > 5:
        warnings.append(f"{tid}: {len(result.too_long) - 5} more gaps left NaN (see {qc_path(dst).name})")
    n_spikes = int(result.spikes.sum())
    if n_spikes:
        warnings.append(f"{tid}: {n_spikes} spike sample(s) removed and refilled")
    clean_meta = {"method": cfg.method, "gaps": gap_summary(result), "filter": filter_done,
                  "segments_from": seg_source, "spikes_removed": n_spikes}
    tracks_meta = dict(meta)
    tracks_meta.update({"rate_hz": rate, "n_frames": len(out), "markers": markers, "clean": clean_meta,
                        "warnings": list(meta.get("warnings", [])) + [str(g) for g in result.too_long],
                        "provenance": prov})
    qc = qc_report(result, rate, markers)
    qc.update({"trial": tid, "method": cfg.method, "filter": filter_done, "segments": segments,
               "segments_from": seg_source, "config": as_dict(cfg), "provenance": prov})

    # both files are written to temp names before either is renamed; the tracks (what make tracks) last,
    # so a killed run leaves no tracks file, and at worst a fresh QC file that the re-run replaces
    table = artifacts.table_from_frame(out, tracks_meta)
    with artifacts.atomic_path(dst) as tmp_tracks, artifacts.atomic_path(qc_path(dst)) as tmp_qc:
        pq.write_table(table, tmp_tracks, compression="zstd")
        tmp_qc.write_text(artifacts.dumps(qc))
    return warnings


@click.command(name="clean")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Output tracks Parquet (one input) or folder.")
@config_option
@parallel_options
def command(inputs: tuple[Path, ...], output: Path, config_path: Path, jobs: int, backend: str,
            scheduler: str | None) -> None:
    """Fill gaps and filter noise in ingested marker tracks (INPUTS: files or folders of *.parquet).

    Writes processed/tracks/<t>.parquet and <t>.qc.json beside it.
    """
    try:
        load_section(config_path, "clean", CleanConfig)  # a bad config fails once, before any file
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    job = partial(clean_file, config_path=config_path)
    run_stage_command(job, list(inputs), output, suffix=".parquet", patterns=("*.parquet",), stage="clean",
                      jobs=jobs, backend=backend, scheduler=scheduler)


__all__ = ["command", "clean_file", "qc_path", "resolve_segments"]
