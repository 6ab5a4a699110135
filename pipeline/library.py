"""The walking-sample library (PAPER.md 5.1, DESIGN.md 5): write it, check it, query it.

Layout on disk (``walklib library processed/verified -o processed/library``)::

    processed/library            -> library.versions/<version>   (a relative symlink, swapped atomically)
    processed/library.versions/<version>/index.parquet     one row per sample (INDEX_COLUMNS)
                                         samples.parquet   sample_id, time_s, joints, phase, support;
                                                           sorted by sample_id, one row group per sample
                                         rejected.parquet  sample_id, source_trial, reason
                                         manifest.json     sha256 of the three files, counts, robot

A build writes a whole new version directory, then replaces the ``library`` symlink in one
``os.replace``: a reader sees the old library or the new one, never a half of either. Readers should
resolve the link once (:func:`resolve_library`, or ``os.path.realpath``) and read every file from that
resolved directory, so a swap between two reads cannot mix versions; the previous ``keep_versions``
versions are kept for readers still holding them. ``<version>`` is the first 16 hex digits of the sha256
of the manifest's file hashes, so identical inputs give identical bytes and the same version name.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import similarity
from pipeline.config import param
from pipeline.errors import InputError, LockedError, WalklibError
from pipeline.io import artifacts

# --- the public contract: column names and types ------------------------------------------------------
WALK_PARAMS: tuple[str, ...] = ("step_length_m", "step_height_m", "period_s", "speed_mps", "duty_ratio")
VERIFY_METRICS: tuple[str, ...] = (
    "max_tracking_error_deg",
    "rms_tracking_error_deg",
    "min_cop_margin_mm",
    "max_foot_slip_mm",
    "max_trunk_tilt_deg",
    "distance_walked_m",
    "planned_distance_m",
    "final_position_error_mm",
)
INDEX_TYPES: dict[str, pa.DataType] = {
    "sample_id": pa.string(),
    "source_trial": pa.string(),
    "source_sha256": pa.string(),
    "sample_sha256": pa.string(),
    "robot_name": pa.string(),
    **{k: pa.float64() for k in WALK_PARAMS},
    **{k: pa.float64() for k in similarity.BODY_FEATURES},
    "fit_family": pa.string(),
    "fit_r2_min": pa.float64(),
    "fit_rmse_max_deg": pa.float64(),
    **{k: pa.float64() for k in VERIFY_METRICS},
    "min_friction_passed": pa.float64(),
    "duration_s": pa.float64(),
    "n_rows": pa.int64(),
    "data_sha256": pa.string(),
}
INDEX_COLUMNS: tuple[str, ...] = tuple(INDEX_TYPES)
SAMPLE_FIXED: tuple[str, ...] = ("sample_id", "time_s")
SAMPLE_TRAILING: tuple[str, ...] = ("phase", "support")
REJECTED_TYPES: dict[str, pa.DataType] = {
    "sample_id": pa.string(),
    "source_trial": pa.string(),
    "reason": pa.string(),
}
# sample Parquet columns that are not joints (contract: processed/samples/<t>.parquet)
_PLAN_COLUMNS = frozenset(
    ["time_s", "phase", "support", "com_x_m", "com_y_m", "com_z_m", "zmp_x_m", "zmp_y_m"]
    + [f"sole_{s}_{a}_m" for s in "lr" for a in "xyz"]
)
VERSIONS_SUFFIX = ".versions"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class LibraryConfig:
    """``[library]`` of configs/pipeline.toml: retrieval weights and library upkeep."""

    a1_step_length: float = param(0.25, min=0.0, max=1.0, doc="S_ret weight of step length (PAPER 5.2)")
    a2_period: float = param(0.25, min=0.0, max=1.0, doc="S_ret weight of the walking period")
    a3_speed: float = param(0.5, min=0.0, max=1.0, doc="S_ret weight of speed; must exceed a1 and a2")
    tie_tolerance: float = param(
        1e-3, min=0.0, max=0.1, doc="S_ret values closer than this are tied -> closest body features wins"
    )
    top_k: int = param(10, min=1, doc="rows `walklib query` prints")
    keep_versions: int = param(2, min=1, max=100, doc="library versions kept on disk (the current one included)")

    @property
    def weights(self) -> tuple[float, float, float]:
        return (self.a1_step_length, self.a2_period, self.a3_speed)

    def validate(self) -> None:
        similarity.check_retrieval_weights(self.weights)


# --- one sample -> one index row + its library rows ---------------------------------------------------
@dataclass(frozen=True)
class Entry:
    """One verified sample to consider: its verify JSON and where its sample Parquet is."""

    sample_id: str
    verified_path: Path
    verified: Mapping[str, Any]
    sample_path: Path | None


@dataclass
class BuildResult:
    """What a build produced: the version directory, accepted and rejected ids."""

    version_dir: Path
    version: str
    accepted: list[str] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)
    reused: bool = False


def joint_columns(columns: Sequence[str]) -> list[str]:
    """The joint columns of a sample Parquet (every column that is not time, phase, support or the plan)."""
    return [c for c in columns if c not in _PLAN_COLUMNS]


def data_sha256(frame: pd.DataFrame) -> str:
    """sha256 of a sample's library rows, independent of Parquet encoding: column names, then each
    column's values (float64 little-endian bytes; strings UTF-8, NUL-separated), in column order."""
    h = hashlib.sha256()
    for c in frame.columns:
        h.update(c.encode() + b"\0")
        v = frame[c].to_numpy()
        if v.dtype.kind in "fiu":
            h.update(np.ascontiguousarray(v, dtype="<f8").tobytes())
        else:
            h.update("\0".join(map(str, v)).encode())
        h.update(b"\1")
    return h.hexdigest()


def _fit_quality(fit: Any) -> tuple[str | None, float, float]:
    """(stored family, smallest R^2, largest RMSE [deg]) from a sample's ``fit`` metadata.

    Retarget writes ``{"chosen": fam, "stored": fam | "smoothed", "table": {joint: {fam: {"sse", "r2",
    "rmse"}}}}``: the family is what was stored (``smoothed`` when the fit broke a check and the smoothed
    trajectory was kept), the quality is the chosen family's fit over the joints (worst joint).
    """
    if not isinstance(fit, Mapping):
        return None, float("nan"), float("nan")
    chosen = fit.get("chosen")
    stored = fit.get("stored") or chosen
    table = fit.get("table")
    r2s: list[float] = []
    rmses: list[float] = []
    if isinstance(table, Mapping):
        for rec in table.values():
            stats = rec.get(chosen) if isinstance(rec, Mapping) else None
            if isinstance(stats, Mapping):
                if isinstance(stats.get("r2"), (int, float)):
                    r2s.append(float(stats["r2"]))
                if isinstance(stats.get("rmse"), (int, float)):
                    rmses.append(float(stats["rmse"]))
    r2 = min(r2s) if r2s else float("nan")
    rmse = float(np.degrees(max(rmses))) if rmses else float("nan")
    return (str(stored) if stored else None), r2, rmse


def index_row(
    sample_id: str,
    verified: Mapping[str, Any],
    sample_meta: Mapping[str, Any],
    rows: pd.DataFrame,
    *,
    sample_sha256: str,
) -> dict[str, Any]:
    """The index row of one accepted sample (keys: INDEX_COLUMNS)."""
    params = sample_meta.get("params") or {}
    body = sample_meta.get("body") or {}
    robot = sample_meta.get("robot") or {}
    family, r2, rmse_deg = _fit_quality(sample_meta.get("fit"))
    by_f = verified.get("by_friction") or {}
    passed_f = [float(f) for f, r in by_f.items() if isinstance(r, Mapping) and r.get("passed")]
    row: dict[str, Any] = {
        "sample_id": sample_id,
        "source_trial": str(sample_meta.get("source_trial") or sample_id),
        "source_sha256": str(sample_meta.get("source_sha256") or ""),
        "sample_sha256": sample_sha256,
        "robot_name": str(robot.get("name") or ""),
    }
    for k in WALK_PARAMS:
        row[k] = _float(params.get(k))
    for k in similarity.BODY_FEATURES:
        row[k] = _float(body.get(k))
    row.update(fit_family=family, fit_r2_min=r2, fit_rmse_max_deg=rmse_deg)
    for k in VERIFY_METRICS:
        row[k] = _float(verified.get(k))
    row["min_friction_passed"] = min(passed_f) if passed_f else float("nan")
    t = rows["time_s"].to_numpy()
    row["duration_s"] = float(t[-1] - t[0]) if t.size else 0.0
    row["n_rows"] = int(len(rows))
    row["data_sha256"] = data_sha256(rows)
    return row


def _float(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")


def library_rows(sample_id: str, frame: pd.DataFrame, joints: Sequence[str]) -> pd.DataFrame:
    """A sample's rows as they go into samples.parquet: sample_id, time_s, joints, phase, support."""
    out = pd.DataFrame({"sample_id": np.full(len(frame), sample_id, dtype=object)})
    out["time_s"] = frame["time_s"].to_numpy(dtype=np.float64)
    for j in joints:
        out[j] = frame[j].to_numpy(dtype=np.float64)
    for c in SAMPLE_TRAILING:
        out[c] = frame[c].astype(str).to_numpy(dtype=object)
    return out


def samples_schema(joints: Sequence[str], meta: Mapping[str, Any]) -> pa.Schema:
    fields = [pa.field("sample_id", pa.string()), pa.field("time_s", pa.float64())]
    fields += [pa.field(j, pa.float64()) for j in joints]
    fields += [pa.field(c, pa.string()) for c in SAMPLE_TRAILING]
    return pa.schema(fields, metadata={artifacts.META_KEY: artifacts.dumps(meta).encode()})


# --- reading the verify outputs -----------------------------------------------------------------------
def collect_entries(verified_dir: Path, *, samples_dir: Path | None = None) -> list[Entry]:
    """The verify JSONs of a folder (``*.json``), sorted by sample id, with their sample Parquet paths.

    The sample path is ``samples_dir/<file>`` when given, else the JSON's ``sample.file`` relative to the
    JSON's folder (verify records it relative, e.g. ``../samples/<t>.parquet``). An unreadable JSON is
    kept as an entry with an empty record, so it is listed among the rejected, not silently dropped.
    """
    if not verified_dir.is_dir():
        raise InputError(verified_dir, "not a folder of verified samples (expected processed/verified/)")
    entries = []
    for p in sorted(verified_dir.glob("*.json")):
        sid = artifacts.trial_id(p)
        try:
            rec = artifacts.read_json(p)
            if not isinstance(rec, dict):
                raise InputError(p, "expected a JSON object")
        except InputError as exc:
            entries.append(Entry(sid, p, {"_error": str(exc)}, None))
            continue
        sample = rec.get("sample") or {}
        name = sample.get("file") if isinstance(sample, Mapping) else None
        if not name:
            path = None
        elif samples_dir is not None:
            path = samples_dir / Path(name).name
        else:
            path = p.parent / name
        entries.append(Entry(sid, p, rec, path))
    return sorted(entries, key=lambda e: e.sample_id)


def _rejection(e: Entry, sha: str | None) -> str | None:
    """Why an entry cannot go in the library (None = it can), from its verify record and file hash."""
    v = e.verified
    if "_error" in v:
        return f"verify record unreadable: {v['_error']}"
    if not v.get("passed"):
        return f"failed verification: {v.get('reason') or 'no reason recorded'}"
    if e.sample_path is None:
        return "verify record names no sample file"
    if sha is None:
        return f"sample file {e.sample_path.name} not found"
    want = (v.get("sample") or {}).get("sha256")
    if want and want != sha:
        return f"sample file {e.sample_path.name} changed since it was verified (sha256 differs)"
    return None


# --- building a version and swapping it in ------------------------------------------------------------
@contextlib.contextmanager
def _lock(versions: Path) -> Iterator[None]:
    versions.mkdir(parents=True, exist_ok=True)
    fh = open(versions / ".lock", "w")  # noqa: SIM115 - held for the with block
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise LockedError(f"{versions}: another walklib library build holds the lock") from None
        yield
    finally:
        fh.close()


def versions_dir(output: Path) -> Path:
    """Where the versions of the library at ``output`` live: a sibling ``<name>.versions``."""
    return output.parent / (output.name + VERSIONS_SUFFIX)


def resolve_library(path: str | Path) -> Path:
    """The concrete version directory of a library path (follows the symlink once)."""
    p = Path(path)
    real = Path(os.path.realpath(p))
    if not (real / "index.parquet").is_file():
        raise InputError(p, "not a walklib library (no index.parquet)")
    return real


def build_library(
    entries: Iterable[Entry],
    output: Path,
    *,
    cfg: LibraryConfig,
    config_sha256: str | None,
) -> BuildResult:
    """Write a new library version from ``entries`` and swap ``output`` onto it atomically.

    Samples that passed verification (at every friction verify tried) and whose files still match their
    recorded sha256 go in, in sample-id order, one row group each, streamed so only one sample is in
    memory at a time; the others go to rejected.parquet with the reason. Every sample must have the same
    joint columns (one robot per library).

    Raises:
        InputError: ``output`` exists and is neither a library symlink nor an empty folder.
        LockedError: another build of the same library is running.
    """
    output = Path(os.path.abspath(output))
    if output.exists() and not output.is_symlink():
        if output.is_dir() and not any(output.iterdir()):
            output.rmdir()
        else:
            raise InputError(output, "exists and is not a walklib library link; move it away first")
    versions = versions_dir(output)
    with _lock(versions):
        for stale in versions.glob(".build-*"):  # left by a killed build (we hold the lock: nobody uses them)
            shutil.rmtree(stale, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=versions))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would hide the library from other readers
        try:
            result = _write_version(entries, tmp, cfg=cfg, config_sha256=config_sha256)
            final = versions / result.version
            if final.is_dir():
                shutil.rmtree(tmp)
                # identical bytes already on disk: refresh mtimes so make sees an up-to-date target
                for f in final.iterdir():
                    os.utime(f)
                result.reused = True
            else:
                os.replace(tmp, final)
            result.version_dir = final
            _swap_link(output, Path(versions.name) / result.version)
            _prune(versions, keep=cfg.keep_versions, current=result.version)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return result


def _swap_link(output: Path, target: Path) -> None:
    """Point symlink ``output`` at ``target`` (relative) in one atomic rename."""
    tmp_link = output.parent / f".{output.name}.link-{os.getpid()}"
    with contextlib.suppress(FileNotFoundError):
        tmp_link.unlink()
    os.symlink(target, tmp_link)
    os.replace(tmp_link, output)
    artifacts._fsync_dir(output.parent)  # noqa: SLF001 - same durability as every artefact


def _prune(versions: Path, *, keep: int, current: str) -> None:
    dirs = [d for d in versions.iterdir() if d.is_dir() and not d.name.startswith(".")]
    old = sorted((d for d in dirs if d.name != current), key=lambda d: d.stat().st_mtime, reverse=True)
    for d in old[keep - 1:]:
        shutil.rmtree(d, ignore_errors=True)


def _write_version(
    entries: Iterable[Entry],
    folder: Path,
    *,
    cfg: LibraryConfig,
    config_sha256: str | None,
) -> BuildResult:
    index_rows: list[dict[str, Any]] = []
    rejected: list[tuple[str, str, str]] = []
    writer: pq.ParquetWriter | None = None
    joints: list[str] | None = None
    robot: dict[str, Any] | None = None
    inputs: dict[str, dict[str, str]] = {}
    samples_tmp = folder / "samples.parquet"
    try:
        for e in entries:
            sha = None
            if e.sample_path is not None and e.sample_path.is_file():
                sha = artifacts.sha256_file(e.sample_path)
            why = _rejection(e, sha)
            source = str((e.verified.get("source_trial") if isinstance(e.verified, Mapping) else None) or e.sample_id)
            if why is None:
                assert e.sample_path is not None and sha is not None
                try:
                    frame, meta = artifacts.read_parquet(e.sample_path)
                    source = str(meta.get("source_trial") or source)
                    js = joint_columns(list(frame.columns))
                    missing = [c for c in ("time_s", *SAMPLE_TRAILING) if c not in frame.columns]
                    if missing:
                        raise InputError(e.sample_path, f"missing column(s) {', '.join(missing)}")
                    if joints is None:
                        joints = js
                        robot = dict(meta.get("robot") or {})
                    elif js != joints:
                        raise InputError(e.sample_path, "joint columns differ from the library's (another robot?)")
                    rows = library_rows(e.sample_id, frame, js)
                except InputError as exc:
                    rejected.append((e.sample_id, source, f"sample unreadable: {exc}"))
                    continue
                row = index_row(e.sample_id, e.verified, meta, rows, sample_sha256=sha)
                if writer is None:
                    schema = samples_schema(js, {"format_version": FORMAT_VERSION, "joints": js, "robot": robot})
                    writer = pq.ParquetWriter(samples_tmp, schema, compression="zstd")
                writer.write_table(pa.Table.from_pandas(rows, schema=writer.schema, preserve_index=False),
                                   row_group_size=max(len(rows), 1))
                index_rows.append(row)
                inputs[e.sample_id] = {"verified_sha256": artifacts.sha256_file(e.verified_path), "sample_sha256": sha}
            else:
                rejected.append((e.sample_id, source, why))
    finally:
        if writer is not None:
            writer.close()
    if writer is None:  # nothing accepted: an empty samples table still has the fixed columns
        joints = []
        pq.write_table(pa.Table.from_pylist([], schema=samples_schema([], {"format_version": FORMAT_VERSION,
                                                                            "joints": [], "robot": {}})),
                       samples_tmp, compression="zstd")
    meta = {
        "format_version": FORMAT_VERSION,
        "joints": joints,
        "robot": robot or {},
        "n_samples": len(index_rows),
        "n_rejected": len(rejected),
        "provenance": {
            "stage": "library",
            "code_version": artifacts.code_version(),
            "config_sha256": config_sha256,
            "inputs": inputs,
        },
    }
    index = pa.Table.from_pylist(index_rows, schema=pa.schema(list(INDEX_TYPES.items())))
    index = index.replace_schema_metadata({artifacts.META_KEY: artifacts.dumps(meta).encode()})
    pq.write_table(index, folder / "index.parquet", compression="zstd")
    rej = pa.Table.from_pylist(
        [dict(zip(REJECTED_TYPES, r, strict=True)) for r in rejected], schema=pa.schema(list(REJECTED_TYPES.items()))
    )
    pq.write_table(rej, folder / "rejected.parquet", compression="zstd")
    files = {n: artifacts.sha256_file(folder / n) for n in ("index.parquet", "samples.parquet", "rejected.parquet")}
    version = hashlib.sha256(json.dumps(files, sort_keys=True).encode()).hexdigest()[:16]
    manifest = {
        "format_version": FORMAT_VERSION,
        "version": version,
        "files": files,
        "n_samples": len(index_rows),
        "n_rejected": len(rejected),
        "robot": robot or {},
    }
    (folder / "manifest.json").write_text(artifacts.dumps(manifest))
    for f in folder.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    artifacts._fsync_dir(folder)  # noqa: SLF001
    return BuildResult(folder, version, [r["sample_id"] for r in index_rows], [(r[0], r[2]) for r in rejected])


# --- checking -----------------------------------------------------------------------------------------
LIBRARY_FILES: tuple[str, ...] = ("index.parquet", "samples.parquet", "rejected.parquet")
# the processed/ folders a library is built from, and what each holds for an index row
SOURCE_DIRS: dict[str, str] = {"samples": "sample", "verified": "verify record", "kinematics": "source trial"}


def check_library(path: str | Path, *, sources: str | Path | None = None) -> list[str]:
    """Every problem found in a library (empty = sound), one line each, naming the file and what is wrong.

    The library itself: manifest.json (format version, version name, the sha256 of the three files,
    counts); each Parquet file readable (a truncated or corrupted file is a problem line, never an
    exception); the index and rejected schemas (missing, mistyped or unexpected columns: schema drift)
    and the samples layout (sample_id, time_s, the joints the metadata lists, all float64, phase,
    support); sorted unique ids; row counts (index rows vs manifest and metadata, rejected rows,
    samples.parquet rows vs the index's n_rows); one row group per sample with the index's n_rows and
    data_sha256; no rows without an index row. With ``sources`` (the processed/ folder the library was
    built from) also :func:`check_sources`, every source folder required.
    """
    try:
        folder = resolve_library(path)
    except WalklibError as exc:
        return [str(exc)]
    problems: list[str] = []
    manifest = _check_manifest(folder, problems)
    index = _read_table(folder / "index.parquet", problems)
    rejected = _read_table(folder / "rejected.parquet", problems)
    pf = _open_parquet(folder / "samples.parquet", problems)
    if index is not None and rejected is not None and pf is not None:
        n_before = len(problems)
        _check_schemas(index, rejected, pf, problems)
        if len(problems) == n_before:  # with a wrong schema the row checks would only add noise
            _check_samples_meta(pf, problems)
            _check_counts(index, rejected, pf, manifest, problems)
            _check_rows(index, pf, problems)
    if sources is not None and index is not None:
        problems += check_sources(folder, sources, required=True).problems
    return problems


def _short(exc: BaseException) -> str:
    """An exception as one short line (pyarrow messages can span lines and repeat the path)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _check_manifest(folder: Path, problems: list[str]) -> dict[str, Any]:
    """manifest.json: readable, this format, its version name = its hashes, each file's sha256."""
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
        if not isinstance(manifest, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        problems.append(f"manifest.json: unreadable ({_short(exc)})")
        manifest = {}
    files = manifest.get("files") if isinstance(manifest.get("files"), dict) else {}
    if manifest:
        if manifest.get("format_version") != FORMAT_VERSION:
            problems.append(f"manifest.json: format_version {manifest.get('format_version')!r}, "
                            f"this walklib writes and checks {FORMAT_VERSION}")
        version = hashlib.sha256(json.dumps(files, sort_keys=True).encode()).hexdigest()[:16]
        if manifest.get("version") != version:
            problems.append(f"manifest.json: version {manifest.get('version')!r} is not the hash of its file "
                            f"hashes ({version}): the manifest was edited")
    for name in LIBRARY_FILES:
        f = folder / name
        if not f.is_file():
            problems.append(f"{name}: missing")
        elif manifest and name not in files:
            problems.append(f"manifest.json: no sha256 for {name}")
        elif manifest and artifacts.sha256_file(f) != files[name]:
            problems.append(f"{name}: sha256 differs from manifest.json (file changed or corrupted)")
    return manifest


def _read_table(f: Path, problems: list[str]) -> pa.Table | None:
    if not f.is_file():
        return None  # reported by the manifest check
    try:
        return pq.read_table(f)
    except Exception as exc:  # noqa: BLE001 - any reader error on a damaged file is a finding, not a crash
        problems.append(f"{f.name}: unreadable Parquet, truncated or corrupted ({_short(exc)})")
        return None


def _open_parquet(f: Path, problems: list[str]) -> pq.ParquetFile | None:
    if not f.is_file():
        return None
    try:
        return pq.ParquetFile(f)
    except Exception as exc:  # noqa: BLE001 - as in _read_table
        problems.append(f"{f.name}: unreadable Parquet, truncated or corrupted ({_short(exc)})")
        return None


def _schema_meta(schema: pa.Schema, name: str, problems: list[str]) -> dict[str, Any]:
    try:
        meta = artifacts.read_meta_from_schema(schema, name)
    except InputError:
        problems.append(f"{name}: walklib metadata is not valid JSON")
        return {}
    if not meta:
        problems.append(f"{name}: no walklib metadata")
    return meta


def _check_schemas(index: pa.Table, rejected: pa.Table, pf: pq.ParquetFile, problems: list[str]) -> None:
    """Columns and types of the three tables against this format (drift = missing, mistyped or extra)."""
    for name, schema, types in (("index.parquet", index.schema, INDEX_TYPES),
                                ("rejected.parquet", rejected.schema, REJECTED_TYPES)):
        for col, typ in types.items():
            if col not in schema.names:
                problems.append(f"{name}: column {col} missing")
            elif schema.field(col).type != typ:
                problems.append(f"{name}: column {col} is {schema.field(col).type}, expected {typ}")
        extra = [c for c in schema.names if c not in types]
        if extra:
            problems.append(f"{name}: unexpected column(s) {', '.join(extra)} (format_version {FORMAT_VERSION} "
                            "has no such column: schema drift)")
    sschema = pf.schema_arrow
    names = sschema.names
    if names[:2] != list(SAMPLE_FIXED) or names[-2:] != list(SAMPLE_TRAILING):
        problems.append(f"samples.parquet: columns must be sample_id, time_s, <joints>, phase, support; found {names}")
        return
    want = {"sample_id": pa.string(), "time_s": pa.float64(), "phase": pa.string(), "support": pa.string()}
    for col in names:
        typ = want.get(col, pa.float64())
        got = sschema.field(col).type
        if got != typ and not (typ == pa.string() and got == pa.large_string()):  # same values, 64-bit offsets
            problems.append(f"samples.parquet: column {col} is {sschema.field(col).type}, expected {typ}")


def _check_samples_meta(pf: pq.ParquetFile, problems: list[str]) -> None:
    """samples.parquet's metadata lists its joint columns, in order."""
    names = pf.schema_arrow.names
    joints = _schema_meta(pf.schema_arrow, "samples.parquet", problems).get("joints")
    if joints is not None and list(joints) != names[2:-2]:
        problems.append(f"samples.parquet: joint columns {names[2:-2]} differ from the metadata's joints {joints}")


def _check_counts(index: pa.Table, rejected: pa.Table, pf: pq.ParquetFile, manifest: Mapping[str, Any],
                  problems: list[str]) -> None:
    """Row counts: index vs manifest and index metadata, rejected vs manifest, samples rows vs n_rows."""
    n = index.num_rows
    meta = _schema_meta(index.schema, "index.parquet", problems)
    for where, rec in (("manifest.json", manifest), ("the index metadata", meta)):
        if rec and rec.get("n_samples") != n:
            problems.append(f"row count: index.parquet has {n} rows, {where} says {rec.get('n_samples')} samples")
    if manifest and manifest.get("n_rejected") != rejected.num_rows:
        problems.append(f"row count: rejected.parquet has {rejected.num_rows} rows, manifest.json says "
                        f"{manifest.get('n_rejected')}")
    want = sum(int(v or 0) for v in index.column("n_rows").to_pylist())
    have = pf.metadata.num_rows
    if have != want:
        problems.append(f"row count: samples.parquet has {have} rows, the index's n_rows add up to {want}")
    if pf.num_row_groups != n:
        problems.append(f"row count: samples.parquet has {pf.num_row_groups} row groups, the index {n} samples "
                        "(one row group per sample)")


def _check_rows(index: pa.Table, pf: pq.ParquetFile, problems: list[str]) -> None:
    """Sorted unique ids; each row group one sample with the index's n_rows and data_sha256, time increasing."""
    ids = index.column("sample_id").to_pylist()
    if any(i is None for i in ids):
        problems.append(f"index.parquet: row {ids.index(None)} has no sample_id")
        ids = [i or "" for i in ids]
    bad = next((k for k in range(1, len(ids)) if not ids[k - 1] < ids[k]), None)
    if bad is not None:
        problems.append(f"index.parquet: sample_id not sorted and unique: {ids[bad - 1]!r} then {ids[bad]!r} "
                        f"(rows {bad - 1}, {bad})")
    expect = {r["sample_id"]: r for r in index.select(["sample_id", "n_rows", "data_sha256"]).to_pylist()}
    seen: list[str] = []
    for g in range(pf.num_row_groups):
        try:
            rg = pf.read_row_group(g).to_pandas()
        except Exception as exc:  # noqa: BLE001 - a damaged page is a finding, not a crash
            problems.append(f"samples.parquet: row group {g} unreadable, corrupted ({_short(exc)})")
            continue
        gid = rg["sample_id"].unique()
        if len(gid) != 1:
            problems.append(f"samples.parquet: row group {g} holds {len(gid)} sample ids")
            continue
        sid = str(gid[0])
        seen.append(sid)
        rec = expect.get(sid)
        if rec is None:
            problems.append(f"samples.parquet: sample {sid} has no index row")
            continue
        if len(rg) != rec["n_rows"]:
            problems.append(f"sample {sid}: {len(rg)} rows, index says {rec['n_rows']}")
        if data_sha256(rg) != rec["data_sha256"]:
            problems.append(f"sample {sid}: rows differ from the index's data_sha256")
        t = rg["time_s"].to_numpy()
        if t.size > 1 and not np.all(np.diff(t) > 0):
            problems.append(f"sample {sid}: time_s not increasing")
    if seen != sorted(seen) or len(set(seen)) != len(seen):
        problems.append("samples.parquet: row groups not sorted by sample_id (or an id repeats)")
    for sid in sorted(set(expect) - set(seen)):
        problems.append(f"index row {sid} has no rows in samples.parquet")


@dataclass
class SourceCheck:
    """What :func:`check_sources` compared: the folder, files whose sha256 matched, problems, notes."""

    sources: Path
    matched: int = 0
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def default_sources(path: str | Path) -> Path:
    """The processed/ folder a library was built from: the folder holding the library link (its
    versions live in ``<link>.versions/`` beside it), for the link or a version directory alike."""
    folder = resolve_library(path)
    return folder.parent.parent if folder.parent.name.endswith(VERSIONS_SUFFIX) else folder.parent


def check_sources(path: str | Path, sources: str | Path | None = None, *, required: bool = False) -> SourceCheck:
    """Compare each index row's recorded sha256 with its source files where they are now.

    Under ``sources`` (default :func:`default_sources`): ``samples/<id>.parquet`` against the row's
    ``sample_sha256``, ``verified/<id>.json`` against the build's provenance (``verified_sha256``),
    ``kinematics/<source_trial>.parquet`` against the row's ``source_sha256``. Each changed or missing file
    is one problem line. A source folder that is absent altogether is a problem when ``required``, else a
    note (a library copied without its processed/ tree).
    """
    folder = resolve_library(path)
    src = Path(sources) if sources is not None else default_sources(folder)
    out = SourceCheck(src)
    try:
        index = pq.read_table(folder / "index.parquet",
                              columns=["sample_id", "source_trial", "source_sha256", "sample_sha256"])
        meta = artifacts.read_meta_from_schema(index.schema, "index.parquet")
    except Exception as exc:  # noqa: BLE001 - reported (once) by check_library as well
        out.problems.append(f"index.parquet: unreadable ({_short(exc)}): source files not checked")
        return out
    inputs = ((meta.get("provenance") or {}).get("inputs") or {}) if isinstance(meta, dict) else {}
    present = [d for d in SOURCE_DIRS if (src / d).is_dir()]
    for d in SOURCE_DIRS:
        if d not in present:
            line = (f"sources: no {d}/ folder under {src}: {SOURCE_DIRS[d]} files not checked"
                    + ("" if sources is not None else " (give --sources DIR if they are elsewhere)"))
            (out.problems if required else out.notes).append(line)
    if "verified" in present and not inputs:
        out.problems.append("index.parquet: its metadata records no verify-record hashes (provenance.inputs)")
    hashed: dict[Path, str] = {}
    for row in index.to_pylist():
        sid = str(row["sample_id"])
        trial = str(row["source_trial"] or "")
        try:
            artifacts.check_trial_id(sid)
            artifacts.check_trial_id(trial)
        except InputError:
            out.problems.append(f"sample {sid!r}: id or source trial {trial!r} is not a plain name: "
                                "sources not checked")
            continue
        wanted = {"samples": (f"{sid}.parquet", row["sample_sha256"]),
                  "verified": (f"{sid}.json", (inputs.get(sid) or {}).get("verified_sha256")),
                  "kinematics": (f"{trial}.parquet", row["source_sha256"])}
        for d in present:
            name, want = wanted[d]
            f = src / d / name
            what = f"{SOURCE_DIRS[d]} {d}/{name}"
            if not want:
                out.problems.append(f"sample {sid}: the library records no sha256 for its {what}")
            elif not f.is_file():
                out.problems.append(f"sample {sid}: {what} is missing (under {src})")
            else:
                got = hashed.get(f) or hashed.setdefault(f, artifacts.sha256_file(f))
                if got != want:
                    out.problems.append(f"sample {sid}: {what} changed since the library was built "
                                        f"(sha256 {got[:12]}..., recorded {str(want)[:12]}...)")
                else:
                    out.matched += 1
    return out


# --- reading and querying -----------------------------------------------------------------------------
def read_index(path: str | Path) -> pd.DataFrame:
    """The index table of a library (a folder or the library symlink)."""
    return pq.read_table(resolve_library(path) / "index.parquet").to_pandas()


def read_sample(path: str | Path, sample_id: str) -> pd.DataFrame:
    """One sample's rows from samples.parquet (reads only its row group)."""
    folder = resolve_library(path)
    pf = pq.ParquetFile(folder / "samples.parquet")
    ids = pq.read_table(folder / "index.parquet", columns=["sample_id"]).column("sample_id").to_pylist()
    if sample_id not in ids:
        raise InputError(folder, f"no sample {sample_id!r} in the library")
    return pf.read_row_group(ids.index(sample_id)).to_pandas()


@dataclass(frozen=True)
class Target:
    """A walk to retrieve samples for: step length [m], period [s], speed [m/s], optional body features [m]."""

    step_length_m: float
    period_s: float
    speed_mps: float
    body: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for k in ("step_length_m", "period_s", "speed_mps"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"target {k} must be a positive number, found {v!r}")
        unknown = set(self.body) - set(similarity.BODY_FEATURES)
        if unknown:
            raise ValueError(f"unknown body feature(s) {sorted(unknown)}; known: {similarity.BODY_FEATURES}")


def query(
    index: pd.DataFrame,
    target: Target,
    *,
    weights: Sequence[float],
    tie_tolerance: float = 1e-3,
    top_k: int | None = None,
) -> pd.DataFrame:
    """Rank library samples by S_ret to ``target`` (PAPER.md 5.2), ties broken by closest body features.

    Args:
        index: the library index (:func:`read_index`), N rows.
        target: the walk to match.
        weights: (a1, a2, a3) of S_ret (a3 > a1, a2; sum 1).
        tie_tolerance: S_ret values within this of a group's best are tied.
        top_k: how many rows to return (None = all).

    Returns:
        The ranked index rows (best first) with added columns ``rank`` (1 = best), ``s_ret`` and
        ``body_distance`` (dimensionless; 0 when the target has no body features).

    The ranking is :class:`pipeline.retrieval.RetrievalIndex`'s (exact: the same rows, order and values as
    s_ret + rank_with_ties over every row), built on the first query of ``index`` and reused while
    ``index`` is unchanged (:func:`pipeline.retrieval.cached_index`). Building the returned frame costs
    more than the ranking: a caller querying every cycle should hold a ``RetrievalIndex`` itself.
    """
    from pipeline import retrieval

    ranked = retrieval.cached_index(index, weights=weights, tie_tolerance=tie_tolerance).query(target, top_k)
    out = index.iloc[ranked.positions].reset_index(drop=True)
    out.insert(0, "rank", np.arange(1, len(out) + 1))
    out.insert(1, "s_ret", ranked.s_ret)
    out.insert(2, "body_distance", ranked.body_distance)
    return out
