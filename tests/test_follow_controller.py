"""Tests of pipeline.follow.controller: the PD law of PAPER.md 5.2, retrieval, hysteresis, saturation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from pipeline import similarity
from pipeline.follow.controller import FollowConfig, FollowController, pd_target

W = (0.25, 0.25, 0.5)


def _index() -> pd.DataFrame:
    rows = [("slow", 0.10, 5.0, 0.020), ("mid", 0.12, 4.0, 0.030), ("mid_b", 0.12, 4.0, 0.030),
            ("fast", 0.20, 2.0, 0.100)]
    df = pd.DataFrame(rows, columns=["sample_id", "step_length_m", "period_s", "speed_mps"])
    for k in similarity.BODY_FEATURES:
        df[k] = 1.0
    df.loc[df.sample_id == "mid_b", "height_m"] = 1.75
    df.loc[df.sample_id == "mid", "height_m"] = 1.60
    return df


def test_pd_law_by_hand() -> None:
    """V' = V + Kp e + Kd edot, l' = l (V'/V)^p with p = +1/2 by default, T' = l'/V'."""
    cfg = dataclasses.replace(FollowConfig(), kp_per_s=0.1, kd=0.5)
    v, step, period = pd_target(0.2, 0.03, 0.05, 0.002, cfg)
    assert v == pytest.approx(0.03 + 0.005 + 0.001)
    assert step == pytest.approx(0.2 * (v / 0.03) ** 0.5)
    assert period == pytest.approx(step / v)
    printed = dataclasses.replace(cfg, step_length_exponent=-0.5)
    assert pd_target(0.2, 0.03, 0.05, 0.002, printed)[1] < 0.2 < step


def test_pd_target_floored() -> None:
    """A large negative error cannot ask for a negative speed: the floor applies."""
    cfg = FollowConfig()
    assert pd_target(0.2, 0.03, -10.0, 0.0, cfg)[0] == cfg.min_target_speed_mps


def test_retrieval_picks_nearest_and_breaks_ties_by_body() -> None:
    """The best S_ret sample wins; of two identical samples the one with the closer body features."""
    ctrl = FollowController(_index(), dataclasses.replace(FollowConfig(), kp_per_s=0.0), weights=W, tie_tolerance=1e-3)
    d = ctrl.decide(0.0, person_step_length_m=0.12, person_speed_mps=0.03, error_m=0.0, error_rate_mps=0.0,
                    current_id=None, body={"height_m": 1.75})
    assert d.best_id == "mid_b" and d.chosen_id == "mid_b" and d.switch and not d.saturated
    d2 = ctrl.decide(0.0, person_step_length_m=0.12, person_speed_mps=0.03, error_m=0.0, error_rate_mps=0.0,
                     current_id=None, body={"height_m": 1.60})
    assert d2.best_id == "mid"


def test_hysteresis_keeps_a_similar_sample() -> None:
    """The current sample stays while S_(f-1) >= beta; a dissimilar best replaces it."""
    cfg = dataclasses.replace(FollowConfig(), kp_per_s=0.0, hysteresis_beta=0.7)
    ctrl = FollowController(_index(), cfg, weights=W, tie_tolerance=1e-3)
    d = ctrl.decide(0.0, person_step_length_m=0.12, person_speed_mps=0.03, error_m=0.0, error_rate_mps=0.0,
                    current_id="slow")
    s_prev = similarity.s_ret_pair(ctrl.params("slow"), ctrl.params(d.best_id), weights=W)
    assert d.s_prev == pytest.approx(s_prev) and s_prev >= 0.7
    assert d.chosen_id == "slow" and not d.switch
    d2 = ctrl.decide(0.0, person_step_length_m=0.2, person_speed_mps=0.1, error_m=0.0, error_rate_mps=0.0,
                     current_id="slow")
    assert d2.best_id == "fast" and d2.chosen_id == "fast" and d2.switch


def test_saturation_reported() -> None:
    """A person faster than every sample is followed with the fastest one and the decision says saturated."""
    ctrl = FollowController(_index(), FollowConfig(), weights=W, tie_tolerance=1e-3)
    d = ctrl.decide(0.0, person_step_length_m=0.5, person_speed_mps=0.4, error_m=0.2, error_rate_mps=0.0,
                    current_id=None)
    assert d.saturated and d.best_id == "fast" and d.target_speed_mps == pytest.approx(0.1)
    assert np.isfinite(d.target_period_s)


def test_follow_config_shipped_table_loads() -> None:
    """The shipped [follow] table loads; the default exponent is +1/2 (PAPER.md note)."""
    from pipeline.config import DEFAULT_CONFIG, load_section

    cfg = load_section(DEFAULT_CONFIG, "follow", FollowConfig)
    assert cfg.step_length_exponent == 0.5 and 0 <= cfg.hysteresis_beta <= 1
