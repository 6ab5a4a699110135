"""``walklib library``: build the walking-sample library from verified samples, or check one."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.commands._common import config_option


@click.command(name="library")
@click.argument("verified", required=False, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
              help="The library path (a symlink to the current version), e.g. processed/library.")
@click.option("--samples", "samples_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Where the sample Parquet files are (default: as recorded in each verify JSON).")
@click.option("--check", "check_dir", type=click.Path(path_type=Path), default=None,
              help="Check an existing library instead of building one (exit 1 on any problem).")
@click.option("--sources", "sources_dir", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="With --check: the folder holding the samples/, verified/ and kinematics/ the library was built "
                   "from (default: the folder holding the library link, e.g. processed/; then an absent folder "
                   "is a note, not an error).")
@click.option("--no-sources", is_flag=True, default=False,
              help="With --check: check the library folder only, not its source files.")
@config_option
def command(verified: Path | None, output: Path | None, samples_dir: Path | None, check_dir: Path | None,
            sources_dir: Path | None, no_sources: bool, config_path: Path) -> None:
    """Build the library from the verify JSONs in VERIFIED (written as a new version, swapped in atomically).

    Only samples that passed verification go in; the others are listed in rejected.parquet with reasons.
    With --check DIR, check a library instead: its files (manifest hashes, readable Parquet, schemas,
    sorted ids, row counts, every index row's rows) and that each sample's source files (sample Parquet,
    verify JSON, kinematics Parquet) still have the sha256 the build recorded; one line per problem.
    """
    from pipeline import library
    from pipeline.config import load_section, section_sha256
    from pipeline.errors import WalklibError

    try:
        if check_dir is not None:
            problems = library.check_library(check_dir)
            sources = None
            # (an unreadable index is reported once, by check_library: no source rows to compare)
            if not no_sources and not any("not a walklib library" in p or p.startswith("index.parquet: unreadable")
                                          for p in problems):
                sources = library.check_sources(check_dir, sources_dir, required=sources_dir is not None)
                problems += [p for p in sources.problems if p not in problems]
                for note in sources.notes:
                    click.echo(f"note: {note}")
            for p in problems:
                click.echo(f"error: {p}", err=True)
            if problems:
                raise SystemExit(1)
            folder = library.resolve_library(check_dir)
            n = len(library.read_index(folder))
            checked = f"; {sources.matched} source files match under {sources.sources}" if sources else ""
            click.echo(f"library {folder.name}: {n} samples, ok{checked}")
            return
        if verified is None or output is None:
            raise click.UsageError("give VERIFIED and -o OUTPUT (or --check DIR)")
        cfg = load_section(config_path, "library", library.LibraryConfig)
        entries = library.collect_entries(verified, samples_dir=samples_dir)
        result = library.build_library(entries, output, cfg=cfg, config_sha256=section_sha256(config_path, "library"))
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    for sid, why in result.rejected:
        click.echo(f"rejected {sid}: {why}", err=True)
    state = "unchanged" if result.reused else "new"
    click.echo(f"library {result.version} ({state}): {len(result.accepted)} samples, {len(result.rejected)} rejected")
