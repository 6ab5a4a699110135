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


# ------------------------------------------------------------------ section 4, Q_c (PAPER.md 4, 5.3)
def test_s1_mean_and_printed_sum_by_hand() -> None:
    """S1 over two steps: mean of relative differences by default, their sum in the printed form."""
    # |0.20-0.18|/0.20 = 0.1 and |0.25-0.25|/0.25 = 0 -> mean 0.05, sum 0.1
    assert similarity.s1_step_length([0.20, 0.25], [0.18, 0.25]) == pytest.approx(1 / 1.05)
    assert similarity.s1_step_length([0.20, 0.25], [0.18, 0.25], reduction="sum") == pytest.approx(1 / 1.1)


def test_s1_one_step_and_identical() -> None:
    """One step works; identical steps give exactly 1; the printed sum falls with more equal steps."""
    assert similarity.s1_step_length([0.2], [0.1]) == pytest.approx(1 / 1.5)
    assert similarity.s2_step_height([0.03, 0.04], [0.03, 0.04]) == 1.0
    two = similarity.s1_step_length([0.2, 0.2], [0.1, 0.1], reduction="sum")
    assert two == pytest.approx(1 / 2) and similarity.s1_step_length([0.2, 0.2], [0.1, 0.1]) == pytest.approx(1 / 1.5)


def test_s3_s4_by_hand() -> None:
    """S3 and S4 divide by the robot's value: T 8 vs 7.2 -> 1/1.1; duty 4 vs 3 -> 1/1.25."""
    assert similarity.s3_period(8.0, 7.2) == pytest.approx(1 / 1.1)
    assert similarity.s4_duty_ratio(4.0, 3.0) == pytest.approx(1 / 1.25)
    assert similarity.s3_period(7.2, 7.2) == 1.0


def test_step_similarity_rejects_bad_input() -> None:
    """Zero robot values (they divide), empty and mismatched step lists raise ValueError."""
    for args in (([0.0], [0.1]), ([], []), ([0.1, 0.2], [0.1])):
        with pytest.raises(ValueError):
            similarity.s1_step_length(*args)


def test_s_c_weights_by_hand() -> None:
    """S_C = sum beta_i S_i; beta must sum to 1."""
    assert similarity.s_c([1.0, 0.5, 0.8, 0.4], [0.4, 0.1, 0.3, 0.2]) == pytest.approx(0.4 + 0.05 + 0.24 + 0.08)
    with pytest.raises(ValueError, match="sum to 1"):
        similarity.s_c([1, 1, 1, 1], [0.5, 0.5, 0.5, 0.5])


def test_s_j_by_hand_and_identical() -> None:
    """S_J over two joints and two instants, mean over time; identical motions give 1; zero angles are fine."""
    rng = np.array([2.0, 1.0])
    vrng = np.array([10.0, 10.0])
    th_r = np.array([[0.0, 0.0], [0.2, 0.1]])
    th_h = np.array([[0.2, 0.0], [0.2, 0.0]])  # per instant: 0.1 + 0 and 0 + 0.1 -> mean 0.1
    v = np.zeros((2, 2))
    vh = np.array([[1.0, 1.0], [0.0, 0.0]])  # per instant 0.2 and 0 -> mean 0.1
    s = similarity.s_j(th_r, th_h, v, vh, angle_range=rng, velocity_range=vrng, lam=0.7)
    assert s == pytest.approx(0.7 / 1.1 + 0.3 / 1.1)
    s_sum = similarity.s_j(th_r, th_h, v, vh, angle_range=rng, velocity_range=vrng, lam=0.7, reduction="sum")
    assert s_sum == pytest.approx(0.7 / 1.2 + 0.3 / 1.2)
    z = np.zeros((5, 2))
    assert similarity.s_j(z, z, z, z, angle_range=rng, velocity_range=vrng, lam=0.5) == 1.0


def test_s_total_by_hand() -> None:
    """S = alpha S_C + (1 - alpha) S_J; alpha outside [0, 1] is refused."""
    assert similarity.s_total(0.8, 0.6, alpha=0.25) == pytest.approx(0.2 + 0.45)
    with pytest.raises(ValueError):
        similarity.s_total(0.8, 0.6, alpha=1.5)


def test_q_c_range_normalised_by_hand() -> None:
    """Q_c with range normalisation: w (dtheta / range)^2 summed; identical postures give 0."""
    q = similarity.q_c([[0.1, 0.0], [0.0, 0.0]], [0.0, 0.0], weights=[1.0, 0.5], joint_range=[1.0, 2.0])
    np.testing.assert_allclose(q, [0.01, 0.0])
    q2 = similarity.q_c([0.3, -0.2], [0.1, 0.2], weights=[1.0, 0.5], joint_range=[1.0, 2.0])
    assert q2[0] == pytest.approx(0.2**2 + 0.5 * 0.2**2)


def test_q_c_printed_form_and_zero_angles() -> None:
    """The printed Q_c divides by theta_i: by hand; a zero angle gives inf unless both are zero."""
    q = similarity.q_c([[0.2, 0.1]], [0.1, 0.1], weights=[1.0, 1.0], normalise="printed")
    assert q[0] == pytest.approx(0.25)
    assert similarity.q_c([0.0, 0.1], [0.0, 0.1], weights=[1, 1], normalise="printed")[0] == 0.0
    assert np.isinf(similarity.q_c([0.0, 0.1], [0.05, 0.1], weights=[1, 1], normalise="printed")[0])
    # the guarded (default) form stays finite at zero angles
    assert np.isfinite(similarity.q_c([0.0, 0.1], [0.05, 0.1], weights=[1, 1], joint_range=[1, 1])[0])


def test_s_ret_pair_identical_and_by_hand() -> None:
    """S_(f-1) of a sample with itself is 1; against another, the S_ret form with the current as stored."""
    a = {"step_length_m": 0.2, "period_s": 8.0, "speed_mps": 0.025}
    assert similarity.s_ret_pair(a, a, weights=(0.25, 0.25, 0.5)) == pytest.approx(1.0)
    b = {"step_length_m": 0.1, "period_s": 8.0, "speed_mps": 0.0125}
    assert similarity.s_ret_pair(a, b, weights=(0.25, 0.25, 0.5)) == pytest.approx(0.25 / 1.5 + 0.25 + 0.5 / 1.5)


def test_similarity_config_validated(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """[similarity]: the betas must sum to 1, qc_weights needs six values; the shipped table loads."""
    from pipeline.config import DEFAULT_CONFIG, load_section
    from pipeline.errors import ConfigError

    cfg = load_section(DEFAULT_CONFIG, "similarity", similarity.SimilarityConfig)
    assert sum(cfg.beta) == pytest.approx(1.0)
    p = tmp_path / "c.toml"
    p.write_text("[similarity]\nbeta1_step_length = 0.5\n")
    with pytest.raises(ConfigError, match="sum to 1"):
        load_section(p, "similarity", similarity.SimilarityConfig)
    p.write_text("[similarity]\nqc_weights = [1.0, 1.0]\n")
    with pytest.raises(ConfigError, match="6 values"):
        load_section(p, "similarity", similarity.SimilarityConfig)


def test_rank_top_k_equals_full_ranking() -> None:
    """The top-k shortcut (argpartition) gives the first k of the full ranking, ties and all."""
    rng = np.random.default_rng(3)
    score = np.round(rng.uniform(0.5, 1.0, 5000), 3)  # many near-ties at the 1e-3 tolerance
    key = rng.uniform(0.0, 0.2, 5000)
    full = similarity.rank_with_ties(score, key, tie_tolerance=1e-3)
    for k in (1, 7, 50):
        assert similarity.rank_with_ties(score, key, tie_tolerance=1e-3, top_k=k).tolist() == full[:k].tolist()
