"""``walklib verify``: simulate each sample in PyBullet and write its verdict and metrics (JSON)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import click

from pipeline.commands._common import config_option, parallel_options, run_stage_command


def verify_file(src: Path, dst: Path, *, config_path: Path) -> list[str]:
    """Verify one sample Parquet -> its verify JSON; returns warnings (a failed verdict is one)."""
    import numpy as np

    from pipeline import verify
    from pipeline.config import load_section, section_sha256
    from pipeline.errors import InputError
    from pipeline.io import artifacts
    from pipeline.robot.model import load_robot

    cfg = load_section(config_path, "verify", verify.VerifyConfig)
    frame, meta = artifacts.read_parquet(src)
    rmeta = meta.get("robot") or {}
    robot = load_robot(rmeta.get("name") or "gorobot2")
    warnings: list[str] = []
    want = rmeta.get("urdf_sha256")
    if want and want != robot.urdf_sha256:
        warnings.append(f"{src}: robot URDF changed since the sample was made; verified on the current one")
    missing = [j for j in robot.joint_names if j not in frame.columns]
    if missing or "time_s" not in frame.columns:
        raise InputError(src, f"missing column(s) {', '.join(missing or ['time_s'])} (contract: processed/samples)")
    q = frame[list(robot.joint_names)].to_numpy(dtype=float)
    if not np.isfinite(q).all():
        row, col = np.argwhere(~np.isfinite(q))[0]
        raise InputError(src, f"joint {robot.joint_names[col]} is not a finite number", frame=int(row))
    t = frame["time_s"].to_numpy()
    if len(t) < 2 or not (t[1:] > t[:-1]).all():
        bad = int((t[1:] <= t[:-1]).argmax()) + 1 if len(t) >= 2 else 0
        raise InputError(src, "time_s must hold at least two strictly increasing values", frame=bad)
    result = verify.verify_sample(frame, robot, cfg)
    result["source_trial"] = meta.get("source_trial")
    result["sample"] = {"file": os.path.relpath(src, dst.parent), "sha256": artifacts.sha256_file(src)}
    result["provenance"] = artifacts.provenance(
        "verify", {"sample": src, "urdf": robot.urdf_path, "robot_toml": robot.toml_path},
        section_sha256(config_path, "verify"),
    )
    artifacts.write_json(result, dst)
    if not result["passed"]:
        warnings.append(f"{src}: failed verification: {result['reason']}")
    return warnings


class _Job:
    """Picklable per-file job (joblib sends it to worker processes)."""

    def __init__(self, config_path: Path) -> None:
        self.config_path = config_path

    def __call__(self, src: Path, dst: Path) -> Sequence[str]:
        return verify_file(src, dst, config_path=self.config_path)


@click.command(name="verify")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="The JSON to write (one input) or a folder (processed/verified/).")
@config_option
@parallel_options
def command(inputs: tuple[Path, ...], output: Path, config_path: Path, jobs: int, backend: str,
            scheduler: str | None) -> None:
    """Simulate robot walking samples in PyBullet (at every configured friction) and write the verdicts."""
    run_stage_command(_Job(config_path), list(inputs), output, suffix=".json", patterns=("*.parquet",),
                      stage="verify", jobs=jobs, backend=backend, scheduler=scheduler)
