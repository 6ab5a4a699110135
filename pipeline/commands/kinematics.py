"""``walklib kinematics``: tracks -> per-frame kinematics Parquet + ``<t>.json`` summary beside it."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import click
import pyarrow.parquet as pq

from pipeline.commands._common import config_option, parallel_options, run_stage_command
from pipeline.config import load_section, section_sha256
from pipeline.errors import InputError, TrialUnusable, WalklibError
from pipeline.io import artifacts
from pipeline.kinematics import KinematicsConfig, compute_kinematics


def summary_path(output: Path) -> Path:
    """``processed/kinematics/<t>.parquet`` -> ``processed/kinematics/<t>.json``."""
    return output.with_name(f"{artifacts.trial_id(output)}.json")


def kinematics_file(src: Path, dst: Path, *, config_path: Path) -> list[str]:
    """The kinematics stage on one tracks file; writes the Parquet and the JSON atomically; returns warnings."""
    cfg = load_section(config_path, "kinematics", KinematicsConfig)
    tid = artifacts.trial_id(dst)
    df, meta = artifacts.read_parquet(src)
    if "time_s" not in df.columns:
        raise InputError(src, "no time_s column (expected a tracks Parquet)")
    if len(df) < 10:
        raise InputError(src, f"{len(df)} frame(s): too short for kinematics")
    try:
        result = compute_kinematics(df, meta, cfg, trial=tid)
    except TrialUnusable as exc:
        raise TrialUnusable(tid, "kinematics", exc.reason) from None
    prov = artifacts.provenance("kinematics", {"tracks": src}, section_sha256(config_path, "kinematics"))
    summary = dict(result.summary)
    summary.update(trial=tid, provenance=prov, warnings=result.warnings)
    pmeta = {"trial": tid, "rate_hz": meta.get("rate_hz"), "n_frames": len(result.frame),
             "source_trial": meta.get("source_file"), "methods": summary["methods"],
             "body": summary["body"], "provenance": prov}
    table = artifacts.table_from_frame(result.frame, pmeta)
    # both to temp names first; the Parquet (make's target) is renamed last
    with artifacts.atomic_path(dst) as tmp_pq, artifacts.atomic_path(summary_path(dst)) as tmp_json:
        pq.write_table(table, tmp_pq, compression="zstd")
        tmp_json.write_text(artifacts.dumps(summary))
    return result.warnings


@click.command(name="kinematics")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Output kinematics Parquet (one input) or folder.")
@config_option
@parallel_options
def command(inputs: tuple[Path, ...], output: Path, config_path: Path, jobs: int, backend: str,
            scheduler: str | None) -> None:
    """Joint centres, joint angles, gait events, walking parameters and body geometry
    (INPUTS: tracks Parquet files or folders). Writes <t>.parquet and <t>.json beside it.
    """
    try:
        load_section(config_path, "kinematics", KinematicsConfig)
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    job = partial(kinematics_file, config_path=config_path)
    run_stage_command(job, list(inputs), output, suffix=".parquet", patterns=("*.parquet",), stage="kinematics",
                      jobs=jobs, backend=backend, scheduler=scheduler)


__all__ = ["command", "kinematics_file", "summary_path"]
