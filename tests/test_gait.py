"""Gait events (paper's foot-height rule, Zeni) and walking parameters on analytic foot trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.human.gait import (
    Event,
    GaitConfig,
    contact_from_events,
    events_foot_height,
    events_zeni,
    standing_start,
    summarise,
    walking_steps,
)

RATE = 100.0
PERIOD = 1.2
STANCE = 0.72  # s on the ground per stride (60 %)


def _bump(t: np.ndarray, a: float, b: float, height: float) -> np.ndarray:
    """A sin^2 bump of ``height`` over [a, b], 0 elsewhere."""
    out = np.zeros_like(t)
    m = (t > a) & (t < b)
    out[m] = height * np.sin(np.pi * (t[m] - a) / (b - a)) ** 2
    return out


def _crossing_times(a: float, b: float, height: float, level: float) -> tuple[float, float]:
    """Where ``_bump`` crosses ``level`` going up and coming down."""
    u = np.arcsin(np.sqrt(level / height)) / np.pi
    return a + u * (b - a), b - u * (b - a)


def _foot(t: np.ndarray, offset: float, cfg: GaitConfig, step: float = 0.6) -> tuple:
    """Heel and toe of one foot: toe off at offset + k*PERIOD, heel lifts 0.15 s before, lands after swing."""
    heel = np.zeros((len(t), 3))
    toe = np.zeros((len(t), 3))
    heel[:, 2], toe[:, 2] = 0.06, 0.03
    x_heel = np.zeros(len(t))
    hs, to = [], []
    swing = PERIOD - STANCE
    for k in range(-1, 12):
        off = offset + k * PERIOD
        heel_up, heel_down = off - 0.15, off + swing
        toe_up, toe_down = off, off + swing + 0.05
        heel[:, 2] += _bump(t, heel_up, heel_down, 0.12)
        toe[:, 2] += _bump(t, toe_up, toe_down, 0.08)
        _, land = _crossing_times(heel_up, heel_down, 0.12, cfg.delta1_m)
        lift, _ = _crossing_times(toe_up, toe_down, 0.08, cfg.delta1_m)
        if 0.05 < land < t[-1] - 0.05:
            hs.append(land)
        if 0.05 < lift < t[-1] - 0.05:
            to.append(lift)
        x_heel += step * np.clip((t - off) / swing, 0, 1)
    heel[:, 0], toe[:, 0] = x_heel, x_heel + 0.2
    return heel, toe, hs, to


def test_foot_height_rule_finds_the_band_crossings() -> None:
    """The paper's rule (6) on both shoe markers: landing = heel enters the band, lift-off = toe leaves it."""
    cfg = GaitConfig()
    t = np.arange(0, 8, 1 / RATE)
    heel, toe, hs, to = _foot(t, 0.5, cfg)
    events, contact = events_foot_height(t, heel, toe, "l", cfg)
    got_hs = [e.time_s for e in events if e.kind == "heel_strike"]
    got_to = [e.time_s for e in events if e.kind == "toe_off"]
    assert len(got_hs) == len(hs) and len(got_to) == len(to)
    # linear interpolation between 10 ms frames of a smooth curve: well under a millisecond
    assert np.max(np.abs(np.array(got_hs) - hs)) < 1e-3
    assert np.max(np.abs(np.array(got_to) - to)) < 1e-3
    assert contact[int(0.4 * RATE)] and not contact[int(0.7 * RATE)]


def test_delta2_merges_a_dip_that_is_not_a_step() -> None:
    """A marker dip during stance (no forward travel) is not taken as a step (delta2)."""
    cfg = GaitConfig()
    t = np.arange(0, 3, 1 / RATE)
    heel = np.zeros((len(t), 3))
    toe = np.zeros((len(t), 3))
    heel[:, 2], toe[:, 2] = 0.06, 0.03
    # both markers rise 30 mm for 0.2 s while the foot stays where it is
    heel[:, 2] += _bump(t, 1.0, 1.3, 0.03)
    toe[:, 2] += _bump(t, 1.0, 1.3, 0.03)
    events, contact = events_foot_height(t, heel, toe, "l", cfg)
    assert events == [] and contact.all()


def test_zeni_finds_extrema_of_heel_and_toe_relative_to_pelvis() -> None:
    """Zeni: heel strikes at the heel's largest lead over the pelvis, toe offs at the toe's largest lag."""
    cfg = GaitConfig()
    t = np.arange(0, 6, 1 / RATE)
    pelvis = np.column_stack([1.2 * t, np.zeros_like(t), np.full_like(t, 0.9)])
    phase = 2 * np.pi * t / PERIOD
    heel = pelvis + np.column_stack([0.3 * np.cos(phase), np.zeros_like(t), -0.85 * np.ones_like(t)])
    toe = pelvis + np.column_stack([0.35 * np.cos(phase - 1.0), np.zeros_like(t), -0.88 * np.ones_like(t)])
    heading = np.tile([1.0, 0.0], (len(t), 1))
    ev = events_zeni(t, heel, toe, pelvis, heading, "r", cfg)
    hs = np.array([e.time_s for e in ev if e.kind == "heel_strike"])
    to = np.array([e.time_s for e in ev if e.kind == "toe_off"])
    np.testing.assert_allclose(hs, PERIOD * np.arange(1, len(hs) + 1), atol=2e-3)
    np.testing.assert_allclose(to, PERIOD * (0.5 + np.arange(len(to))) + 1.0 / (2 * np.pi) * PERIOD, atol=2e-3)


def _two_feet_events() -> tuple[np.ndarray, list[Event], dict[str, np.ndarray]]:
    """Left lifts at 0.5 + k T, right at 0.5 + T/2 + k T; swing 0.4 s; feet travel 0.8 m per swing."""
    t = np.arange(0, 7, 1 / RATE)
    swing = 0.4
    events = []
    sole = {}
    for s, off in (("l", 0.5), ("r", 0.5 + PERIOD / 2)):
        x = np.zeros(len(t))
        for k in range(5):
            lift = off + k * PERIOD
            events += [Event(s, "toe_off", lift), Event(s, "heel_strike", lift + swing)]
            x += 0.8 * np.clip((t - lift) / swing, 0, 1)
        z = np.zeros(len(t))
        for k in range(5):
            z += _bump(t, off + k * PERIOD, off + k * PERIOD + swing, 0.05)
        sole[s] = np.column_stack([x, np.full_like(t, 0.1 if s == "l" else -0.1), z])
    return t, sorted(events, key=lambda e: e.time_s), sole


def test_walking_parameters_of_designed_events() -> None:
    """Step length, height, stride time, support times and duty ratio follow the contract's definitions."""
    t, events, sole = _two_feet_events()
    steps = walking_steps(t, events, sole)
    full = [s for s in steps if np.isfinite(s.stride_time_s)]
    assert len(full) == 8
    for s in full:
        assert s.step_length_m == pytest.approx(0.8, abs=1e-9)
        assert s.step_height_m == pytest.approx(0.05, abs=1e-3)
        assert s.stride_time_s == pytest.approx(PERIOD)
        # per cycle: each foot swings 0.4 s (one foot on the ground), the rest is double support
        assert s.single_support_s == pytest.approx(0.8, abs=1e-9)
        assert s.double_support_s == pytest.approx(0.4, abs=1e-9)
        assert s.duty_ratio == pytest.approx(2.0)
    summary, spread = summarise(steps)
    assert summary["speed_mps"] == pytest.approx(0.8 / PERIOD)
    assert summary["cadence_steps_per_min"] == pytest.approx(100.0)
    assert spread["step_length_m"] == pytest.approx(0.0, abs=1e-9)


def test_contact_mask_from_events() -> None:
    """Contact is true from heel strike to toe off, and before the first toe off of a standing start."""
    t, events, _ = _two_feet_events()
    c = contact_from_events(t, events, "l")
    assert c[0] and not c[int(0.7 * RATE)] and c[int(1.0 * RATE)]


def test_standing_start_detection() -> None:
    """A trial still for its first second gives a standing start of about 0.9 s; a moving one none."""
    cfg = GaitConfig()
    t = np.arange(0, 4, 1 / RATE)
    p = np.column_stack([np.clip(t - 1.0, 0, None) * 0.5, np.zeros_like(t), np.ones_like(t)])
    st = standing_start([p], RATE, cfg)
    assert 0.8 <= st.sum() / RATE <= 1.0 and st[0]
    moving = p + np.column_stack([0.5 * t, 0 * t, 0 * t])
    assert not standing_start([moving], RATE, cfg).any()


def test_landing_at_the_heel_lowest_point_after_the_band() -> None:
    """A heel descending at 0.3 m/s to a kink at 1.0 s then flat: the hybrid landing finds the kink."""
    from pipeline.human.gait import refine_landings

    t = np.arange(0, 2, 1 / RATE)
    z = 0.03 + np.clip(1.0 - t, 0, None) * 0.3
    z[t > 1.0] += 0.0005 * (t[t > 1.0] - 1.0)  # the heel settles a hair upwards as the foot rolls flat
    contact = z < 0.05
    (land,) = refine_landings(t, z, contact, 0.003, window_s=0.1)
    assert abs(land - 1.0) < 0.011
    (band,) = refine_landings(t, z, contact, 0.003)
    assert band == pytest.approx(0.99, abs=1e-3)


def test_no_event_where_the_foot_was_not_seen() -> None:
    """A landing hidden in a marker gap (NaN) gives no heel strike event, and no fake swing."""
    cfg = GaitConfig()
    t = np.arange(0, 8, 1 / RATE)
    heel, toe, hs, _ = _foot(t, 0.5, cfg)
    i = int(np.searchsorted(t, hs[1]))
    heel[i - 5:i + 5] = np.nan
    toe[i - 5:i + 5] = np.nan
    events, _ = events_foot_height(t, heel, toe, "l", cfg)
    got = [e.time_s for e in events if e.kind == "heel_strike"]
    assert len(got) == len(hs) - 1 and min(abs(g - hs[1]) for g in got) > 0.5


def test_toe_off_against_synthetic_truth(tmp_path) -> None:
    """Hybrid lift-offs of a short synthetic walk (60 Hz, through ingest and clean): the first one from the
    standing start (toe 10 mm above its stance low; the paper's rule was 0.1-0.35 s late) and the steady
    ones (Zeni: late by synth's toe-off model, 20-35 ms, see the README) within their pinned errors."""
    import dataclasses
    import json

    from pipeline.capture.synth import SynthConfig
    from pipeline.commands.clean import clean_file
    from pipeline.commands.ingest import ingest_file
    from pipeline.commands.synth import write_capture
    from pipeline.config import DEFAULT_CONFIG, load_section
    from pipeline.errors import ConfigError
    from pipeline.io.artifacts import read_parquet
    from pipeline.kinematics import KinematicsConfig, compute_kinematics

    try:
        base = load_section(DEFAULT_CONFIG, "synth", SynthConfig)
    except ConfigError:  # the [synth] table mid-edit by its owner
        base = SynthConfig()
    cfg = dataclasses.replace(base, rate_hz=60.0, noise_mm=1.0, occlusion="none", steady_cycles=1, seed=5)
    raw = tmp_path / "w.csv.gz"
    write_capture(cfg, [], raw, "test")
    ingest_file(raw, tmp_path / "w.ingested.parquet", config_path=DEFAULT_CONFIG, marker_set=None)
    clean_file(tmp_path / "w.ingested.parquet", tmp_path / "w.parquet", config_path=DEFAULT_CONFIG)
    df, meta = read_parquet(tmp_path / "w.parquet")
    truth = [e for e in json.loads((tmp_path / "w.truth.json").read_text())["events"] if e["kind"] == "toe_off"]
    kcfg = load_section(DEFAULT_CONFIG, "kinematics", KinematicsConfig)
    found = compute_kinematics(df, meta, kcfg, trial="w").summary["events"]
    err = []
    for ref in truth:
        cand = [e["time_s"] for e in found if e["kind"] == "toe_off" and e["side"] == ref["side"]]
        err.append(min((c - ref["time_s"] for c in cand), key=abs))
    err_ms = 1000 * np.array(err)
    assert len(err_ms) >= 4
    assert 0 <= err_ms[0] < 70, err_ms  # first lift-off from standing: never early, within 70 ms
    steady = err_ms[1:-1]
    assert np.all(np.abs(steady) < 45) and 10 < np.mean(steady) < 40, err_ms
