"""``walklib query``: rank library samples by S_ret to a target walk (PAPER.md 5.2)."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.commands._common import config_option

_SHOWN = ("rank", "sample_id", "s_ret", "body_distance", "step_length_m", "period_s", "speed_mps", "height_m")


@click.command(name="query")
@click.option("--library", "library_dir", type=click.Path(exists=True, path_type=Path), required=True,
              help="The library (e.g. processed/library).")
@click.option("--speed-mps", type=float, required=True, help="Target speed [m/s].")
@click.option("--step-length-m", type=float, required=True, help="Target step length [m].")
@click.option("--period-s", type=float, required=True, help="Target walking period [s].")
@click.option("--height-m", type=float, default=None, help="The person's height [m] (tie-break).")
@click.option("--leg-length-m", type=float, default=None, help="The person's leg length [m] (tie-break).")
@click.option("--top", "top_k", type=click.IntRange(min=1), default=None, help="Rows shown (default: config top_k).")
@click.option("--json", "as_json", is_flag=True, help="Print the ranked rows as JSON lines.")
@config_option
def command(library_dir: Path, speed_mps: float, step_length_m: float, period_s: float, height_m: float | None,
            leg_length_m: float | None, top_k: int | None, as_json: bool, config_path: Path) -> None:
    """Print the library samples most similar to the target walk, best first."""
    from pipeline import library
    from pipeline.config import load_section
    from pipeline.errors import WalklibError
    from pipeline.io.artifacts import jsonable

    try:
        cfg = load_section(config_path, "library", library.LibraryConfig)
        body = {k: v for k, v in (("height_m", height_m), ("leg_length_m", leg_length_m)) if v is not None}
        target = library.Target(step_length_m, period_s, speed_mps, body)
        index = library.read_index(library_dir)
        ranked = library.query(index, target, weights=cfg.weights, tie_tolerance=cfg.tie_tolerance,
                               top_k=top_k or cfg.top_k)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    if ranked.empty:
        click.echo("the library holds no samples", err=True)
        raise SystemExit(1)
    if as_json:
        import json

        for rec in ranked.to_dict(orient="records"):
            click.echo(json.dumps(jsonable(rec), sort_keys=True))
        return
    shown = ranked[[c for c in _SHOWN if c in ranked.columns]]
    click.echo(shown.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
