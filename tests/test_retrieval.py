"""Tests of pipeline.retrieval: the bounded top-k S_ret ranking equals the whole-table ranking (the
implementation of pipeline.library.query before issue 8) row for row, value for value, on generated
indexes with deliberate ties, odd values and edge cases; and library.query built on it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import library, retrieval, similarity

W = library.LibraryConfig().weights
TOL = library.LibraryConfig().tie_tolerance


@dataclass(frozen=True)
class T:
    """A target without library.Target's checks (so the tests can also pass bad ones)."""

    step_length_m: float
    period_s: float
    speed_mps: float
    body: dict[str, float] = field(default_factory=dict)


def reference(index: pd.DataFrame, target: T, k: int | None, *, weights=W, tol: float = TOL):  # type: ignore[no-untyped-def]
    """The pre-issue-8 ranking: s_ret + body_distance over every row, then rank_with_ties."""
    score = similarity.s_ret(
        index["step_length_m"].to_numpy(), index["period_s"].to_numpy(), index["speed_mps"].to_numpy(),
        target_step_length_m=target.step_length_m, target_period_s=target.period_s,
        target_speed_mps=target.speed_mps, weights=weights)
    feats = {c: index[c].to_numpy() for c in similarity.BODY_FEATURES if c in index.columns}
    dist = similarity.body_distance(feats, dict(target.body)) if len(index) else np.zeros(0)
    order = similarity.rank_with_ties(score, dist, tie_tolerance=tol, top_k=k)
    return order, score[order], dist[order]


def assert_same(ri: retrieval.RetrievalIndex, index: pd.DataFrame, target: T, k: int | None, **kw) -> None:  # type: ignore[no-untyped-def]
    order, score, dist = reference(index, target, k, **kw)
    got = ri.query(target, k)
    assert got.positions.tolist() == order.tolist()
    # identical values, not close: the scores are computed by the same operations
    assert np.array_equal(got.s_ret, score) and np.array_equal(got.body_distance, dist)
    assert got.ids.tolist() == index["sample_id"].to_numpy()[order].tolist()


def generated(n: int, seed: int, *, dup_share: float = 0.3, grid: bool = True, odd: int = 0) -> pd.DataFrame:
    """An index of n rows: walking parameters (speed = step / period) and body features, with ties.

    dup_share of the rows copy another row's walking parameters exactly (equal S_ret: the tie-break decides);
    ``grid`` snaps step lengths and periods to a coarse grid (many rows within the tie tolerance); ``odd``
    rows get a NaN, zero, negative or infinite parameter (they score 0 in that term).
    """
    rng = np.random.default_rng(seed)
    step = rng.uniform(0.05, 0.30, n)
    period = rng.uniform(0.6, 8.0, n)
    if grid:
        step = np.round(step, 2)
        period = np.round(period, 1)
    speed = step / period
    dup = rng.random(n) < dup_share
    src = rng.integers(0, n, n)
    step[dup], period[dup], speed[dup] = step[src[dup]], period[src[dup]], speed[src[dup]]
    df = pd.DataFrame({"sample_id": [f"s{i:07d}" for i in range(n)], "step_length_m": step, "period_s": period,
                       "speed_mps": speed})
    for c in similarity.BODY_FEATURES:
        df[c] = np.round(rng.uniform(0.05, 1.95, n), 2)  # coarse: equal body distances happen too
    if odd:
        rows = rng.choice(n, size=min(odd, n), replace=False)
        bad = [np.nan, 0.0, -0.1, np.inf]
        for i, r in enumerate(rows):
            df.loc[r, ("step_length_m", "period_s", "speed_mps")[i % 3]] = bad[i % 4]
        df.loc[rows[: len(rows) // 2], "height_m"] = np.nan
    return df


def targets(rng: np.random.Generator, m: int, *, body: bool = True) -> list[T]:
    out = []
    for _ in range(m):
        step, period = float(rng.uniform(0.06, 0.29)), float(rng.uniform(0.7, 7.5))
        b = {}
        if body:
            keys = rng.choice(similarity.BODY_FEATURES, size=int(rng.integers(0, 8)), replace=False)
            b = {str(c): float(rng.uniform(0.3, 1.9)) for c in keys}
        out.append(T(step, period, step / period, b))
    return out


# ------------------------------------------------------------------------------------------- equality
@pytest.mark.parametrize("n", [50, 3000, 40_000])
def test_equals_reference_on_generated_indexes(n: int) -> None:
    """Top 1, 5, 10, 40 and all rows equal the whole-table ranking, for 60 targets per size."""
    df = generated(n, seed=n)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    rng = np.random.default_rng(7)
    for i, t in enumerate(targets(rng, 60)):
        assert_same(ri, df, t, (1, 5, 10, 40)[i % 4])
    assert_same(ri, df, targets(rng, 1)[0], None)


def test_exact_duplicates_break_ties_by_body_then_row() -> None:
    """Rows with identical walking parameters come out by body distance, then by row position."""
    n = 5000
    df = generated(n, seed=3, dup_share=0.0)
    df.loc[[4000, 10, 2500, 77], ["step_length_m", "period_s", "speed_mps"]] = [0.2, 7.2, 0.2 / 7.2]
    df.loc[[4000, 10, 2500, 77], "height_m"] = [1.70, 1.90, 1.75, 1.70]
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=0.0)
    got = ri.query(T(0.2, 7.2, 0.2 / 7.2, {"height_m": 1.75}), 4)
    assert got.positions.tolist() == [2500, 77, 4000, 10]  # 0 distance; the 1.70 rows by position; 1.90
    assert np.all(got.s_ret == got.s_ret[0]) and got.s_ret[0] == pytest.approx(1.0)
    assert_same(ri, df, T(0.2, 7.2, 0.2 / 7.2, {"height_m": 1.75}), 4, tol=0.0)


@pytest.mark.parametrize("tol", [0.0, 1e-6, 1e-3, 0.02, 0.1])
def test_tie_tolerances(tol: float) -> None:
    """From no tolerance to a wide one (large tie groups) the ranking equals the reference."""
    df = generated(20_000, seed=11)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=tol)
    for t in targets(np.random.default_rng(1), 15):
        assert_same(ri, df, t, 10, tol=tol)


@pytest.mark.parametrize("weights", [(0.25, 0.25, 0.5), (0.0, 0.1, 0.9), (0.3, 0.0, 0.7), (0.33, 0.33, 0.34)])
def test_other_weights(weights: tuple[float, float, float]) -> None:
    """Any valid weights (a1 or a2 zero included) give the reference ranking."""
    df = generated(20_000, seed=5)
    ri = retrieval.RetrievalIndex(df, weights=weights, tie_tolerance=TOL)
    for t in targets(np.random.default_rng(2), 12):
        assert_same(ri, df, t, 10, weights=weights)


def test_unusable_values_score_zero_in_their_term() -> None:
    """NaN, zero, negative and infinite stored parameters (and NaN body features) rank as the reference ranks them."""
    df = generated(10_000, seed=9, odd=300)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    for t in targets(np.random.default_rng(4), 20):
        assert_same(ri, df, t, 10)
    # a target that only the odd rows match well in step length and period
    assert_same(ri, df, T(0.2, 7.2, 1.0), 10)
    small = generated(40, seed=2, odd=15)
    assert_same(retrieval.RetrievalIndex(small, weights=W), small, T(0.1, 1.0, 0.1), None)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 6000), seed=st.integers(0, 2**31), k=st.one_of(st.none(), st.integers(1, 60)),
       tol=st.sampled_from([0.0, 1e-4, 1e-3, 1e-2]), dup=st.floats(0.0, 0.9), grid=st.booleans(),
       step=st.floats(0.01, 1.0), period=st.floats(0.1, 20.0), n_body=st.integers(0, 7))
def test_property_equals_reference(n: int, seed: int, k: int | None, tol: float, dup: float, grid: bool,
                                   step: float, period: float, n_body: int) -> None:
    """Hypothesis: any index size, tie density, tolerance, k and target (inside or outside the stored range)."""
    df = generated(n, seed=seed, dup_share=dup, grid=grid, odd=n // 50)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=tol)
    body = {c: 1.0 + 0.1 * i for i, c in enumerate(similarity.BODY_FEATURES[:n_body])}
    assert_same(ri, df, T(step, period, step / period, body), k, tol=tol)


# ------------------------------------------------------------------------------------------- edges
def test_one_row() -> None:
    """A one-row index returns that row, for k = 1, 10 and None."""
    df = generated(1, seed=0)
    ri = retrieval.RetrievalIndex(df, weights=W)
    for k in (1, 10, None):
        got = ri.query(T(0.1, 1.0, 0.1), k)
        assert got.positions.tolist() == [0] and got.ids.tolist() == ["s0000000"]
        assert_same(ri, df, T(0.1, 1.0, 0.1), k)


def test_all_tied() -> None:
    """Every row with the same parameters: the order is by body distance, then row; equal to the reference."""
    n = 30_000
    df = generated(n, seed=1)
    df["step_length_m"], df["period_s"], df["speed_mps"] = 0.15, 2.0, 0.075
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    t = T(0.15, 2.0, 0.075, {"height_m": 1.0, "leg_length_m": 0.9})
    assert_same(ri, df, t, 10)
    got = ri.query(T(0.15, 2.0, 0.075), 10)
    assert got.positions.tolist() == list(range(10))  # no body: row order
    assert_same(ri, df, t, None)


def test_target_outside_the_stored_range() -> None:
    """Targets far slower, faster, shorter or longer than every sample still give the reference ranking."""
    df = generated(20_000, seed=6)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    for t in (T(0.001, 50.0, 0.00002), T(5.0, 0.1, 50.0), T(0.3, 0.6, 0.5), T(0.05, 8.0, 0.00625),
              T(2.0, 20.0, 0.1), T(0.15, 2.0, 3.0)):
        assert_same(ri, df, t, 10)


def test_empty_index_and_k_zero() -> None:
    """No rows -> an empty ranking; k = 0 -> an empty ranking."""
    df = generated(10, seed=0).iloc[:0]
    assert len(retrieval.RetrievalIndex(df, weights=W).query(T(0.1, 1.0, 0.1), 10)) == 0
    assert len(retrieval.RetrievalIndex(generated(10, 0), weights=W).query(T(0.1, 1.0, 0.1), 0)) == 0


def test_bad_input_is_refused() -> None:
    """Bad weights, a negative tolerance, a non-positive target, an unknown or non-positive body feature."""
    df = generated(100, seed=0)
    with pytest.raises(ValueError, match="speed weight"):
        retrieval.RetrievalIndex(df, weights=(0.5, 0.25, 0.25))
    with pytest.raises(ValueError, match="tie_tolerance"):
        retrieval.RetrievalIndex(df, weights=W, tie_tolerance=-1e-3)
    with pytest.raises(ValueError, match="missing|no column"):
        retrieval.RetrievalIndex(df.drop(columns=["speed_mps"]), weights=W)
    ri = retrieval.RetrievalIndex(df.drop(columns=["hip_spacing_m"]), weights=W)
    with pytest.raises(ValueError, match="target speed_mps"):
        ri.query(T(0.1, 1.0, 0.0), 5)
    with pytest.raises(ValueError, match="hip_spacing_m is not in the library index"):
        ri.query(T(0.1, 1.0, 0.1, {"hip_spacing_m": 0.2}), 5)
    with pytest.raises(ValueError, match="height_m must be > 0"):
        ri.query(T(0.1, 1.0, 0.1, {"height_m": 0.0}), 5)


def test_index_is_a_copy() -> None:
    """Changing the frame after building the index does not change the index's answers."""
    df = generated(3000, seed=0)
    ri = retrieval.RetrievalIndex(df, weights=W)
    before = ri.query(T(0.1, 1.0, 0.1), 5)
    df.loc[:, "speed_mps"] = 1.0
    after = ri.query(T(0.1, 1.0, 0.1), 5)
    assert before.positions.tolist() == after.positions.tolist()


# ------------------------------------------------------------------------------------------- library.query
def test_library_query_matches_the_reference_frame() -> None:
    """library.query returns the old frame: the ranked rows, rank 1.., s_ret, body_distance, all columns."""
    df = generated(5000, seed=8)
    t = library.Target(0.12, 1.6, 0.075, {"height_m": 1.2})
    got = library.query(df, t, weights=W, tie_tolerance=TOL, top_k=7)
    order, score, dist = reference(df, T(0.12, 1.6, 0.075, {"height_m": 1.2}), 7)
    assert list(got.columns) == ["rank", "s_ret", "body_distance", *df.columns]
    assert got["rank"].tolist() == list(range(1, 8)) and got["sample_id"].tolist() == df["sample_id"].iloc[order].tolist()
    assert np.array_equal(got["s_ret"].to_numpy(), score) and np.array_equal(got["body_distance"].to_numpy(), dist)
    assert got.index.tolist() == list(range(7))
    assert len(library.query(df, t, weights=W)) == len(df)  # top_k None: every row


def test_library_query_sees_changes_to_the_frame() -> None:
    """The cached index of a frame is rebuilt when the frame is written to (.loc, a new column, other weights)."""
    df = generated(5000, seed=8)
    t = library.Target(0.2013, 7.23, 0.2013 / 7.23)  # off the generated grid: no other row matches exactly
    first = library.query(df, t, weights=W, top_k=1)["sample_id"].iloc[0]
    assert first != "s0004321" and library.query(df, t, weights=W, top_k=1)["sample_id"].iloc[0] == first
    df.loc[4321, ["step_length_m", "period_s", "speed_mps"]] = [0.2013, 7.23, 0.2013 / 7.23]
    assert library.query(df, t, weights=W, top_k=1)["sample_id"].iloc[0] == "s0004321"
    df.iat[4321, df.columns.get_loc("speed_mps")] = 5.0
    assert library.query(df, t, weights=W, top_k=1)["sample_id"].iloc[0] != "s0004321"
    df["speed_mps"] = df["step_length_m"] / df["period_s"]
    assert library.query(df, t, weights=W, top_k=1)["sample_id"].iloc[0] == "s0004321"
    other = (0.1, 0.1, 0.8)
    order, _, _ = reference(df, T(0.2013, 7.23, 0.2013 / 7.23), 3, weights=other)
    assert library.query(df, t, weights=other, top_k=3)["sample_id"].tolist() == df["sample_id"].iloc[order].tolist()


def test_the_bound_excludes_most_rows() -> None:
    """On a 40 000-row index a top-10 query scores only a few hundred rows, most answered by the guessed run."""
    df = generated(40_000, seed=2)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    got = [ri._candidates(retrieval._target_params(t), 10) for t in targets(np.random.default_rng(3), 60)]
    scored = [rows.size for rows, _, _ in got]
    assert np.median(scored) < 1000 and max(scored) <= len(df)
    # kth known: the run alone held every row the threshold admits (no second gather)
    assert np.mean([kth is not None for _, _, kth in got]) > 0.5


# ------------------------------------------------------------------------------------------- internals
def _spy_covers(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """Record every RetrievalIndex._covers answer (guess accepted or not)."""
    seen: list[bool] = []
    real = retrieval.RetrievalIndex._covers

    def spy(self, *a):  # type: ignore[no-untyped-def]
        seen.append(real(self, *a))
        return seen[-1]

    monkeypatch.setattr(retrieval.RetrievalIndex, "_covers", spy)
    return seen


@pytest.mark.parametrize("guess_rows", [3, 12, 60, 2000])
def test_guess_accepted_or_not_gives_the_reference(monkeypatch: pytest.MonkeyPatch, guess_rows: int) -> None:
    """A run too short for its window falls back to the window's rows (one or several chunks); either way the
    ranking equals the reference, and both outcomes happen."""
    monkeypatch.setattr(retrieval, "_GUESS_ROWS", guess_rows)
    seen = _spy_covers(monkeypatch)
    df = generated(30_000, seed=21, odd=40)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    for i, t in enumerate(targets(np.random.default_rng(5), 40)):
        assert_same(ri, df, t, (1, 10, 25, 100)[i % 4])
    if guess_rows == 3:
        assert not all(seen)  # too short: the fallback ran
    if guess_rows == 2000:
        assert any(seen)


def test_short_chunk_runs_cross_chunks() -> None:
    """When the target's chunk holds fewer than k rows the run takes 2 g rows around it across chunks; equal to
    the reference for targets over the whole speed range and k up to a fifth of the table."""
    df = generated(2100, seed=2, odd=0)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    crossed = 0
    for v in np.quantile(df["speed_mps"], np.linspace(0, 1, 21)):
        for k in (150, 300, 450):
            t = T(0.15, 0.15 / float(v), float(v), {"height_m": 1.7})
            lay, lo, hi = ri._guess_run(retrieval._target_params(t), k)
            c = int(np.searchsorted(lay.starts, lo, side="right")) - 1
            crossed += hi > lay.ends[c]
            assert hi - lo >= k
            assert_same(ri, df, t, k)
    assert crossed > 0


def test_flat_and_broadcast_scoring_equal_s_ret(monkeypatch: pytest.MonkeyPatch) -> None:
    """_score_rows (flat block up to _TILE_ROWS rows, broadcasting above) equals similarity.s_ret value for value."""
    df = generated(5000, seed=4, grid=False)
    ri = retrieval.RetrievalIndex(df, weights=(0.3, 0.1, 0.6), tie_tolerance=TOL)
    tp = (0.13, 1.7, 0.13 / 1.7)
    for lo, hi in ((0, 1), (100, 160), (0, retrieval._TILE_ROWS), (0, 5000)):
        xr = ri._a.xr[lo:hi]
        ref = similarity.s_ret(xr[:, 0], xr[:, 1], xr[:, 2], target_step_length_m=tp[0], target_period_s=tp[1],
                               target_speed_mps=tp[2], weights=(0.3, 0.1, 0.6))
        assert np.array_equal(ri._score_rows(xr, np.array(tp)), ref)
    monkeypatch.setattr(retrieval, "_TILE_ROWS", 8)  # every run above the tile: the broadcasting branch
    for t in targets(np.random.default_rng(6), 10):
        assert_same(ri, df, t, 10, weights=(0.3, 0.1, 0.6))


def test_sorted_copies_are_consistent() -> None:
    """Both copies hold every usable row once, chunk by chunk in speed, by step length inside a chunk, and
    every speed quarter lies in the middle half of the chunk _guess_run picks."""
    df = generated(9000, seed=12, odd=90)
    ri = retrieval.RetrievalIndex(df, weights=W, tie_tolerance=TOL)
    usable = np.flatnonzero(np.isfinite(ri._x).all(axis=0) & (ri._x > 0).all(axis=0))
    qr = ri._quarter
    for lay in (ri._a, ri._b):
        assert np.array_equal(np.sort(lay.perm), usable)
        assert np.all(np.diff(lay.key) >= 0) and lay.starts[0] == 0 and lay.ends[-1] == usable.size
        assert lay.starts[1:] == lay.ends[:-1]
        for c, (a, b) in enumerate(zip(lay.starts, lay.ends, strict=True)):
            assert np.all(np.diff(lay.frac[a:b]) >= 0) and np.all(np.diff(lay.xr[a:b, 0]) >= 0)
            v = lay.xr[a:b, 2]
            assert v.min() == lay.vmin[c] and v.max() == lay.vmax[c]
            assert np.array_equal(lay.xr[a:b], ri._x[:, lay.perm[a:b]].T)
    for q in range(len(ri._qv)):
        lay, c = (ri._a, q // 4) if 1 <= q % 4 <= 2 else (ri._b, (q + 2) // 4)
        a, b = lay.starts[c], lay.ends[c]
        # quarter q = speed-order positions q*qr .. (q+1)*qr - 1: inside the chunk, a quarter from either end
        # (or at the table's end)
        assert a <= q * qr and min((q + 1) * qr, usable.size) <= b
        assert (q * qr - a >= qr or a == 0) and (b - (q + 1) * qr >= qr or b == usable.size)
