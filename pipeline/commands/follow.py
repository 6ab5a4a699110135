"""``walklib follow raw/follow/<t>.csv.gz --library processed/library -o reports/follow/<t>/``

Reads the person's capture (ingested in memory with the ingest stage's own functions; the follower then
sees it one frame at a time), the library (resolved once), simulates the follow trial
(pipeline.follow.trial.run_follow) and writes, atomically:

- ``summary.json``: ``max_following_error_mm`` (while following), ``final_error_mm`` (after the person
  stopped and the robot stood), ``rms_following_error_mm``, ``settling_time_s``, ``switches``, ``fell``,
  ``largest_transition_jump_deg``, ``saturated`` and more (README, follow section), the paper's figures
  beside ours, and provenance;
- ``log.parquet``: ``time_s, person_x_m, robot_x_m, error_mm, sample_id, event``, then ``robot_y_m, robot_z_m``
  (base link) and the measured joint angles [rad] under the URDF joint names (recordings animate the robot);
- ``error.png``: the following error against time (the paper's Figs. 15 and 16).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import click
import numpy as np
import pandas as pd

from pipeline.commands._common import config_option
from pipeline.config import as_dict, load_section, section_sha256
from pipeline.errors import InputError, WalklibError
from pipeline.io import artifacts

PAPER = {"max_following_error_mm": [52.0, 49.0], "final_error_mm": 10.0,
         "note": "PAPER.md 6: largest forward following error 52 mm (1.75 m person) and 49 mm (1.78 m); "
                 "within +-10 mm after following ends"}


def ingest_in_memory(src: Path, config_path: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The capture as the ingest stage would write it (frame, metadata), without writing it."""
    from pipeline.commands.ingest import choose_marker_set, markers_dir_for, read_capture
    from pipeline.ingest import IngestConfig, ingest_capture

    cfg = load_section(config_path, "ingest", IngestConfig)
    raw = read_capture(src, cfg)
    mset, choice, _notes = choose_marker_set(raw, None, cfg, markers_dir_for(config_path))
    result = ingest_capture(raw, mset, cfg, set_choice=choice)
    return result.frame, dict(result.meta)


def first_cycle_body(config_path: Path, meta: Mapping[str, Any]) -> Any:
    """A function of the frames seen so far -> the person's body features, by the clean and kinematics
    stages' own code on those frames only ({} when they cannot tell)."""
    from pipeline.clean import CleanConfig, clean_tracks
    from pipeline.commands.clean import resolve_segments
    from pipeline.kinematics import KinematicsConfig, compute_kinematics

    ccfg = load_section(config_path, "clean", CleanConfig)
    kcfg = load_section(config_path, "kinematics", KinematicsConfig)

    def body(prefix: pd.DataFrame) -> dict[str, float]:
        try:
            markers = [str(m) for m in meta["markers"]]
            rate = float(meta["rate_hz"])
            segments, _ = resolve_segments(markers, meta)
            pos = np.stack([prefix[[f"{m}_x", f"{m}_y", f"{m}_z"]].to_numpy(float) for m in markers], axis=1)
            res = clean_tracks(pos, rate, markers, segments, ccfg)
            df = pd.DataFrame({"time_s": prefix["time_s"].to_numpy(float)})
            cols = {f"{m}_{a}": res.positions[:, j, k] for j, m in enumerate(markers) for k, a in enumerate("xyz")}
            df = pd.concat([df, pd.DataFrame(cols)], axis=1)
            out = compute_kinematics(df, meta, kcfg).summary.get("body") or {}
            return {k: float(v) for k, v in out.items() if isinstance(v, (int, float)) and np.isfinite(v)}
        except (WalklibError, KeyError, ValueError, IndexError, AttributeError):
            return {}

    return body


def load_tracks(library_path: Path) -> tuple[pd.DataFrame, dict[str, Any], Any, dict[str, Any]]:
    """(index, tracks by id, robot, library meta) of a library; samples without a full steady cycle are left
    out (their ids in meta['skipped'])."""
    import pyarrow.parquet as pq

    from pipeline import library
    from pipeline.follow.splice import prepare_track
    from pipeline.robot.model import load_robot

    folder = library.resolve_library(library_path)
    index = pq.read_table(folder / "index.parquet").to_pandas()
    if index.empty:
        raise InputError(folder, "the library holds no samples")
    names = set(index["robot_name"].astype(str))
    robot = load_robot(names.pop() if len(names) == 1 and "" not in names else "gorobot2")
    pf = pq.ParquetFile(folder / "samples.parquet")
    tracks: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    ids = index["sample_id"].astype(str).tolist()
    for g, sid in enumerate(ids):
        rows = pf.read_row_group(g).to_pandas()
        try:
            tracks[sid] = prepare_track(sid, rows, robot)
        except (ValueError, KeyError) as exc:
            skipped[sid] = str(exc)
    if not tracks:
        raise InputError(folder, f"no library sample has a complete steady gait cycle ({skipped})")
    manifest = artifacts.read_json(folder / "manifest.json") if (folder / "manifest.json").exists() else {}
    return index, tracks, robot, {"version": manifest.get("version"), "skipped": skipped, "folder": folder}


def error_figure(log: pd.DataFrame, summary: Mapping[str, Any], title: str, path: Path) -> None:
    """error.png: following error [mm] against time, as the paper's Figs. 15/16, with the events marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.plot(log["time_s"], log["error_mm"], lw=1.2, color="C0", label="following error")
    band = float(summary.get("final_band_mm") or 10.0)
    for y in (52.0, -52.0):
        ax.axhline(y, color="C3", lw=0.8, ls="--")
    ax.axhspan(-band, band, color="C2", alpha=0.12, label=f"+-{band:g} mm")
    for key, ls in (("following_start_s", ":"), ("person_stop_s", "-.")):
        if summary.get(key) is not None:
            ax.axvline(summary[key], color="k", lw=0.8, ls=ls)
    ax.set_ylabel("error [mm]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax2.plot(log["time_s"], log["person_x_m"], label="person (pelvis)")
    ax2.plot(log["time_s"], log["robot_x_m"], label="robot (base)")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("x [m]")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    with artifacts.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def follow_file(src: Path, out_dir: Path, *, library_path: Path, config_path: Path,
                max_duration_s: float | None = None) -> dict[str, Any]:
    """The whole follow trial of one capture; writes summary.json, log.parquet and error.png into ``out_dir``."""
    from pipeline import library as lib
    from pipeline import verify
    from pipeline.follow.controller import FollowConfig
    from pipeline.follow.trial import run_follow
    from pipeline.human.gait import GaitConfig
    from pipeline.similarity import SimilarityConfig

    tid = artifacts.trial_id(src)
    cfg = load_section(config_path, "follow", FollowConfig)
    vcfg = load_section(config_path, "verify", verify.VerifyConfig)
    scfg = load_section(config_path, "similarity", SimilarityConfig)
    lcfg = load_section(config_path, "library", lib.LibraryConfig)
    gcfg = load_section(config_path, "kinematics.gait", GaitConfig)
    frame, meta = ingest_in_memory(src, config_path)
    index, tracks, robot, lmeta = load_tracks(library_path)
    res = run_follow(frame, meta, tracks, index, robot, cfg=cfg, vcfg=vcfg, scfg=scfg, gait_cfg=gcfg,
                     weights=lcfg.weights, tie_tolerance=lcfg.tie_tolerance,
                     body_fn=first_cycle_body(config_path, meta), max_duration_s=max_duration_s)
    summary = dict(res.summary)
    summary.update(trial=tid, final_band_mm=cfg.final_band_mm, paper=PAPER, library_version=lmeta["version"],
                   library_samples_used=sorted(tracks), library_samples_skipped=lmeta["skipped"],
                   config={"follow": as_dict(cfg)})
    folder = lmeta["folder"]
    summary["provenance"] = artifacts.provenance(
        "follow", {"capture": src, "library_index": folder / "index.parquet",
                   "library_samples": folder / "samples.parquet"},
        section_sha256(config_path, "follow"),
        other_config_sha256={s: section_sha256(config_path, s) for s in ("verify", "similarity", "library",
                                                                           "kinematics", "ingest")})
    out_dir.mkdir(parents=True, exist_ok=True)
    artifacts.write_parquet(res.log, out_dir / "log.parquet",
                            {"trial": tid, "provenance": summary["provenance"]})
    error_figure(res.log, summary, f"{tid}: following error (robot base vs person pelvis)", out_dir / "error.png")
    artifacts.write_json(summary, out_dir / "summary.json")
    return summary


@click.command(name="follow")
@click.argument("capture", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--library", "library_path", type=click.Path(exists=True, path_type=Path), required=True,
              help="The walking-sample library (processed/library).")
@click.option("-o", "--output", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder (reports/follow/<trial>/).")
@click.option("--max-duration-s", type=click.FloatRange(min=0.1), default=None,
              help="Stop the simulation after this many seconds (quick looks).")
@config_option
def command(capture: Path, library_path: Path, output: Path, max_duration_s: float | None, config_path: Path) -> None:
    """Simulate the robot following the person of CAPTURE (PAPER.md 6.2)."""
    try:
        s = follow_file(capture, output, library_path=library_path, config_path=config_path,
                        max_duration_s=max_duration_s)
    except WalklibError as exc:
        raise click.ClickException(str(exc)) from None
    def mm(v: Any) -> str:
        return "n/a" if v is None else f"{v:.1f} mm"

    click.echo(f"{s['trial']}: max following error {mm(s['max_following_error_mm'])}, final {mm(s['final_error_mm'])}, "
               f"rms {mm(s['rms_following_error_mm'])}, switches {s['switches']}, fell {s['fell']}, "
               f"saturated {s['saturated']}")
