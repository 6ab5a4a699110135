"""``walklib report -o reports/``: static HTML reports with PNG plots (open reports/index.html)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from pipeline.commands._common import config_option, jobs_option
from pipeline.config import load_section
from pipeline.errors import WalklibError

ROBOTS = Path(__file__).resolve().parents[2] / "configs" / "robots"


@click.command(name="report")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="The reports folder (index.html goes there).")
@click.option("--processed", type=click.Path(file_okay=False, path_type=Path), default=Path("processed"),
              show_default=True, help="The processed/ folder.")
@click.option("--follow", "follow_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="The follow trials' folder [default: OUTPUT/follow].")
@click.option("--recordings", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="The recordings folder [default: OUTPUT/recordings].")
@click.option("--robots", type=click.Path(file_okay=False, path_type=Path), default=ROBOTS, show_default=True,
              help="Folder of robot URDF + TOML files.")
@jobs_option
@config_option
def command(output: Path, processed: Path, follow_dir: Path | None, recordings: Path | None, robots: Path,
            jobs: int, config_path: Path) -> None:
    """Write the HTML reports: one page per trial, the library, each follow trial, and reports/index.html.

    Pages say which artefact is missing where one is; nothing needs a server.
    """
    from pipeline.report import Layout, ReportConfig, write_reports

    try:
        cfg = load_section(config_path, "report", ReportConfig)
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    layout = Layout(out=output, processed=processed, follow=follow_dir or output / "follow",
                    recordings=recordings or output / "recordings", robots=robots, config=config_path)
    written = write_reports(layout, cfg, jobs=jobs)
    for w in written.warnings:
        click.echo(f"warning: {w}", err=True)
    click.echo(f"report: {len(written.pages)} pages, {len(written.images)} figures; open {output / 'index.html'}",
               err=True)
    if written.warnings:
        sys.exit(1)
