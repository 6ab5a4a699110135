"""``walklib config``: section hashes and the stamp files make uses to rebuild on config changes."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.commands._common import config_option
from pipeline.config import section_sha256
from pipeline.errors import WalklibError
from pipeline.io.artifacts import sha256_file, write_bytes_atomic


@click.group(name="config")
def command() -> None:
    """Inspect the configuration."""


@command.command("stamp")
@click.argument("section")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option("--extra", multiple=True, type=click.Path(exists=True, path_type=Path),
              help="More files whose content the stamp covers (marker sets, robot files).")
@config_option
def stamp(section: str, output: Path, extra: tuple[Path, ...], config_path: Path) -> None:
    """Write the hash of SECTION (and --extra files) to OUTPUT, only when it changed.

    make depends on these stamps, so editing one stage's section rebuilds that stage and what follows.
    """
    try:
        lines = [f"{section} {section_sha256(config_path, section)}"]
        for f in sorted(extra):
            if f.is_dir():
                lines += [f"{p} {sha256_file(p)}" for p in sorted(f.rglob("*")) if p.is_file()]
            else:
                lines.append(f"{f} {sha256_file(f)}")
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    text = "\n".join(lines) + "\n"
    if output.exists() and output.read_text() == text:
        return
    write_bytes_atomic(text.encode(), output)


@command.command("hash")
@click.argument("section")
@config_option
def hash_(section: str, config_path: Path) -> None:
    """Print the sha256 of SECTION as recorded in provenance."""
    try:
        click.echo(section_sha256(config_path, section))
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
