"""The retarget stage's file job: read the kinematics pair, run :func:`pipeline.retarget.plan.retarget`,
write the sample atomically with its metadata and provenance. The CLI (``pipeline/commands/retarget.py``)
is a thin wrapper around :func:`retarget_file`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.config import DEFAULT_CONFIG, as_dict, load_section, section_sha256
from pipeline.errors import ConfigError, InputError
from pipeline.io.artifacts import provenance, read_json, read_parquet, sha256_file, trial_id, write_parquet
from pipeline.retarget.plan import RetargetConfig, retarget
from pipeline.robot.model import load_robot


def load_config(config_path: Path | str | None) -> RetargetConfig:
    """The ``[retarget]`` table (with its ``[retarget.balance]`` sub-table)."""
    return load_section(config_path, "retarget", RetargetConfig)


def kinematics_json_path(parquet: Path) -> Path:
    """The kinematics JSON beside a kinematics Parquet (``x.parquet`` -> ``x.json``; truth files too)."""
    name = parquet.name
    if name.endswith(".parquet"):
        return parquet.with_name(name[: -len(".parquet")] + ".json")
    raise InputError(parquet, "expected a .parquet kinematics file")


def retarget_file(src: Path, dst: Path, *, config_path: Path | str | None = None, robot: str | None = None) -> list[str]:
    """Retarget one kinematics file to one sample file; returns the warnings (one line each).

    Raises InputError (unreadable input, missing JSON) or TrialUnusable (the trial cannot give a valid
    sample); nothing is written then.
    """
    src, dst = Path(src), Path(dst)
    tid = trial_id(src)
    cfg = load_config(config_path)
    try:
        model = load_robot(robot or cfg.robot)
    except ConfigError as exc:
        if exc.key != "<file>" or not str(exc.reason).endswith("not found"):
            raise
        # a missing robot file is a wrong [retarget] robot (or --robot): name that key, not "<file>"
        key = "--robot" if robot else "retarget.robot"
        raise ConfigError(config_path or DEFAULT_CONFIG, key, f"robot {robot or cfg.robot!r}: {exc.path} not found "
                          "(a name in configs/robots/ or a robot TOML path)") from None
    jpath = kinematics_json_path(src)
    if not jpath.exists():
        raise InputError(src, f"the kinematics JSON {jpath.name} is not beside it")
    df, _meta = read_parquet(src)
    info = read_json(jpath)
    if not isinstance(info, dict):
        raise InputError(jpath, "expected a JSON object")
    sample = retarget(df, info, model, cfg, trial=tid)
    meta: dict[str, Any] = dict(sample.meta)
    meta.update({
        "robot": {"name": model.name, "urdf": model.urdf_path.name, "toml": model.toml_path.name,
                  "urdf_sha256": model.urdf_sha256, "toml_sha256": model.toml_sha256},
        "source_trial": tid,
        "source_sha256": sha256_file(src),
        "body": info.get("body", {}),
        "joints": {"names": list(model.joint_names), "roles": list(model.roles)},
        "config": as_dict(cfg),
        "warnings": sample.warnings,
        "provenance": provenance("retarget", {"kinematics": src, "kinematics_json": jpath,
                                              "robot_urdf": model.urdf_path, "robot_toml": model.toml_path},
                                 section_sha256(config_path, "retarget")),
    })
    write_parquet(sample.frame, dst, meta)
    return sample.warnings
