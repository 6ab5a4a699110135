"""Straight stretches: a trial that turns is measured on its longest straight stretch, never across the turn,
and retarget takes its cycle from that stretch along the stretch's own heading.

The turning capture is a synthetic straight walk bent at its middle: every LED point past ``x_c`` is carried
round a left arc of radius ``R`` through ``TURN_DEG`` and on along the new direction, an isometry on both
straight parts (continuous, and a planted foot stays planted), so the truth's step lengths still hold there.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.capture.anthropometry import LEDS
from pipeline.capture.synth import SynthConfig, csv_bytes, synthesize
from pipeline.commands.clean import clean_file
from pipeline.commands.ingest import ingest_file
from pipeline.commands.kinematics import kinematics_file
from pipeline.config import DEFAULT_CONFIG, load_section
from pipeline.errors import ConfigError, TrialUnusable
from pipeline.human.gait import Step
from pipeline.io.artifacts import read_parquet
from pipeline.kinematics import KinematicsConfig, compute_kinematics, straight_runs
from pipeline.retarget import compose
from pipeline.retarget.plan import RetargetConfig, close_first_cycle, retarget
from pipeline.robot.model import load_robot

RADIUS_M = 1.0
TURN_DEG = 90.0
FAST = {"fit_compare": False, "n_accel_steps": 1, "n_decel_steps": 1, "hold_s": 0.5, "squat_s": 1.0,
        "n_steady_cycles": 1, "control_rate_hz": 250.0}


def bend(p: np.ndarray, x_c: float, radius_m: float, angle_rad: float) -> np.ndarray:
    """World points ``(..., 3)`` [m]: unchanged before ``x_c``; then round a left arc (centre
    ``(x_c, radius_m)``) by their distance past ``x_c``; past the arc, straight on in the turned direction."""
    x, y = p[..., 0], p[..., 1]
    r = radius_m - y
    phi = np.clip(x - x_c, 0.0, radius_m * angle_rad) / radius_m
    d = np.maximum(x - x_c - radius_m * angle_rad, 0.0)
    bx = np.where(x < x_c, x, x_c + r * np.sin(phi) + d * np.cos(phi))
    by = np.where(x < x_c, y, radius_m - r * np.cos(phi) + d * np.sin(phi))
    return np.stack([bx, by, p[..., 2]], axis=-1)


def _synth_cfg() -> SynthConfig:
    try:
        base = load_section(DEFAULT_CONFIG, "synth", SynthConfig)
    except ConfigError:  # the [synth] table mid-edit by its owner: the model's own defaults
        base = SynthConfig()
    return dataclasses.replace(base, rate_hz=100.0, noise_mm=0.5, occlusion="none", seed=5, steady_cycles=5)


def _tracks(table: np.ndarray, folder: Path, name: str) -> Path:
    raw = folder / f"{name}.csv.gz"
    raw.write_bytes(csv_bytes(table, gz=True))
    ingest_file(raw, folder / f"{name}.ing.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
    clean_file(folder / f"{name}.ing.parquet", folder / "tracks" / f"{name}.parquet", config_path=DEFAULT_CONFIG)
    return folder / "tracks" / f"{name}.parquet"


@pytest.fixture(scope="module")
def turn(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 1.2 m/s walk of 14 steps bent left by 90 deg over a 1 m arc at its middle, through kinematics."""
    folder = tmp_path_factory.mktemp("turn")
    cap = synthesize(_synth_cfg(), [])
    px = cap.truth["pelvis_x"].to_numpy()
    x_c = 0.5 * (px.min() + px.max()) - 0.7
    table = cap.table.copy()
    for led, _, _ in LEDS:  # PhaseSpace mm (Y up, Z = -world Y) -> world m, bent, and back
        c = 2 + 4 * led
        w = np.stack([table[:, c] / 1000, -table[:, c + 2] / 1000, table[:, c + 1] / 1000], axis=-1)
        b = bend(w, x_c, RADIUS_M, np.radians(TURN_DEG))
        table[:, c], table[:, c + 1], table[:, c + 2] = b[:, 0] * 1000, b[:, 2] * 1000, -b[:, 1] * 1000
    tracks = _tracks(table, folder, "turn")
    out = folder / "k" / "turn.parquet"
    warnings = kinematics_file(tracks, out, config_path=DEFAULT_CONFIG)
    # the truth's steps: which are straight before the arc (landing before x_c) and after it (lift-off past it)
    t = cap.truth["time_s"].to_numpy()
    truth_steps = []
    for st in cap.summary["steps"]:
        sx = cap.truth[f"sole_{st['side']}_x"].to_numpy()
        lift_x = sx[max(int(np.searchsorted(t, st["start_s"])) - 1, 0)]
        land_x = sx[min(int(np.searchsorted(t, st["end_s"])) + 1, len(t) - 1)]
        where = "before" if land_x <= x_c else "after" if lift_x >= x_c + RADIUS_M * np.radians(TURN_DEG) else "turn"
        truth_steps.append(dict(st, where=where))
    return {"folder": folder, "tracks": tracks, "out": out, "warnings": warnings, "cap": cap, "table": cap.table,
            "info": json.loads(out.with_suffix(".json").read_text()), "truth_steps": truth_steps}


def _match(steps: list[dict[str, Any]], truth: list[dict[str, Any]]) -> list[int]:
    """Index of the truth step each detected step is (same side, nearest lift-off)."""
    out = []
    for st in steps:
        cands = [i for i, tr in enumerate(truth) if tr["side"] == st["side"]]
        out.append(min(cands, key=lambda i: abs(truth[i]["start_s"] - st["start_s"])))
    return out


def test_turn_gives_two_stretches_at_the_known_turn(turn: dict[str, Any]) -> None:
    """Two straight stretches, their headings 90 deg apart; each ends/starts within one step of where the
    truth's steps leave/rejoin the straight path; the steps on the arc are flagged turning, none is used."""
    info, truth = turn["info"], turn["truth_steps"]
    st = info["straight"]
    assert not st["whole_trial"] and len(st["stretches"]) == 2
    a, b = st["stretches"]
    assert (b["heading_deg"] - a["heading_deg"]) % 360 == pytest.approx(TURN_DEG, abs=2.0)
    idx = _match(info["steps"], truth)
    before = [i for i, tr in enumerate(truth) if tr["where"] == "before"]
    after = [i for i, tr in enumerate(truth) if tr["where"] == "after"]
    last_a, first_b = idx[a["steps"][-1]], idx[b["steps"][0]]
    assert abs(last_a - before[-1]) <= 1 and abs(first_b - after[0]) <= 1, (last_a, before, first_b, after)
    turning = [s for s in info["steps"] if s["stretch"] is None]
    assert turning and all(s["note"].startswith("turning") and not s["used"] for s in turning)
    assert all(truth[idx[k]]["where"] == "turn" for k, s in enumerate(info["steps"]) if s["stretch"] is None)
    used = [s for s in info["steps"] if s["used"]]
    assert [k for k, s in enumerate(info["steps"]) if s["used"]] == st["steps"]
    assert all(s["stretch"] == [x["used"] for x in st["stretches"]].index(True) for s in used)
    assert {d["step"] for d in st["dropped"]} == {k for k, s in enumerate(info["steps"]) if not s["used"]}
    assert any("the trial turns: walking parameters from its longest straight stretch" in w for w in turn["warnings"])


def test_stretch_step_lengths_and_summary_match_truth(turn: dict[str, Any]) -> None:
    """On the used stretch every step length is the truth's within 15 mm (along the stretch's own heading),
    and the summary's step length, stride time and speed are the truth's steady ones within 3 %."""
    info, truth = turn["info"], turn["truth_steps"]
    idx = _match(info["steps"], truth)
    used = [(s, truth[i]) for s, i in zip(info["steps"], idx, strict=True) if s["used"]]
    assert len(used) >= 5
    for s, tr in used:
        assert s["step_length_m"] == pytest.approx(tr["step_length_m"], abs=0.015), (s["start_s"], tr["where"])
    tj = turn["cap"].summary
    for key in ("step_length_m", "stride_time_s", "speed_mps"):
        assert info[key] == pytest.approx(tj[key], rel=0.03), key
    assert all(v is True for k, v in info["trust"].items() if k in ("speed_mps", "step_length_m"))


def test_no_long_enough_stretch_is_unusable(turn: dict[str, Any]) -> None:
    """When no straight stretch has straight_min_steps steps the trial stops with a reason saying so."""
    df, meta = read_parquet(turn["tracks"])
    cfg = dataclasses.replace(load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig), straight_min_steps=7)
    with pytest.raises(TrialUnusable, match="no straight stretch of 7 steps"):
        compute_kinematics(df, meta, cfg, trial="turn")


@pytest.fixture(scope="module")
def straight(turn: dict[str, Any]) -> dict[str, Any]:
    """The same walk, unbent, through kinematics."""
    tracks = _tracks(turn["table"], turn["folder"], "straight")
    df, meta = read_parquet(tracks)
    res = compute_kinematics(df, meta, load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig), trial="s")
    return {"tracks": df, "frame": res.frame, "summary": res.summary}


def test_straight_walk_is_one_stretch_of_the_whole_trial(straight: dict[str, Any]) -> None:
    """The same walk unbent is one stretch of every step: heading 0 (ingest's +X), nothing dropped."""
    df, res = straight["tracks"], straight
    st = res["summary"]["straight"]
    assert st["whole_trial"] and st["heading_deg"] == 0.0 and not st["dropped"]
    assert st["frames"] == [0, len(df)] and st["steps"] == list(range(len(res["summary"]["steps"])))
    assert all(s["used"] and s["stretch"] == 0 for s in res["summary"]["steps"])
    assert st["step_deviation_deg"] < 2.0


def _step(start: float, heading: float, travel: float = 1.3) -> Step:
    return Step("l", start, start + 0.4, travel, 0.1, 1.1, 1.2, 0.8, 0.3, 2.7, heading_deg=heading, travel_m=travel)


def test_straight_runs_of_known_headings() -> None:
    """Runs break at a turn, steps without a heading of their own do not break them, and a gentle arc
    (4 deg a step) is cut into runs no wider than the deviation allows."""
    heads = [0.0] * 5 + [30.0, 60.0] + [90.0] * 6
    steps = [_step(i, h) for i, h in enumerate(heads)]
    runs = straight_runs(steps, np.radians(heads), 10.0)
    assert (7, 13) in runs and (0, 5) in runs and sum(j - i for i, j in runs) == len(heads)
    with_shuffle = np.radians([0.0, 0.0, np.nan, 0.0, 0.0])
    assert straight_runs([_step(i, 0.0) for i in range(5)], with_shuffle, 10.0) == [(0, 5)]
    arc = [4.0 * i for i in range(20)]
    runs = straight_runs([_step(i, h) for i, h in enumerate(arc)], np.radians(arc), 10.0)
    assert max(j - i for i, j in runs) <= 6 and sum(j - i for i, j in runs) == 20


def test_retarget_takes_its_cycle_from_the_stretch(turn: dict[str, Any], straight: dict[str, Any]) -> None:
    """Retarget's steady swings lie inside the used stretch; its heading is the stretch's; the robot walks
    forward with the left foot left of the right, and the person's swings are as long as the same swings of
    the unbent walk (a wrong heading would shorten their travel along +X)."""
    df, _ = read_parquet(turn["out"])
    info = turn["info"]
    cfg = dataclasses.replace(RetargetConfig(), **FAST)
    sample = retarget(df, info, load_robot("gorobot2"), cfg, trial="turn")
    st, meta = info["straight"], sample.meta
    assert meta["straight"]["heading_deg"] == pytest.approx(st["heading_deg"]) and not meta["straight"]["whole_trial"]
    a, b = meta["scaling"]["steady_human_span_s"]
    assert st["start_s"] <= a < b <= st["end_s"]
    steady = [s for s in meta["steps"] if s["phase"] == "steady"]
    assert all(s["step_length_m"] > 0 for s in steady)
    assert all((s["end_m"][1] > 0) == (s["side"] == "l") for s in meta["steps"])
    f = straight["frame"]
    unbent = compose.steady_swings(compose.human_swings(
        f["time_s"].to_numpy(), {k: f[[f"sole_{k}_{c}" for c in "xyz"]].to_numpy() for k in "lr"},
        {k: f[f"contact_{k}"].to_numpy() for k in "lr"}), trim=cfg.trim_swings, n_cycles=cfg.n_steady_cycles)
    assert unbent[0].lift_s == pytest.approx(a, abs=0.02)
    assert meta["scaling"]["human_step_length_m"] == pytest.approx(
        float(np.median([w.end[0] - w.start[0] for w in unbent])), abs=0.01)


def _walk_through_contacts(rate_hz: float = 100.0) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A record that begins mid-walk: right foot down from the start, left lifts at 0.1 s, lands 0.54;
    right lifts 0.68, lands 1.06; left lifts again at 1.21; ends at 1.3 s. Soles move 1.4 m per swing."""
    t = np.arange(0, 1.3, 1 / rate_hz)
    contact = {"l": ~((t >= 0.1) & (t < 0.54)) & (t < 1.21), "r": ~((t >= 0.68) & (t < 1.06))}
    soles = {}
    for s, (a, b) in (("l", (0.1, 0.54)), ("r", (0.68, 1.06))):
        x = np.interp(t, [a, b], [0.0, 1.4]) + (0.0 if s == "l" else 0.7)
        z = np.where(contact[s], 0.0, 0.05)
        soles[s] = np.column_stack([x, np.full_like(t, 0.1 if s == "l" else -0.1), z])
    return t, soles, contact


def test_one_cycle_record_closes_its_first_double_support() -> None:
    """A walk-through record with one cycle: the first swing's double support is the one that ends the
    cycle (last landing to the same foot's next lift-off); not when the trial starts standing, nor when
    the record ends before that lift-off."""
    t, soles, contact = _walk_through_contacts()
    steady = compose.steady_swings(compose.human_swings(t, soles, contact), trim=1, n_cycles=2)
    assert [w.side for w in steady] == ["l", "r"] and not np.isfinite(steady[0].ds_before_s)
    closed, ds = close_first_cycle(steady, t, contact, end_s=float(t[-1]), standing_start_s=0.0)
    assert ds == pytest.approx(1.21 - 1.06, abs=0.011) and closed[0].ds_before_s == ds
    assert closed[1:] == steady[1:]
    assert close_first_cycle(steady, t, contact, end_s=float(t[-1]), standing_start_s=0.5)[1] is None
    assert close_first_cycle(steady, t, contact, end_s=1.15, standing_start_s=0.0)[1] is None


# --------------------------------------------------------------------------------------------------
# real trials (../shared/data)


def _real_kinematics(shared: Path, rel: str, folder: Path) -> tuple[Path, dict[str, Any], list[str]]:
    src = shared / rel
    if not src.exists():
        pytest.skip(f"{rel} not in the shared data")
    name = src.stem
    ingest_file(src, folder / f"{name}.ing.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
    clean_file(folder / f"{name}.ing.parquet", folder / f"{name}.tr.parquet", config_path=DEFAULT_CONFIG)
    out = folder / f"{name}.parquet"
    warnings = kinematics_file(folder / f"{name}.tr.parquet", out, config_path=DEFAULT_CONFIG)
    return out, json.loads(out.with_suffix(".json").read_text()), warnings


@pytest.mark.realdata
def test_camargo_loop_is_measured_on_a_straight_stretch(shared_data: Path, tmp_path: Path) -> None:
    """Camargo's level-ground loop (ingest: 212 deg of heading) gives its walking parameters from a straight
    stretch of at least 6 steps, whose steps head within the deviation of its heading, with the turn's steps
    dropped as turning; its speed is the pelvis markers' over the same complete steps within 5 %."""
    out, info, warnings = _real_kinematics(shared_data, "nimblephysics/camargo_levelground_ccw_fast_01_01.trc",
                                           tmp_path)
    st = info["straight"]
    assert not st["whole_trial"] and st["ingest_turning"] and st["n_steps"] >= 6 and len(st["stretches"]) == 2
    used = [s for s in info["steps"] if s["used"]]
    dev = [abs((s["heading_deg"] - st["heading_deg"] + 180) % 360 - 180) for s in used if s["travel_m"] >= 0.1]
    assert max(dev) < st["max_deviation_deg"] + 1.0
    assert sum(1 for d in st["dropped"] if d["why"].startswith("turning")) >= 3
    assert info["speed_mps"] is not None and 1.5 < info["speed_mps"] < 2.2
    # the pelvis markers' (tracks) speed over the stretch's complete steps
    df, _ = read_parquet(out.with_name(out.stem + ".tr.parquet"))
    full = [s for s in used if s["stride_time_s"]]
    t0, t1 = min(s["start_s"] for s in full), max(s["start_s"] + s["stride_time_s"] for s in full)
    tt = df["time_s"].to_numpy()
    cen = np.nanmean(np.stack([df[[f"{m}_x", f"{m}_y"]].to_numpy() for m in ("asis_l", "asis_r", "psis_l", "psis_r")]),
                     axis=0)
    i0, i1 = int(np.searchsorted(tt, t0)), int(np.searchsorted(tt, t1))
    speed = float(np.linalg.norm(cen[i1] - cen[i0]) / (tt[i1] - tt[i0]))
    assert info["speed_mps"] == pytest.approx(speed, rel=0.05)


@pytest.mark.realdata
def test_opencap_single_stride_keeps_its_right_leg_and_retargets(shared_data: Path, tmp_path: Path) -> None:
    """OpenCap's walk-through of one stride: the 89 %-missing thigh cluster marker is left out of the fit (the
    right leg had no sole in 89 % of the frames), and retarget builds a sample from the one measured gait
    cycle, saying that its first double support closes the cycle."""
    out, info, warnings = _real_kinematics(shared_data, "nimblephysics/opencap_subject4_walking1.trc", tmp_path)
    assert any("r_thigh5 left out of the thigh_r fit" in w for w in warnings)
    df, _ = read_parquet(out)
    assert np.isfinite(df[["sole_r_x", "sole_r_y", "sole_r_z"]].to_numpy()).all(axis=1).mean() > 0.95
    cfg = dataclasses.replace(RetargetConfig(), **FAST)
    sample = retarget(df, info, load_robot("gorobot2"), cfg, trial="opencap")
    assert any("the record begins mid-walk" in w for w in sample.warnings)
    stride = next(s["stride_time_s"] for s in info["steps"] if s["stride_time_s"])
    # the measured stride time (retarget's swings span from the last contact frame: up to 3 frames longer)
    assert sample.meta["scaling"]["human_period_s"] == pytest.approx(stride, abs=0.03)
    strict = dataclasses.replace(cfg, first_double_support="measured")
    with pytest.raises(TrialUnusable, match="no measured double support"):
        retarget(df, info, load_robot("gorobot2"), strict, trial="opencap")
