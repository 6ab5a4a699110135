"""Configuration: TOML -> frozen dataclasses, validated, with units in the field names.

Each stage declares its own frozen dataclass (in its own module) with fields made by :func:`param`;
``load_section(path, "clean", CleanConfig)`` reads ``[clean]`` of ``configs/pipeline.toml`` into it.
Unknown keys, wrong types and out-of-range values raise :class:`ConfigError` naming the key.
Nested dataclasses map to TOML sub-tables (``[retarget.balance]``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from pipeline.errors import ConfigError

T = TypeVar("T")

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "pipeline.toml"


def param(
    default: Any,
    *,
    unit: str | None = None,
    min: float | None = None,  # noqa: A002 - reads naturally at the call site
    max: float | None = None,  # noqa: A002
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
) -> Any:
    """A config field with its unit, valid range or choices and a one-line description."""
    meta = {"unit": unit, "min": min, "max": max, "choices": choices, "doc": doc}
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults (configs are frozen)")
    return dataclasses.field(default=default, metadata=meta)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises ConfigError."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(p, "<file>", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "<file>", f"not valid TOML: {exc}") from None


def _check_value(path: Path, key: str, value: Any, ftype: Any, meta: dict[str, Any]) -> Any:
    origin = typing.get_origin(ftype)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(ftype) if a is not type(None)]
        if value is None:
            return None
        ftype = args[0]
        origin = typing.get_origin(ftype)
    if ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, key, f"expected a number, found {value!r}")
        value = float(value)
    elif ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, key, f"expected an integer, found {value!r}")
    elif ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, key, f"expected true or false, found {value!r}")
    elif ftype is str:
        if not isinstance(value, str):
            raise ConfigError(path, key, f"expected a string, found {value!r}")
    elif origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, key, f"expected a list, found {value!r}")
        args = typing.get_args(ftype)
        item_t = args[0] if args else Any
        out = []
        for i, v in enumerate(value):
            if item_t is float:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ConfigError(path, f"{key}[{i}]", f"expected a number, found {v!r}")
                v = float(v)
            elif item_t is str and not isinstance(v, str):
                raise ConfigError(path, f"{key}[{i}]", f"expected a string, found {v!r}")
            out.append(v)
        value = tuple(out)
    lo, hi, choices = meta.get("min"), meta.get("max"), meta.get("choices")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if lo is not None and v < lo:
                raise ConfigError(path, key, f"must be >= {lo}{unit}, found {v}")
            if hi is not None and v > hi:
                raise ConfigError(path, key, f"must be <= {hi}{unit}, found {v}")
    if choices is not None and value not in choices:
        raise ConfigError(path, key, f"must be one of {', '.join(map(str, choices))}; found {value!r}")
    return value


def build(cls: type[T], data: dict[str, Any], *, path: Path, prefix: str) -> T:
    """Build dataclass ``cls`` from a TOML table, validating every key (missing keys take defaults)."""
    if not isinstance(data, dict):
        raise ConfigError(path, prefix, f"expected a table, found {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(path, f"{prefix}.{unknown[0]}", "unknown key (check the spelling and the unit suffix)")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in data:
            continue
        key = f"{prefix}.{name}"
        ftype = hints[name]
        if dataclasses.is_dataclass(ftype):
            kwargs[name] = build(ftype, data[name], path=path, prefix=key)  # type: ignore[arg-type]
        else:
            kwargs[name] = _check_value(path, key, data[name], ftype, dict(f.metadata))
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if callable(post):
        try:
            post()
        except ValueError as exc:
            raise ConfigError(path, prefix, str(exc)) from None
    return obj


def load_section(path: str | Path | None, section: str, cls: type[T]) -> T:
    """Read table ``section`` (dotted for sub-tables) of a TOML file into dataclass ``cls``."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data: Any = read_toml(p)
    for part in section.split("."):
        data = data.get(part, {}) if isinstance(data, dict) else {}
    return build(cls, data, path=p, prefix=section)


def section_sha256(path: str | Path | None, section: str) -> str:
    """sha256 of a section's canonical JSON: what provenance and make's config stamps record."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data: Any = read_toml(p)
    for part in section.split("."):
        data = data.get(part, {}) if isinstance(data, dict) else {}
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def as_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (for provenance and reports)."""
    return dataclasses.asdict(cfg)
