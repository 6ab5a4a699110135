"""Fast exact S_ret retrieval over a library index (PAPER.md 5.2): build once, query per gait cycle.

:class:`RetrievalIndex` holds the index columns the ranking needs as contiguous float64 arrays, and a copy
of the rows cut into chunks of consecutive speed, each chunk sorted by step length.
:meth:`RetrievalIndex.query` returns the same top-k ranking as ``similarity.s_ret`` +
``similarity.body_distance`` + ``similarity.rank_with_ties`` over the whole table (the ranking of
``pipeline.library.query`` before issue 8) -- the same rows in the same order with the same values, not
an approximation -- while scoring only rows that a bound cannot exclude.

Why it is exact. Each S_ret term ``t = 1 / (1 + |x_j - x'| / x_j)`` is at most 1, and for a stored
value x and the target x' it is at least tau exactly when ``tau x' <= x <= tau x' / (2 tau - 1)`` (no
upper limit when tau <= 1/2). Score some rows first (the rows nearest the target in speed and step
length); their k-th best score ``S_k`` is a lower bound of the whole table's k-th best, and a row can be
among the first k positions (its tie group included) only if ``S_ret_j >= thr = S_k - tie_tolerance``.
So a needed row has a speed term ``t3 >= (thr - a1 - a2) / a3`` (a window of chunks, by two
``searchsorted``), and, in a chunk whose best speed term is ``t3max``, a step-length term
``t1 >= (thr - a2 - a3 t3max) / a1`` (a window of step lengths inside the chunk, by one vectorised
``searchsorted`` over all the chunks). Only the rows in those windows are scored, then ranked with the
paper's tie-break (groups of scores within ``tie_tolerance`` of the group's best, ordered by body-feature
distance, then by row position). The bounds carry a margin of 1e-9 in S_ret, far above float64 rounding
(~1e-16), so rounding can only add rows, never drop one; the scores are computed with the operations of
``similarity.s_ret`` in its order, so they are equal to its values.

The result holds row positions (``iloc`` positions of the frame the index was built from), sample ids,
S_ret and body distances; building a DataFrame of it (``pipeline.library.query``) is left to the caller:
it costs more than the query.
"""

from __future__ import annotations

import bisect
import heapq
import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline import similarity

# the S_ret columns of the index, in the order of the weights (a1, a2, a3)
PARAM_COLUMNS: tuple[str, str, str] = ("step_length_m", "period_s", "speed_mps")
# below this many rows scoring every row is as fast as bounding
_FULL_BELOW_ROWS = 2048
# rows scored first, for the threshold: nearest the target in speed and step length
_SEED_ROWS = 64
# S_ret margin of the bounds: rounding (~1e-16) can only widen the windows, never narrow them
_MARGIN = 1e-9
# keys of rows in chunk c lie in [c, c + 0.5]; query bounds are clipped to [c - 0.25, c + 0.75]
_KEY_LO, _KEY_HI = -0.25, 0.75
# more chunks than this in the speed window: the bound excludes little, score every row
_MAX_CHUNKS = 64
# ranked in plain Python up to this many rows (numpy's per-call cost dominates below)
_PYTHON_RANK_ROWS = 64
# up to this many rows the whole table is scored in plain Python (a few hundred float operations cost less
# than numpy's per-call overhead)
_PY_FULL_ROWS = 48
# a speed window of up to this many rows is filtered by a step-length mask, a longer one by searchsorted
_MASK_ROWS = 4096


class TargetLike(Protocol):
    """What a query needs of a target (``pipeline.library.Target`` is one): SI units, body features [m]."""

    step_length_m: float
    period_s: float
    speed_mps: float
    body: Mapping[str, float]


@dataclass(frozen=True)
class Ranking:
    """A query's top k, best first: all arrays have the same length (<= k).

    Attributes:
        positions: (k,) int64 row positions in the index frame (``frame.iloc[positions]``).
        ids: (k,) the rows' ``sample_id`` values (object array; row positions as str when the frame has none).
        s_ret: (k,) S_ret of each row to the target, in [0, 1].
        body_distance: (k,) body-feature distance of each row to the target (0 when the target has none).
    """

    positions: NDArray[np.int64]
    ids: NDArray[np.object_]
    s_ret: NDArray[np.float64]
    body_distance: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.positions.size)


def _column(frame: pd.DataFrame, name: str) -> NDArray[np.float64]:
    return np.ascontiguousarray(frame[name].to_numpy(dtype=np.float64, na_value=np.nan), dtype=np.float64)


class RetrievalIndex:
    """An index table prepared for repeated S_ret queries (built once, O(N log N); a query O(rows scored)).

    Args:
        frame: the library index (``pipeline.library.read_index``), N rows with ``step_length_m``,
            ``period_s``, ``speed_mps`` [SI] and, for the tie-break, the body features of
            ``similarity.BODY_FEATURES`` [m] (those present are used), optionally ``sample_id``.
        weights: (a1, a2, a3) of S_ret, validated by ``similarity.check_retrieval_weights``.
        tie_tolerance: S_ret values within this of a group's best are tied (PAPER.md 5.2), >= 0.

    The frame's values are copied: changing the frame afterwards does not change the index.
    """

    def __init__(self, frame: pd.DataFrame, *, weights: Sequence[float], tie_tolerance: float = 1e-3) -> None:
        missing = [c for c in PARAM_COLUMNS if c not in frame.columns]
        if missing:
            raise ValueError(f"index has no column(s) {', '.join(missing)}")
        self.weights = similarity.check_retrieval_weights(weights)
        self.tie_tolerance = float(tie_tolerance)
        if not (math.isfinite(self.tie_tolerance) and self.tie_tolerance >= 0.0):
            raise ValueError(f"tie_tolerance must be a finite number >= 0, found {tie_tolerance!r}")
        self.n = n = len(frame)
        self._w = np.array(self.weights, dtype=np.float64).reshape(3, 1)
        x = np.ascontiguousarray(np.vstack([_column(frame, c) for c in PARAM_COLUMNS]))  # (3, N)
        self._x = x
        # a stored value <= 0, NaN or inf scores 0 in its term (similarity._term)
        ok = np.isfinite(x) & (x > 0)
        usable = ok.all(axis=0)
        self._ok = None if bool(usable.all()) else ok
        self._odd = np.flatnonzero(~usable).astype(np.int64)
        # an odd row's S_ret is at most the sum of the weights of its usable terms
        self._odd_best = float((self._w[:, 0] @ ok[:, self._odd]).max()) if self._odd.size else -math.inf
        self.features = {k: _column(frame, k) for k in similarity.BODY_FEATURES if k in frame.columns}
        self.ids: NDArray[np.object_] = (frame["sample_id"].to_numpy(dtype=object) if "sample_id" in frame.columns
                                         else np.arange(n).astype(str).astype(object))
        self._arange = np.arange(n, dtype=np.int64)
        # the usable rows: chunks of consecutive speed (stable: equal speeds keep row order), each chunk
        # sorted by step length; key = chunk + 0.5 (l - l_min) / l_span is sorted over the whole copy
        good = np.flatnonzero(usable)
        ng = good.size
        self._chunk = chunk = int(np.clip(round(math.sqrt(max(ng, 1))), 64, 4096))
        by_v = good[np.argsort(x[2, good], kind="stable")]
        cid = np.arange(ng) // chunk
        perm = by_v[np.lexsort((x[0, by_v], cid))]
        self._perm = perm.astype(np.int64)
        self._xp = np.ascontiguousarray(x[:, perm])
        n_chunks = -(-ng // chunk)
        v_by = x[2, by_v]
        self._chunk_vmin = np.ascontiguousarray(v_by[::chunk])
        self._chunk_vmax = np.ascontiguousarray(v_by[np.minimum(np.arange(1, n_chunks + 1) * chunk, ng) - 1])
        self._chunk_ids = np.arange(n_chunks, dtype=np.float64)
        # plain lists for bisect: a query looks up a few values, where numpy's per-call cost dominates
        self._vmin_list = self._chunk_vmin.tolist()
        self._vmax_list = self._chunk_vmax.tolist()
        lp = self._xp[0]
        self._lmin = float(lp.min()) if ng else 0.0
        span = float(lp.max()) - self._lmin if ng else 0.0
        self._lscale = 0.5 / span if span > 0 else 0.0  # 0: every key is its chunk (no step-length bound)
        self._frac = (lp - self._lmin) * self._lscale  # in [0, 0.5], non-decreasing inside a chunk
        self._key = cid.astype(np.float64) + self._frac
        # a small table is ranked in plain Python: (l, T, V) per row, None for an unusable value
        self._py_rows = ([tuple(float(v) if ok[i, r] else None for i, v in enumerate(x[:, r])) for r in range(n)]
                         if n <= _PY_FULL_ROWS else None)

    # ------------------------------------------------------------------------------------ scoring
    def _score_x(self, x: NDArray[np.float64], tcol: NDArray[np.float64],
                 ok: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """S_ret of the rows of ``x`` (3, m): the operations of ``similarity.s_ret`` in its order.

        ``1 / (1 + |x - x'| / x)`` per term (in place: one buffer), times its weight, then
        ``(a1 t1 + a2 t2) + a3 t3``; ``ok`` (3, m) marks the usable values (None: all are). Equality with
        ``similarity.s_ret``, value for value, is what tests/test_retrieval.py checks.
        """
        d = x - tcol
        if ok is None:  # every value finite and > 0: no division by zero, no warning to silence
            np.abs(d, out=d)
            np.divide(d, x, out=d)
            d += 1.0
            np.divide(1.0, d, out=d)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                np.abs(d, out=d)
                np.divide(d, x, out=d)
                d += 1.0
                np.divide(1.0, d, out=d)
        if ok is not None:
            d = np.where(ok, d, 0.0)
        d *= self._w
        # (a1 t1 + a2 t2) + a3 t3: a reduction over the 3 rows adds them in order, as s_ret does
        return np.add.reduce(d, axis=0)

    def scores(self, target: TargetLike) -> NDArray[np.float64]:
        """(N,) S_ret of every row to ``target`` (equal to ``similarity.s_ret`` over the frame)."""
        return self._score_x(self._x, _target_col(target), self._ok)

    def _all(self, tcol: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        return self._arange, self._score_x(self._x, tcol, self._ok)

    # ------------------------------------------------------------------------------------ body
    def _body_target(self, target: TargetLike) -> list[tuple[str, float]]:
        """(feature, value) pairs of the target's body, checked as ``similarity.body_distance`` checks them."""
        out = []
        for name, val in target.body.items():
            if val is None:
                continue
            t = float(val)
            if not t > 0:
                raise ValueError(f"body feature {name} must be > 0, found {t}")
            if name not in self.features:
                raise ValueError(f"body feature {name} is not in the library index")
            out.append((name, t))
        return out

    def body_distance(self, target: TargetLike, rows: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
        """Body-feature distance of the given rows (default all) to ``target``: ``similarity.body_distance``."""
        return self._distance(self._body_target(target), rows)

    def _distance(self, body: Sequence[tuple[str, float]], rows: NDArray[np.int64] | None) -> NDArray[np.float64]:
        # the operations of similarity.body_distance in its order (relative difference per feature, squares
        # summed over the features in the target's order -- np.mean over <= 7 rows adds them one by one --,
        # divided by their count, square root, not finite -> inf), written out so that a query's few rows do
        # not pay for np.vstack / np.mean
        n = self.n if rows is None else rows.size
        if not body:
            return np.zeros(n)
        acc: NDArray[np.float64] | None = None
        for name, t in body:
            col = self.features[name] if rows is None else self.features[name][rows]
            sq = np.square((col - t) / t)
            acc = sq if acc is None else acc + sq
        d = np.sqrt(acc / len(body))
        return np.where(np.isfinite(d), d, np.inf)

    # ------------------------------------------------------------------------------------ query
    def query(self, target: TargetLike, k: int | None = 10) -> Ranking:
        """The top ``k`` rows by S_ret to ``target``, ties broken by body features (PAPER.md 5.2).

        Args:
            target: step length [m], period [s], speed [m/s] (> 0) and body features [m] of the walk.
            k: how many rows (None = all; more than N gives N).

        Returns:
            The :class:`Ranking`: the same rows in the same order, with the same S_ret and body distances,
            as ranking the whole table with ``similarity.rank_with_ties``.

        Raises:
            ValueError: a target parameter not > 0, or a body feature the index lacks or not > 0.
        """
        tp = _target_params(target)
        tcol = np.array([[tp[0]], [tp[1]], [tp[2]]])
        body = self._body_target(target)
        kk = self.n if k is None else min(int(k), self.n)
        if kk <= 0:
            e = np.zeros(0)
            return Ranking(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object), e, e)
        if self._py_rows is not None:
            return self._rank_few(list(range(self.n)), self._score_py(tp), kk, body)
        rows, s = self._candidates(tcol, kk, tp)
        return self._rank(rows, s, kk, body)

    def _score_py(self, tp: tuple[float, float, float]) -> list[float]:
        """S_ret of every row in Python floats: the operations (and IEEE results) of ``similarity.s_ret``."""
        a1, a2, a3 = self.weights
        l, t, v = tp
        out = []
        for x1, x2, x3 in self._py_rows:  # type: ignore[union-attr]
            t1 = 1.0 / (1.0 + abs(x1 - l) / x1) if x1 is not None else 0.0
            t2 = 1.0 / (1.0 + abs(x2 - t) / x2) if x2 is not None else 0.0
            t3 = 1.0 / (1.0 + abs(x3 - v) / x3) if x3 is not None else 0.0
            out.append(a1 * t1 + a2 * t2 + a3 * t3)
        return out

    def _candidates(self, tcol: NDArray[np.float64], k: int,
                    tp: tuple[float, float, float] | None = None) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Row positions and their S_ret: a superset of the rows that can reach the first k positions."""
        if tp is None:
            tp = (float(tcol[0, 0]), float(tcol[1, 0]), float(tcol[2, 0]))
        ng = self._perm.size
        if ng < _FULL_BELOW_ROWS or 4 * max(k, _SEED_ROWS) >= ng:
            return self._all(tcol)
        a1, a2, a3 = self.weights
        l, v = tp[0], tp[2]
        n_chunks = len(self._vmin_list)
        # seed: the rows of the chunk holding the target speed whose step length is nearest the target's
        j = min(max(bisect.bisect_right(self._vmin_list, v) - 1, 0), n_chunks - 1)
        p = int(self._key.searchsorted(j + (l - self._lmin) * self._lscale))
        m = max(_SEED_ROWS, 2 * k)
        lo = min(max(p - m // 2, 0), ng - m)
        seed = self._score_x(self._xp[:, lo:lo + m], tcol)
        thr = float(np.partition(seed, m - k)[m - k]) - self.tie_tolerance - _MARGIN
        # chunks whose speeds can give t3 >= tau3
        tau3 = (thr - a1 - a2) / a3
        if tau3 <= 0.0:
            return self._all(tcol)
        c0 = bisect.bisect_left(self._vmax_list, tau3 * v)
        c1 = bisect.bisect_right(self._vmin_list, tau3 * v / (2.0 * tau3 - 1.0)) if tau3 > 0.5 else n_chunks
        if c1 - c0 > _MAX_CHUNKS:
            return self._all(tcol)
        # in every such chunk, the step lengths that can give t1 >= tau1 (t2, t3 <= 1): key bounds
        tau1 = (thr - a2 - a3) / a1 if a1 > 0.0 else 0.0
        if tau1 > 0.0:
            k_lo = min(max((tau1 * l - self._lmin) * self._lscale, _KEY_LO), _KEY_HI)
            k_hi = (min(max((tau1 * l / (2.0 * tau1 - 1.0) - self._lmin) * self._lscale, _KEY_LO), _KEY_HI)
                    if tau1 > 0.5 else _KEY_HI)
        else:
            k_lo, k_hi = _KEY_LO, _KEY_HI
        a, b = c0 * self._chunk, min(c1 * self._chunk, ng)
        if b - a <= _MASK_ROWS:
            # the rows of those chunks whose step-length key lies in [k_lo, k_hi]
            # |frac - centre| <= half-width, the half-width widened by 1e-12 (key rounding is ~1e-17; the
            # S_ret margin already widened the window by ~1e-9 in these units)
            centre, half = 0.5 * (k_lo + k_hi), 0.5 * (k_hi - k_lo) + 1e-12
            sel = (np.abs(self._frac[a:b] - centre) <= half).nonzero()[0]
            if 4 * sel.size >= ng:
                return self._all(tcol)
            rows, xs = self._perm[a:b][sel], self._xp[:, a:b][:, sel]
        else:
            bounds = self._key.searchsorted(self._chunk_ids[c0:c1, None] + (k_lo, k_hi)).tolist()
            if not bounds or sum(hi - lo for lo, hi in bounds) * 4 >= ng:
                return self._all(tcol)
            rows = np.concatenate([self._perm[lo:hi] for lo, hi in bounds])
            xs = np.concatenate([self._xp[:, lo:hi] for lo, hi in bounds], axis=1)
        s = self._score_x(xs, tcol)
        if self._odd.size and self._odd_best >= thr:
            # rows with an unusable value, at most the sum of their usable terms' weights: scored if that can
            # reach the threshold
            rows = np.concatenate([rows, self._odd])
            s = np.concatenate([s, self._score_x(self._x[:, self._odd], tcol, self._ok[:, self._odd])])
        return rows, s

    def _rank(self, rows: NDArray[np.int64], s: NDArray[np.float64], k: int,
              body: Sequence[tuple[str, float]]) -> Ranking:
        """``similarity.rank_with_ties`` restricted to ``rows`` (a superset of the rows it can return)."""
        tol = self.tie_tolerance
        if rows.size > k:
            # every row of the groups that fill the first k positions scores >= the k-th best - tol
            kth = float(np.partition(s, s.size - k)[s.size - k])
            keep = np.flatnonzero(s >= kth - tol)
            rows, s = rows[keep], s[keep]
        if rows.size <= _PYTHON_RANK_ROWS:
            return self._rank_few(rows.tolist(), s.tolist(), k, body, filtered=True, rows_np=rows)
        # the full ranking sorts -S_ret stably over row positions: order by (-S_ret, row)
        order = np.lexsort((rows, -s))
        rows, s = rows[order], s[order]
        # greedy groups from the top: the best remaining score anchors a group of every remaining row
        # scoring >= anchor - tol (rank_with_ties' searchsorted on -S_ret, for every anchor at once)
        ends = (-s).searchsorted(-(s - tol), side="right").tolist()
        sizes = []
        start, n = 0, rows.size
        while start < k and start < n:
            end = max(ends[start], start + 1)
            sizes.append(end - start)
            start = end
        m = start  # rows in the groups that fill the first k positions
        rows, s = rows[:m], s[:m]
        key = self._distance(body, rows)
        if m > len(sizes):  # a group holds more than one row: order within groups by (distance, row)
            pick = np.lexsort((rows, key, np.repeat(np.arange(len(sizes)), sizes)))[:k]
        else:
            pick = self._arange[:min(k, m)]
        pos = rows[pick]
        return Ranking(pos, self.ids[pos], s[pick], key[pick])

    def _rank_few(self, rows: list[int], s: list[float], k: int, body: Sequence[tuple[str, float]], *,
                  filtered: bool = False, rows_np: NDArray[np.int64] | None = None) -> Ranking:
        """:meth:`_rank` for a few rows in plain Python floats (IEEE doubles: the values numpy gives).

        ``filtered``: the rows are already those scoring >= the k-th best - tol.
        """
        tol = self.tie_tolerance
        if len(s) > k and not filtered:
            kth = heapq.nlargest(k, s)[-1]
            floor0 = kth - tol
            pairs = [(-x, r) for x, r in zip(s, rows, strict=True) if x >= floor0]
        else:
            pairs = [(-x, r) for x, r in zip(s, rows, strict=True)]
        # the distances, as _distance computes them (for the rows that can be returned), before sorting
        dist_of = dict(zip(rows, self._distance_list(body, rows, rows_np), strict=True)) if body else None
        pairs.sort()  # by (-S_ret, row): the full ranking's stable sort; rows are unique
        dist = [dist_of[r] for _, r in pairs] if dist_of is not None else [0.0] * len(pairs)
        out: list[tuple[float, int, float]] = []  # (distance, row, -S_ret)
        start, n = 0, len(pairs)
        while start < k and start < n:
            floor = -(-pairs[start][0] - tol)  # the group: -S_ret <= -(anchor - tol), rank_with_ties' test
            end = start + 1
            while end < n and pairs[end][0] <= floor:
                end += 1
            if end - start == 1:
                out.append((dist[start], pairs[start][1], pairs[start][0]))
            else:  # within a group by (distance, row)
                out.extend(sorted((dist[i], pairs[i][1], pairs[i][0]) for i in range(start, end)))
            start = end
        arr = np.array(out[:k], dtype=np.float64).reshape(-1, 3)  # rows < 2^53: exact as floats
        pos = arr[:, 1].astype(np.int64)
        return Ranking(pos, self.ids[pos], -arr[:, 2], arr[:, 0])

    def _distance_list(self, body: Sequence[tuple[str, float]], rows: list[int],
                       rows_np: NDArray[np.int64] | None = None) -> list[float]:
        """:meth:`_distance` of a few rows in Python floats: the same operations, the same values."""
        if not body:
            return [0.0] * len(rows)
        idx = np.array(rows, dtype=np.int64) if rows_np is None else rows_np
        acc = [0.0] * len(rows)  # 0 + r0^2 = r0^2 exactly
        for name, t in body:
            vals = self.features[name][idx].tolist()
            for i, f in enumerate(vals):
                r = (f - t) / t
                acc[i] += r * r
        inv = len(body)
        out = []
        for a in acc:
            d = math.sqrt(a / inv)  # nan stays nan
            out.append(d if math.isfinite(d) else math.inf)
        return out


def _target_params(target: TargetLike) -> tuple[float, float, float]:
    """(l', T', V') of the target, checked positive and finite."""
    out = []
    for name in PARAM_COLUMNS:
        v = float(getattr(target, name))
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"target {name} must be a positive number, found {v!r}")
        out.append(v)
    return out[0], out[1], out[2]


def _target_col(target: TargetLike) -> NDArray[np.float64]:
    """(3, 1) target (l', T', V'), checked positive and finite."""
    return np.array(_target_params(target)).reshape(3, 1)


# --------------------------------------------------------------------------------------------- cache
# index frames -> their RetrievalIndex, for callers that pass the same DataFrame query after query
# (pipeline.library.query). Entry: (weakref to the frame, fingerprint, lazy copy of the used columns, index).
_CACHE: dict[int, tuple[weakref.ref[pd.DataFrame], tuple[object, ...], pd.DataFrame, RetrievalIndex]] = {}
_CACHE_SIZE = 8


def _used_columns(frame: pd.DataFrame) -> list[str]:
    return [*PARAM_COLUMNS, *(k for k in similarity.BODY_FEATURES if k in frame.columns)]


def _fingerprint(frame: pd.DataFrame, cols: Sequence[str]) -> tuple[object, ...]:
    """Row count, the used columns and the address of each one's values."""
    ptrs = []
    for c in cols:
        a = frame[c].to_numpy()
        ptrs.append(a.__array_interface__["data"][0] if a.dtype == np.float64 else None)
    return (len(frame), tuple(cols), tuple(ptrs))


def cached_index(frame: pd.DataFrame, *, weights: Sequence[float], tie_tolerance: float = 1e-3) -> RetrievalIndex:
    """The :class:`RetrievalIndex` of ``frame``, built on the first call and reused while ``frame`` is unchanged.

    "Unchanged" is checked on every call, not assumed: pandas (>= 3) copies on write, and the cache holds a
    lazy copy of the used columns, so any write to ``frame`` (``.loc``, ``.iat``, a replaced column) makes
    pandas copy ``frame``'s values to a new address, which the fingerprint (row count, columns, addresses)
    sees; the index is then rebuilt. A column that is not plain float64 numpy has no stable address: its
    frame is rebuilt every call (correct, slow). Up to 8 frames are cached, held by weak reference.
    """
    w = similarity.check_retrieval_weights(weights)
    tol = float(tie_tolerance)
    cols = _used_columns(frame)
    fp = _fingerprint(frame, cols)
    hit = _CACHE.get(id(frame))
    if (hit is not None and hit[0]() is frame and hit[1] == fp and None not in fp[2]
            and hit[3].weights == w and hit[3].tie_tolerance == tol):
        return hit[3]
    snap = frame[cols]  # holds references: a later write to frame copies its values (copy on write)
    ri = RetrievalIndex(frame, weights=w, tie_tolerance=tol)
    key = id(frame)
    _CACHE.pop(key, None)
    while len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (weakref.ref(frame, lambda _r, key=key: _evict(key, _r)), _fingerprint(frame, cols), snap, ri)
    return ri


def _evict(key: int, ref: weakref.ref[pd.DataFrame]) -> None:
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is ref:
        del _CACHE[key]
