"""Atomic, deterministic artefact files with provenance.

Every stage output goes through here: a temp file beside the target, flushed and fsynced, then
``os.replace`` (a killed stage leaves no file under the target name). Parquet files carry their metadata
as JSON under the schema metadata key ``walklib``; JSON files are written with sorted keys.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from typing import TYPE_CHECKING

import numpy as np

from pipeline import __version__
from pipeline.errors import InputError

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

# pandas and pyarrow are imported where they are used: `walklib config stamp` (run by every make) and the
# JSON helpers need neither, and importing them costs ~0.4 s per call.

META_KEY = b"walklib"
_TRIAL_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_CAPTURE_SUFFIXES = (".csv.gz", ".txt.gz", ".trc.gz", ".csv", ".txt", ".c3d", ".trc", ".parquet", ".json")


def sha256_file(path: str | Path) -> str:
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def trial_id(path: str | Path) -> str:
    """The trial id of a file: its name without the capture/artefact suffix; checked to be a safe name."""
    name = Path(path).name
    for suf in _CAPTURE_SUFFIXES:
        if name.lower().endswith(suf):
            name = name[: -len(suf)]
            break
    for suf in (".qc", ".truth"):
        if name.endswith(suf):
            name = name[: -len(suf)]
    check_trial_id(name, path)
    return name


def check_trial_id(tid: str, path: str | Path = "<id>") -> str:
    """Raise InputError unless ``tid`` is a plain name (no separators, no '..', no leading dot)."""
    if not _TRIAL_RE.match(tid) or ".." in tid:
        raise InputError(path, f"trial id {tid!r} is not a plain name (letters, digits, '_', '-', '.'; no '..')")
    return tid


_VERSION_CACHE: str | None = None


def code_version() -> str:
    """Package version plus the git commit of the checkout, when there is one (``0.1.0+g1a2b3c4``)."""
    global _VERSION_CACHE
    if _VERSION_CACHE is None:
        version = __version__
        try:
            root = Path(__file__).resolve().parents[2]
            commit = subprocess.run(
                ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                capture_output=True, text=True, timeout=5, check=False,
            ).stdout.strip()
            if commit:
                version += f"+g{commit}"
        except (OSError, subprocess.SubprocessError):
            pass
        _VERSION_CACHE = version
    return _VERSION_CACHE


def provenance(
    stage: str,
    inputs: Mapping[str, str | Path],
    config_sha256: str | None,
    **extra: Any,
) -> dict[str, Any]:
    """Provenance record: stage, code version, sha256 of each input (by file name) and of the config."""
    rec: dict[str, Any] = {
        "stage": stage,
        "code_version": code_version(),
        "inputs": {name: {"file": Path(p).name, "sha256": sha256_file(p)} for name, p in inputs.items()},
        "config_sha256": config_sha256,
    }
    rec.update(extra)
    return rec


def jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, Paths and non-finite floats (-> None) into plain JSON values."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj: Any) -> str:
    """Deterministic JSON text (sorted keys, NaN/Inf as null)."""
    return json.dumps(jsonable(obj), sort_keys=True, indent=2, allow_nan=False) + "\n"


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temp path beside ``target``; on success fsync and rename it onto ``target``.

    On any exception (or a kill) the temp file is removed or left under a ``.tmp`` name, never under
    ``target``.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp makes 0600 files; outputs get the usual permissions (0666 less the umask)
    os.chmod(tmp_path, 0o666 & ~_umask())
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_path, target)
        _fsync_dir(target.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_bytes_atomic(data: bytes, target: str | Path) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_json(obj: Any, target: str | Path) -> None:
    """Write ``obj`` as deterministic JSON, atomically."""
    write_bytes_atomic(dumps(obj).encode(), target)


def read_json(path: str | Path) -> Any:
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid JSON: {exc}") from None


def table_from_frame(df: pd.DataFrame, meta: Mapping[str, Any]) -> pa.Table:
    """Arrow table of ``df`` (no index) whose schema metadata holds ``meta`` under ``walklib``."""
    import pyarrow as pa

    table = pa.Table.from_pandas(df, preserve_index=False)
    return table.replace_schema_metadata({META_KEY: dumps(meta).encode()})


def write_parquet(
    df: pd.DataFrame,
    target: str | Path,
    meta: Mapping[str, Any],
    *,
    row_group_size: int | None = None,
) -> None:
    """Write ``df`` as Parquet atomically, metadata ``meta`` in the schema (deterministic bytes)."""
    table = table_from_frame(df, meta)
    with atomic_path(target) as tmp:
        import pyarrow.parquet as pq

        pq.write_table(table, tmp, compression="zstd", row_group_size=row_group_size)


def read_parquet(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a walklib Parquet file: (frame, metadata dict). Unreadable files raise InputError."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (pa.ArrowException, OSError) as exc:
        raise InputError(path, f"not a readable Parquet file: {exc}") from None
    return table.to_pandas(), read_meta_from_schema(table.schema, path)


def read_meta(path: str | Path) -> dict[str, Any]:
    """Only the walklib metadata of a Parquet file (cheap: reads the footer)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(path)
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (pa.ArrowException, OSError) as exc:
        raise InputError(path, f"not a readable Parquet file: {exc}") from None
    return read_meta_from_schema(schema, path)


def read_meta_from_schema(schema: pa.Schema, path: str | Path) -> dict[str, Any]:
    raw = (schema.metadata or {}).get(META_KEY)
    if raw is None:
        return {}
    try:
        return json.loads(raw)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"walklib metadata is not valid JSON: {exc}") from None
