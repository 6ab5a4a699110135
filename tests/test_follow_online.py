"""Tests of pipeline.follow.online: causal gait events and walking parameters against a synthetic walk's truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.capture import synth
from pipeline.follow.online import OnlineGait

MARKERS = ["asis_l", "asis_r", "psis_l", "psis_r", "heel_l", "heel_r", "toe_l", "toe_r"]


@pytest.fixture(scope="module")
def walk():  # type: ignore[no-untyped-def]
    """A 1.75 m person at 0.3 m/s, 120 Hz, noise-free LEDs (world frame) and the generator's truth."""
    cfg = dataclasses.replace(synth.SynthConfig(), speed_mps=0.3, rate_hz=120.0, steady_cycles=3)
    motion = synth.simulate(cfg)
    leds = synth.led_positions(motion, synth.led_offsets(motion.body, led_base_m=cfg.led_base_m))
    rows = np.stack([leds[m] for m in MARKERS], axis=1)
    truth = synth.truth_summary(motion, cfg, synth.led_offsets(motion.body, led_base_m=cfg.led_base_m), [])
    return motion.time_s, rows, truth


def _run(t, rows, **kw):  # type: ignore[no-untyped-def]
    g = OnlineGait(MARKERS, 120.0, **kw)
    for i in range(len(t)):
        g.push(float(t[i]), rows[i])
    return g


def test_steady_steps_match_truth(walk) -> None:  # type: ignore[no-untyped-def]
    """Steady step lengths within 5 mm and stride times within 1 % of the generator's truth."""
    t, rows, truth = walk
    g = _run(t, rows)
    steady = [s for s in truth["steps"] if s.get("steady") and s.get("stride_time_s")]
    assert len(g.steps) >= 4 and steady
    for s in steady:
        near = min(g.steps, key=lambda x: abs(x.lift_s - s["start_s"]))
        assert abs(near.lift_s - s["start_s"]) < 0.3
        assert near.step_length_m == pytest.approx(s["step_length_m"], abs=0.005)
        assert near.stride_time_s == pytest.approx(s["stride_time_s"], rel=0.01)
        assert near.speed_mps == pytest.approx(near.step_length_m / near.stride_time_s)


def test_only_past_frames_are_used(walk) -> None:  # type: ignore[no-untyped-def]
    """Cutting the stream never changes what was already measured: the extractor is causal."""
    t, rows, _ = walk
    full = _run(t, rows)
    cut = int(0.6 * len(t))
    part = _run(t[:cut], rows[:cut])
    assert part.steps == [s for s in full.steps if s.next_lift_s <= t[cut - 1]]


def test_gaps_hold_state_and_position_is_pelvis(walk) -> None:  # type: ignore[no-untyped-def]
    """Frames with the shoe markers unseen are skipped; the position is the pelvis markers' mean x."""
    t, rows, _ = walk
    holed = rows.copy()
    holed[200:206, 4:] = np.nan
    g = _run(t, holed)
    assert len(g.steps) >= 4
    assert g.position_m == pytest.approx(float(np.mean(rows[-1, :4, 0])))


def test_needs_shoe_and_pelvis_markers() -> None:
    """A stream without shoe or without pelvis markers is refused with the reason."""
    with pytest.raises(ValueError, match="shoe"):
        OnlineGait(["asis_l"], 120.0)
    with pytest.raises(ValueError, match="pelvis"):
        OnlineGait(["heel_l", "toe_l"], 120.0)


def test_closing_step_predicts_standing_position(walk) -> None:  # type: ignore[no-untyped-def]
    """While walking no closing is seen; after the closing step the prediction is within 3 cm of where the
    pelvis comes to rest."""
    t, rows, _ = walk
    g = OnlineGait(MARKERS, 120.0)
    first = None
    for i in range(len(t)):
        g.push(float(t[i]), rows[i])
        if first is None and g.closing_position(0.35) is not None:
            first = (float(t[i]), g.closing_position(0.35))
    assert first is not None
    t_close, pred = first
    walking_end = max(s.next_lift_s for s in g.steps)
    assert t_close > walking_end
    assert pred == pytest.approx(float(np.mean(rows[-1, :4, 0])), abs=0.03)


def test_step_speed_is_the_median_of_recent_cycles() -> None:
    """The step speed the pause and the stop compare with: the median of the last n cycles, so one mis-timed
    gait event (a 0.257 m/s cycle among 0.2 m/s ones, seen on a synthetic 0.2 m/s walker whose lift-off was found
    early in a marker gap) does not move it; the trial's first (half) swing counts only while it is alone."""
    from pipeline.follow.online import PersonStep

    g = OnlineGait(MARKERS, 120.0)
    assert np.isnan(g.step_speed(3))

    def step(v: float, first: bool = False) -> PersonStep:
        return PersonStep("l", 0.0, 0.4, 2.7, 0.55, 0.55 / v, v, first)

    g.steps.append(step(0.1, first=True))
    assert g.step_speed(3) == pytest.approx(0.1)
    g.steps += [step(0.2), step(0.257), step(0.198)]
    assert g.step_speed(3) == pytest.approx(0.2)
    assert g.step_speed(1) == pytest.approx(0.198)
    g.steps += [step(0.12), step(0.1)]  # a real slow-down shows within two cycles
    assert g.step_speed(3) == pytest.approx(0.12)


def test_speed_dip_sees_a_slow_down_not_the_steps() -> None:
    """The pelvis's 0.5 s speed against its slowest 0.5 s over the stride before: a steady walk whose pelvis
    speed dips once per step (+-4 %, as the synthetic 0.2 m/s walker's) never falls under 0.95 x that; a walker
    slowing at 0.1 m/s^2 does within 0.5 s, while the 1 s speed is still above 0.85 x the walking speed."""
    g = OnlineGait(MARKERS, 240.0)
    v, stride = 0.2, 2.74
    t = np.arange(0.0, 20.0, 1 / 240)
    x = v * t + 0.04 * v * stride / (4 * np.pi) * np.sin(4 * np.pi * t / stride)  # speed v (1 + 0.04 cos)
    assert all(np.isnan(g.speed_dip(0.5, stride)))  # nothing seen yet
    ratios = []
    for ti, xi in zip(t, x, strict=True):
        g._pos_long.append((float(ti), float(xi)))  # noqa: SLF001 - the pelvis positions push() keeps
        while ti - g._pos_long[0][0] > 12.0:  # noqa: SLF001
            g._pos_long.popleft()  # noqa: SLF001
        if ti > 5.0 and int(round(ti * 240)) % 24 == 0:
            v_now, v_min = g.speed_dip(0.5, stride)
            ratios.append(v_now / v_min)
    assert min(ratios) > 0.95
    # now slow down at 0.1 m/s^2 from t = 20 s
    t2 = 20.0 + np.arange(1, 1 + int(0.5 * 240)) / 240
    x2 = x[-1] + v * (t2 - 20.0) - 0.05 * (t2 - 20.0) ** 2
    for ti, xi in zip(t2, x2, strict=True):
        g._pos_long.append((float(ti), float(xi)))  # noqa: SLF001
    v_now, v_min = g.speed_dip(0.5, stride)
    assert v_now < 0.95 * v_min
    assert (x2[-1] - np.interp(t2[-1] - 1.0, np.r_[t, t2], np.r_[x, x2])) / 1.0 > 0.85 * v  # the 1 s speed: not yet
