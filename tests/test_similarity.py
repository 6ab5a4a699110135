"""Tests of pipeline.similarity: S_ret worked by hand, weight validation, body distance, tie-break."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import similarity


def test_s_ret_worked_by_hand() -> None:
    """S_ret matches the paper's formula evaluated by hand for two stored samples."""
    # sample 0 = the target exactly; sample 1: l 0.25 vs 0.2, T 8 vs 7.2, V 0.03 vs 0.0278
    w = (0.2, 0.3, 0.5)
    s = similarity.s_ret([0.2, 0.25], [7.2, 8.0], [0.2 / 7.2, 0.03], target_step_length_m=0.2,
                         target_period_s=7.2, target_speed_mps=0.2 / 7.2, weights=w)
    v = 0.2 / 7.2
    by_hand = 0.2 / (1 + 0.05 / 0.25) + 0.3 / (1 + 0.8 / 8.0) + 0.5 / (1 + abs(0.03 - v) / 0.03)
    assert s[0] == pytest.approx(1.0, abs=1e-12)
    assert s[1] == pytest.approx(by_hand, rel=1e-12)
    assert by_hand == pytest.approx(0.2 / 1.2 + 0.3 / 1.1 + 0.5 / (1 + (0.03 - v) / 0.03))


def test_s_ret_relative_to_stored_value() -> None:
    """The difference is divided by the stored sample's value, not the target's (as printed)."""
    s = similarity.s_ret([0.1], [1.0], [0.1], target_step_length_m=0.2, target_period_s=1.0,
                         target_speed_mps=0.1, weights=(0.25, 0.25, 0.5))
    assert s[0] == pytest.approx(0.25 / (1 + 0.1 / 0.1) + 0.75)


def test_s_ret_bad_stored_values_score_zero_terms() -> None:
    """A NaN or non-positive stored value contributes 0 (never the best match)."""
    s = similarity.s_ret([np.nan, 0.0], [1.0, 1.0], [0.1, 0.1], target_step_length_m=0.1, target_period_s=1.0,
                         target_speed_mps=0.1, weights=(0.25, 0.25, 0.5))
    np.testing.assert_allclose(s, [0.75, 0.75])


@pytest.mark.parametrize(
    ("w", "msg"),
    [((0.4, 0.3, 0.3), "exceed"), ((0.2, 0.2, 0.5), "sum to 1"), ((0.3, 0.35, 0.35), "exceed"),
     ((-0.1, 0.3, 0.8), "[0, 1]"), ((0.5, 0.5), "three")],
)
def test_weights_validated(w: tuple[float, ...], msg: str) -> None:
    """Weights must sum to 1 with a3 strictly above a1 and a2 (PAPER 5.2)."""
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        similarity.check_retrieval_weights(w)


def test_body_distance_relative_rms() -> None:
    """Body distance is the RMS of relative differences over the given features."""
    d = similarity.body_distance({"height_m": np.array([1.75, 1.925]), "leg_length_m": np.array([0.9, 0.9])},
                                 {"height_m": 1.75, "leg_length_m": 0.8})
    np.testing.assert_allclose(d, [np.sqrt((0 + 0.125**2) / 2), np.sqrt((0.1**2 + 0.125**2) / 2)])
    assert similarity.body_distance({"height_m": np.ones(3)}, {}).tolist() == [0, 0, 0]


def test_rank_ties_broken_by_body_distance() -> None:
    """Within the tie tolerance the closest body wins; outside it the higher score wins."""
    score = np.array([0.90, 0.9995, 1.0, 0.98])
    key = np.array([0.0, 0.01, 0.2, 0.0])
    order = similarity.rank_with_ties(score, key, tie_tolerance=1e-3)
    assert order.tolist() == [1, 2, 3, 0]
    assert similarity.rank_with_ties(score, key, tie_tolerance=0.0).tolist() == [2, 1, 3, 0]
    assert similarity.rank_with_ties(score, key, tie_tolerance=1e-3, top_k=1).tolist() == [1]


def test_rank_exact_ties_keep_row_order() -> None:
    """Equal scores and equal body distances keep row (sample id) order."""
    assert similarity.rank_with_ties([0.5, 0.5, 0.5], [0, 0, 0], tie_tolerance=0).tolist() == [0, 1, 2]


def test_rank_top_k_equals_full_ranking() -> None:
    """The top-k shortcut (argpartition) gives the first k of the full ranking, ties and all."""
    rng = np.random.default_rng(3)
    score = np.round(rng.uniform(0.5, 1.0, 5000), 3)  # many near-ties at the 1e-3 tolerance
    key = rng.uniform(0.0, 0.2, 5000)
    full = similarity.rank_with_ties(score, key, tie_tolerance=1e-3)
    for k in (1, 7, 50):
        assert similarity.rank_with_ties(score, key, tie_tolerance=1e-3, top_k=k).tolist() == full[:k].tolist()
