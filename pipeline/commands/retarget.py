"""``walklib retarget``: processed/kinematics/<t>.parquet (+ <t>.json beside it) -> processed/samples/<t>.parquet."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.commands._common import config_option, parallel_options, run_stage_command


def _job(config_path: Path, robot: str | None):
    def job(src: Path, dst: Path) -> list[str]:
        from pipeline.retarget.stage import retarget_file

        return retarget_file(src, dst, config_path=config_path, robot=robot)

    return job


@click.command(name="retarget")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Sample Parquet (one input) or a folder.")
@click.option("--robot", default=None, help="Robot name in configs/robots/ or a robot TOML (default: [retarget].robot).")
@config_option
@parallel_options
def command(inputs: tuple[Path, ...], output: Path, robot: str | None, config_path: Path, jobs: int,
            backend: str, scheduler: str | None) -> None:
    """Turn a person's walk (kinematics Parquet + JSON) into a robot walking sample."""
    run_stage_command(_job(config_path, robot), list(inputs), output, suffix=".parquet", patterns=("*.parquet",),
                      stage="retarget", jobs=jobs, backend=backend, scheduler=scheduler)
