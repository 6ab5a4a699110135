"""``walklib synth -o raw/<name>.csv.gz``: a synthetic PhaseSpace capture of a walking person + its truth.

Writes ``<name>.csv[.gz]`` (PhaseSpace wide CSV), ``<name>.truth.parquet`` and ``<name>.truth.json``
beside it. Defaults come from ``[synth]`` of the pipeline config; options override them one by one.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import click
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.capture.synth import OCCLUSION_LEVELS, SynthConfig, csv_bytes, parse_speed_profile, synthesize
from pipeline.commands._common import config_option
from pipeline.config import load_section, section_sha256
from pipeline.errors import WalklibError
from pipeline.io.artifacts import (
    atomic_path,
    provenance,
    sha256_bytes,
    table_from_frame,
    trial_id,
    write_bytes_atomic,
    write_json,
)

# option name -> config field (CLI overrides)
_OPTIONS = ("height_m", "speed_mps", "step_length_m", "duration_s", "seed", "rate_hz", "noise_mm", "occlusion",
            "heading_deg", "first_swing")


def check_config(cfg: SynthConfig) -> None:
    """Range-check every field against its ``param`` metadata; raise ValueError naming the option."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        meta = f.metadata
        opt = "--" + f.name.replace("_", "-")
        unit = f" {meta['unit']}" if meta.get("unit") else ""
        lo, hi = meta.get("min"), meta.get("max")
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ValueError(f"{opt} must be within {lo:g}-{hi:g}{unit}, found {v:g}" if hi is not None
                                 else f"{opt} must be >= {lo:g}{unit}, found {v:g}")
        if meta.get("choices") and v not in meta["choices"]:
            raise ValueError(f"{opt} must be one of {', '.join(meta['choices'])}, found {v!r}")
    cfg.validate()


def truth_paths(output: Path) -> tuple[str, Path, Path]:
    """(trial id, truth Parquet path, truth JSON path) beside a capture path."""
    tid = trial_id(output)
    return tid, output.with_name(f"{tid}.truth.parquet"), output.with_name(f"{tid}.truth.json")


def write_truth_parquet(df: pd.DataFrame, target: Path, meta: dict[str, Any]) -> None:
    """Truth Parquet: float32 positions and angles (µm / µrad resolution), byte-stream-split + zstd.

    Keeps raw/ small (a 40 s capture at 480 Hz is ~1.4 MB instead of ~5 MB); ``time_s`` stays float64.
    """
    df = df.astype({c: "float32" for c in df.columns if c != "time_s" and df[c].dtype.kind == "f"})
    table = table_from_frame(df, meta)
    floats = [f.name for f in table.schema if pa.types.is_floating(f.type)]
    with atomic_path(target) as tmp:
        pq.write_table(table, tmp, compression="zstd", use_dictionary=False, use_byte_stream_split=floats)


def write_capture(cfg: SynthConfig, profile: list[tuple[float, float]], output: Path, config_sha256: str) -> dict[str, Any]:
    """Generate and write the capture and its truth files atomically; return the truth summary."""
    tid, truth_pq, truth_js = truth_paths(output)
    cap = synthesize(cfg, profile)
    data = csv_bytes(cap.table, gz=output.name.endswith(".gz"))
    prov = provenance("synth", {}, config_sha256, parameters=dataclasses.asdict(cfg),
                      speed_profile=[list(p) for p in profile])
    meta = {"trial": tid, "rate_hz": cfg.rate_hz, "n_frames": len(cap.truth), "capture_file": output.name,
            "capture_sha256": sha256_bytes(data), "frame": "world: X forward, Y left, Z up [m]",
            "provenance": prov}
    summary = dict(cap.summary)
    summary["provenance"] = prov
    summary["capture"] = {"file": output.name, "sha256": meta["capture_sha256"]}
    write_bytes_atomic(data, output)
    write_truth_parquet(cap.truth, truth_pq, meta)
    write_json(summary, truth_js)
    return summary


class _OneLineErrors(click.Command):
    """Option errors (a non-number, an unknown level) as one line, like the range checks, not click's usage block."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as exc:
            if isinstance(exc, (click.NoSuchOption, click.BadOptionUsage)) or "--help" in args or "-h" in args:
                raise
            raise click.ClickException(exc.format_message()) from None


@click.command(name="synth", cls=_OneLineErrors)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Capture to write: <name>.csv or <name>.csv.gz (truth files go beside it).")
@click.option("--height-m", type=float, default=None, help="Body height [m] (1.0-2.2).")
@click.option("--speed-mps", type=float, default=None, help="Steady walking speed [m/s].")
@click.option("--step-length-m", type=float, default=None,
              help="Stride (one foot's travel per swing) at --speed-mps [m]; default from Grieve's relation.")
@click.option("--duration-s", type=float, default=None, help="Capture length [s]; 0 = just long enough.")
@click.option("--seed", type=int, default=None, help="Random seed (noise, occlusions).")
@click.option("--rate-hz", type=float, default=None, help="Capture rate [Hz].")
@click.option("--noise-mm", type=float, default=None, help="Gaussian LED noise (sd) [mm].")
@click.option("--occlusion", type=click.Choice(OCCLUSION_LEVELS), default=None, help="Occlusion gap level.")
@click.option("--speed-profile", default=None, metavar="T:V,...",
              help="Speed changes: at time T [s] the target speed becomes V [m/s]; V = 0 stops (last only).")
@click.option("--heading-deg", type=float, default=None, help="Walking direction about PhaseSpace's +Y [deg].")
@click.option("--first-swing", type=click.Choice(["l", "r"]), default=None, help="The foot that lifts first.")
@config_option
def command(output: Path, config_path: Path, speed_profile: str | None, **options: Any) -> None:
    """Write a synthetic PhaseSpace capture of a walking person, with its ground truth."""
    try:
        base = load_section(config_path, "synth", SynthConfig)
        cfg = dataclasses.replace(base, **{k: v for k, v in options.items() if v is not None and k in _OPTIONS})
        check_config(cfg)
        profile = parse_speed_profile(speed_profile)
        name = output.name.lower()
        if not (name.endswith(".csv") or name.endswith(".csv.gz")):
            raise ValueError(f"{output}: the capture name must end with .csv or .csv.gz")
        summary = write_capture(cfg, profile, output, section_sha256(config_path, "synth"))
    except (ValueError, WalklibError) as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(f"synth: {output} ({summary['synth']['n_frames']} frames, {summary['synth']['duration_s']:.1f} s, "
               f"speed {summary['speed_mps']:.3f} m/s, stride {summary['step_length_m']:.3f} m, "
               f"period {summary['stride_time_s']:.2f} s)")
