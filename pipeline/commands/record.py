"""``walklib record trial|sample|follow|all``: rerun recordings (.rrd) of trials, samples and follow trials.

Each recording is written atomically; open one with ``rerun reports/recordings/<name>.rrd``.
Names in a folder: ``<trial>.trial.rrd``, ``<trial>.sample.rrd``, ``<trial>.follow.rrd``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import click
import numpy as np

from pipeline.commands._common import config_option, jobs_option, report, run_many
from pipeline.config import load_section
from pipeline.errors import InputError

SUFFIX = {"trial": ".trial.rrd", "sample": ".sample.rrd", "follow": ".follow.rrd"}
ROBOTS = Path(__file__).resolve().parents[2] / "configs" / "robots"


def _cfg(config_path: Path):
    from pipeline.record import RecordConfig

    return load_section(config_path, "record", RecordConfig)


def _sibling(path: Path, stage: str, suffix: str) -> Path:
    """``processed/<x>/<t>.parquet`` -> ``processed/<stage>/<t><suffix>`` (the standard layout)."""
    from pipeline.io.artifacts import trial_id

    return path.parent.parent / stage / f"{trial_id(path)}{suffix}"


def _require(frame, path: Path, *columns: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise InputError(path, f"no {', '.join(missing)} column (is this a walklib artefact?)")


def _triples(frame, names: tuple[str, ...]) -> np.ndarray:
    """(K, 3) points of the ``<name>_x_m/_y_m/_z_m`` columns present (for the default camera)."""
    pts = [frame[[f"{n}_{a}_m" for a in "xyz"]].to_numpy(dtype=float) for n in names
           if all(f"{n}_{a}_m" in frame for a in "xyz")]
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def trial_job(src: Path, dst: Path, *, config_path: Path) -> list[str]:
    """Record one trial from processed/tracks/<t>.parquet and its ingested/kinematics siblings."""
    from pipeline import record
    from pipeline.io.artifacts import read_json, read_parquet, trial_id

    cfg = _cfg(config_path)
    tid = trial_id(src)
    tracks, meta = read_parquet(src)
    _require(tracks, src, "time_s")
    warnings: list[str] = []
    raw = kin = summary = None
    ing = _sibling(src, "ingested", ".parquet")
    if ing.is_file():
        raw, _ = read_parquet(ing)
    kp = _sibling(src, "kinematics", ".parquet")
    if kp.is_file():
        kin, _ = read_parquet(kp)
        if kp.with_suffix(".json").is_file():
            summary = read_json(kp.with_suffix(".json"))
    else:
        warnings.append(f"{tid}: no {kp}: the recording has markers only (no joint centres, angles, events)")
    record.save_recording(dst, lambda rec: record.log_trial(rec, tracks, meta, raw=raw, kinematics=kin,
                                                              summary=summary, cfg=cfg),
                          recording_id=record.recording_id("trial", tid), blueprint=record.blueprint("trial", record.scene_view(
                              record.marker_array(tracks, record.marker_names(tracks, meta))[: max(1, len(tracks) // 10)],
                              min_size_m=1.5)))
    return warnings


def resolve_robot(meta: dict, robots: Path, where: Path) -> Path:
    """The URDF a sample names (``robot.urdf``): as given, else under ``robots``."""
    robot = meta.get("robot") or {}
    name = robot.get("urdf") or (f"{robot['name']}.urdf" if robot.get("name") else None)
    if not name:
        raise InputError(where, "sample metadata names no robot URDF (robot.urdf)")
    for cand in (Path(name), robots / Path(name).name):
        if cand.is_file():
            return cand
    raise InputError(where, f"robot URDF {name!r} not found (looked in {robots})")


def sample_job(src: Path, dst: Path, *, config_path: Path, robots: Path) -> list[str]:
    """Record one sample from processed/samples/<t>.parquet (+ processed/verified/<t>.json)."""
    from pipeline import record
    from pipeline.io.artifacts import read_json, read_parquet, trial_id

    cfg = _cfg(config_path)
    tid = trial_id(src)
    sample, meta = read_parquet(src)
    _require(sample, src, "time_s")
    urdf = resolve_robot(meta, robots, src)
    toml = meta.get("robot", {}).get("toml")
    toml_path = next((p for p in (Path(toml), robots / Path(toml).name) if p.is_file()), None) if toml else None
    robot = record.robot_files(urdf, toml_path)
    warnings = []
    vp = _sibling(src, "verified", ".json")
    verified = read_json(vp) if vp.is_file() else None
    if verified is None:
        warnings.append(f"{tid}: no {vp}: the recording shows the plan only")
    elif record.cop_trace(verified) is None:
        warnings.append(f"{tid}: {vp.name} has no CoP trace: the recording shows the plan only")
    record.save_recording(dst, lambda rec: record.log_sample(rec, sample, meta, robot, verified=verified, cfg=cfg),
                          recording_id=record.recording_id("sample", tid), blueprint=record.blueprint("sample", record.scene_view(
                              _triples(sample.iloc[: max(1, len(sample) // 10)], ("sole_l", "sole_r", "com")),
                              min_size_m=0.6)))
    return warnings


def person_tracks(tid: str, src: Path, processed: Path, raw: Path, config_path: Path):
    """The person's markers of follow trial ``tid``: ``<src>/person.parquet`` or processed/tracks/<tid>.parquet,
    else the raw capture raw/follow/<tid>.csv[.gz] ingested in memory as the follow stage does. None if none."""
    from pipeline.io.artifacts import read_parquet

    for cand in (src / "person.parquet", processed / "tracks" / f"{tid}.parquet"):
        if cand.is_file():
            return read_parquet(cand)
    for cand in (raw / f"{tid}.csv.gz", raw / f"{tid}.csv"):
        if cand.is_file():
            try:
                from pipeline.commands.follow import ingest_in_memory
            except ImportError:
                return None
            return ingest_in_memory(cand, config_path)
    return None


def follow_job(src: Path, dst: Path, *, config_path: Path, robots: Path, processed: Path,
               raw: Path = Path("raw/follow")) -> list[str]:
    """Record one follow trial from reports/follow/<t>/ (log.parquet, summary.json)."""
    from pipeline import record
    from pipeline.io.artifacts import check_trial_id, read_json, read_parquet

    cfg = _cfg(config_path)
    tid = check_trial_id(src.name, src)
    if not (src / "log.parquet").is_file():
        raise InputError(src, "no log.parquet in this follow trial folder")
    log, _ = read_parquet(src / "log.parquet")
    _require(log, src / "log.parquet", "time_s")
    summary = read_json(src / "summary.json") if (src / "summary.json").is_file() else None
    warnings = []
    person = person_meta = None
    found = person_tracks(tid, src, processed, raw, config_path)
    if found is not None:
        person, person_meta = found
    else:
        warnings.append(f"{tid}: no marker tracks of the person (processed/tracks/{tid}.parquet or "
                        f"{raw / (tid + '.csv.gz')}): the person is drawn as a point")
    urdf = robots / "gorobot2.urdf"
    robot = record.robot_files(urdf) if urdf.is_file() else None
    record.save_recording(dst, lambda rec: record.log_follow(rec, log, summary, person=person,
                                                               person_meta=person_meta, robot=robot, cfg=cfg),
                          recording_id=record.recording_id("follow", tid), blueprint=record.blueprint("follow", record.scene_view(
                              np.column_stack([log.get("person_x_m", log["time_s"] * 0), log["time_s"] * 0,
                                               log["time_s"] * 0 + cfg.person_height_m / 2]), min_size_m=1.5)))
    return warnings


def _pairs(kind: str, inputs: Sequence[Path], output: Path) -> list[tuple[Path, Path]]:
    """Input -> output pairs: one file and an ``.rrd`` output -> that file; otherwise a folder of outputs."""
    from pipeline.io.artifacts import trial_id

    files: list[Path] = []
    for p in inputs:
        if kind == "follow":
            if (p / "log.parquet").is_file() or (p / "summary.json").is_file():
                files.append(p)
            elif p.is_dir():
                files += sorted(d for d in p.iterdir() if d.is_dir() and (d / "log.parquet").is_file())
            else:
                files.append(p)
        elif p.is_dir():
            files += sorted(f for f in p.glob("*.parquet") if f.is_file())
        else:
            files.append(p)
    if len(files) == 1 and output.suffix == ".rrd":
        return [(files[0], output)]
    out = []
    for f in files:
        try:
            name = f.name if kind == "follow" else trial_id(f)
        except InputError:
            name = f.name
        out.append((f, output / f"{name}{SUFFIX[kind]}"))
    return out


def _job(kind: str, config_path: Path, robots: Path, processed: Path, raw: Path = Path("raw/follow")):
    if kind == "trial":
        return functools.partial(trial_job, config_path=config_path)
    if kind == "sample":
        return functools.partial(sample_job, config_path=config_path, robots=robots)
    return functools.partial(follow_job, config_path=config_path, robots=robots, processed=processed, raw=raw)


output_option = click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
                             help="An .rrd file (one input) or a folder.")
raw_option = click.option("--raw", type=click.Path(file_okay=False, path_type=Path), default=Path("raw/follow"),
                          show_default=True, help="The follow captures (the person's markers when no tracks exist).")
robots_option = click.option("--robots", type=click.Path(file_okay=False, path_type=Path), default=ROBOTS,
                             show_default=True, help="Folder of robot URDF + TOML files.")


@click.group(name="record")
def command() -> None:
    """Write rerun recordings (.rrd); open one with `rerun FILE.rrd`."""


def _run(kind: str, inputs: Sequence[Path], output: Path, jobs: int, config_path: Path, robots: Path,
         processed: Path, raw: Path = Path("raw/follow")) -> None:
    _cfg(config_path)  # a bad [record] table is one error, before any file
    pairs = _pairs(kind, inputs, output)
    outcomes = run_many(_job(kind, config_path, robots, processed, raw), pairs, jobs=jobs, desc=f"record {kind}")
    report(outcomes, stage=f"record {kind}")


@command.command("trial")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@output_option
@jobs_option
@config_option
def trial_cmd(inputs: tuple[Path, ...], output: Path, jobs: int, config_path: Path) -> None:
    """Record trials: processed/tracks/<t>.parquet (files or a folder); reads the ingested and
    kinematics artefacts beside them when present."""
    _run("trial", inputs, output, jobs, config_path, ROBOTS, Path("processed"))


@command.command("sample")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@output_option
@robots_option
@jobs_option
@config_option
def sample_cmd(inputs: tuple[Path, ...], output: Path, robots: Path, jobs: int, config_path: Path) -> None:
    """Record samples: processed/samples/<t>.parquet (files or a folder), with processed/verified/<t>.json."""
    _run("sample", inputs, output, jobs, config_path, robots, Path("processed"))


@command.command("follow")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@output_option
@robots_option
@click.option("--processed", type=click.Path(file_okay=False, path_type=Path), default=Path("processed"),
              show_default=True, help="Where to look for the person's marker tracks.")
@raw_option
@jobs_option
@config_option
def follow_cmd(inputs: tuple[Path, ...], output: Path, robots: Path, processed: Path, raw: Path, jobs: int,
               config_path: Path) -> None:
    """Record follow trials: reports/follow/<t>/ folders (or reports/follow)."""
    _run("follow", inputs, output, jobs, config_path, robots, processed, raw)


@command.command("all")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="The recordings folder (reports/recordings).")
@click.option("--processed", type=click.Path(file_okay=False, path_type=Path), default=Path("processed"),
              show_default=True, help="The processed/ folder (tracks, samples, ...).")
@click.option("--follow", "follow_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("reports/follow"), show_default=True, help="The follow trials' folder.")
@robots_option
@raw_option
@jobs_option
@config_option
def all_cmd(output: Path, processed: Path, follow_dir: Path, robots: Path, raw: Path, jobs: int,
            config_path: Path) -> None:
    """Record every trial in processed/tracks, every sample in processed/samples and every follow trial
    in reports/follow that exists, into the folder OUTPUT."""
    from pipeline.record import remove_stale_temps

    _cfg(config_path)
    if output.suffix == ".rrd":
        raise click.UsageError("record all writes a folder of recordings; -o must be a folder")
    sources = {"trial": processed / "tracks", "sample": processed / "samples", "follow": follow_dir}
    output.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(output)
    outcomes = []
    for kind, folder in sources.items():
        if not folder.is_dir():
            click.echo(f"record all: no {folder}: no {kind} recordings", err=True)
            continue
        pairs = _pairs(kind, [folder], output)
        if not pairs:
            click.echo(f"record all: nothing in {folder}: no {kind} recordings", err=True)
            continue
        outcomes += run_many(_job(kind, config_path, robots, processed, raw), pairs, jobs=jobs, desc=f"record {kind}")
    for o in outcomes:
        if not o.error:
            click.echo(f"wrote {o.output}", err=True)
    report(outcomes, stage="record all")
