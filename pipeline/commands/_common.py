"""What every stage command shares: options, the many-files driver, error reporting, progress."""

from __future__ import annotations

import functools
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from pipeline.config import DEFAULT_CONFIG
from pipeline.errors import WalklibError

config_option = click.option(
    "--config", "config_path", type=click.Path(dir_okay=False, path_type=Path), default=DEFAULT_CONFIG,
    show_default=True, help="Pipeline configuration (TOML).",
)
jobs_option = click.option("--jobs", "-j", type=click.IntRange(min=-1), default=1, show_default=True,
                           help="Files processed in parallel (joblib); -1 = one per core.")
backend_option = click.option("--backend", type=click.Choice(["loky", "dask"]), default="loky",
                              show_default=True, help="joblib backend; dask needs --scheduler.")
scheduler_option = click.option("--scheduler", default=None, help="Dask scheduler address (with --backend dask).")


def parallel_options(f: Callable[..., Any]) -> Callable[..., Any]:
    return jobs_option(backend_option(scheduler_option(f)))


@dataclass(frozen=True)
class Outcome:
    """Result of one file's job: ok, or the one-line message of what went wrong."""

    source: str
    output: str | None
    error: str | None = None
    warnings: tuple[str, ...] = ()


def plan_outputs(inputs: Sequence[Path], output: Path, suffix: str, patterns: Sequence[str]) -> list[tuple[Path, Path]]:
    """Pair each input file with its output path.

    One input file and an output ending in ``suffix`` -> that file. Otherwise (a folder, several files)
    ``output`` is a folder and each input ``x`` gives ``output/<trial id of x><suffix>``.
    """
    from pipeline.io.artifacts import trial_id

    files: list[Path] = []
    for p in inputs:
        if p.is_dir():
            found = sorted({f for pat in patterns for f in p.glob(pat) if f.is_file()})
            files.extend(found)
        else:
            files.append(p)
    if len(inputs) == 1 and not inputs[0].is_dir() and output.name.endswith(suffix):
        return [(files[0], output)]
    pairs = []
    for f in files:
        try:
            tid = trial_id(f)
        except WalklibError:
            tid = f.name  # reported by the job itself
        pairs.append((f, output / f"{tid}{suffix}"))
    return pairs


def _run_one(job: Callable[[Path, Path], Sequence[str] | None], src: Path, dst: Path) -> Outcome:
    try:
        warnings = job(src, dst) or ()
        return Outcome(str(src), str(dst), None, tuple(warnings))
    except WalklibError as exc:
        return Outcome(str(src), None, str(exc))
    except Exception as exc:  # noqa: BLE001 - a bug must not lose the other files' work
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        return Outcome(str(src), None, f"{src}: internal error {type(exc).__name__}: {exc} "
                                        f"(at {Path(tb.filename).name}:{tb.lineno}; please report)")


def run_many(
    job: Callable[[Path, Path], Sequence[str] | None],
    pairs: Sequence[tuple[Path, Path]],
    *,
    jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
    desc: str = "files",
) -> list[Outcome]:
    """Run ``job(src, dst)`` over every pair, in parallel when asked; never stops at a bad file."""
    if backend == "dask" and not scheduler:
        raise click.UsageError("--backend dask needs --scheduler ADDRESS")
    if len(pairs) <= 1 or (jobs == 1 and backend == "loky"):
        return [_run_one(job, s, d) for s, d in progress(pairs, desc=desc)]
    import joblib

    if backend == "dask":
        return _run_dask(job, pairs, scheduler=str(scheduler), desc=desc)
    par = joblib.Parallel(n_jobs=jobs, return_as="generator")
    results = par(joblib.delayed(_run_one)(job, s, d) for s, d in pairs)
    return list(progress(results, desc=desc, total=len(pairs)))


def _absolute_job(job: Callable[[Path, Path], Sequence[str] | None]) -> Callable[[Path, Path], Sequence[str] | None]:
    """The job with its Path arguments (a ``functools.partial``'s, e.g. ``config_path``) made absolute."""
    if not isinstance(job, functools.partial):
        return job
    args = tuple(p.absolute() if isinstance(p, Path) else p for p in job.args)
    kw = {k: (v.absolute() if isinstance(v, Path) else v) for k, v in job.keywords.items()}
    return functools.partial(job.func, *args, **kw)


def _run_dask(
    job: Callable[[Path, Path], Sequence[str] | None],
    pairs: Sequence[tuple[Path, Path]],
    *,
    scheduler: str,
    desc: str,
) -> list[Outcome]:
    """``run_many`` on a Dask cluster through joblib's dask backend (one task per file, every worker).

    Workers may run in another directory (or on another machine sharing the file system at the same
    paths), so the paths they get are absolute; the outcomes name the files as the caller did. The
    outputs are the serial run's bytes: each job is the same pure function of its input file.
    """
    import joblib

    try:
        from dask.distributed import Client  # optional dependency (walklib[dev] pins it)
    except ImportError as exc:
        raise click.ClickException(f"--backend dask needs dask.distributed installed ({exc})") from None
    try:
        client = Client(scheduler)
    except (OSError, TimeoutError, ValueError) as exc:
        raise click.ClickException(f"cannot reach the dask scheduler at {scheduler}: {exc}") from None
    remote_job = _absolute_job(job)
    with client, joblib.parallel_config(backend="dask"):
        par = joblib.Parallel(return_as="generator")  # n_jobs: the dask backend uses every worker thread
        results = par(joblib.delayed(_run_one)(remote_job, s.absolute(), d.absolute()) for s, d in pairs)
        done = list(progress(results, desc=desc, total=len(pairs)))
    # the caller's spelling of each path (relative stays relative in messages and the summary)
    out = []
    for (s, d), o in zip(pairs, done, strict=True):
        def spelt(text: str, s: Path = s, d: Path = d) -> str:
            return text.replace(str(s.absolute()), str(s)).replace(str(d.absolute()), str(d))

        out.append(Outcome(str(s), None if o.output is None else str(d), None if o.error is None else spelt(o.error),
                           tuple(spelt(w) for w in o.warnings)))
    return out


def progress(it: Any, *, desc: str, total: int | None = None) -> Any:
    """A tqdm progress bar on an interactive terminal; the plain iterable in CI logs and pipes."""
    if not sys.stderr.isatty():
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, total=total, leave=False, file=sys.stderr)


def report(outcomes: Sequence[Outcome], *, stage: str) -> None:
    """Print one line per failure and warning, a summary when there were several files; exit 1 on failure."""
    failed = [o for o in outcomes if o.error]
    for o in outcomes:
        for w in o.warnings:
            click.echo(f"warning: {w}", err=True)
    for o in failed:
        click.echo(f"error: {o.error}", err=True)
    if len(outcomes) > 1 or failed:
        ok = len(outcomes) - len(failed)
        click.echo(f"{stage}: {ok} ok, {len(failed)} failed", err=True)
    if not outcomes:
        click.echo(f"{stage}: no input files found", err=True)
        sys.exit(1)
    if failed:
        sys.exit(1)


def run_stage_command(
    job: Callable[[Path, Path], Sequence[str] | None],
    inputs: Sequence[Path],
    output: Path,
    *,
    suffix: str,
    patterns: Sequence[str],
    stage: str,
    jobs: int = 1,
    backend: str = "loky",
    scheduler: str | None = None,
) -> None:
    """The whole life of a per-file stage command: plan, run (parallel), report, exit code."""
    pairs = plan_outputs(inputs, output, suffix, patterns)
    outcomes = run_many(job, pairs, jobs=jobs, backend=backend, scheduler=scheduler, desc=stage)
    report(outcomes, stage=stage)
