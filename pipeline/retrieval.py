"""Fast exact S_ret retrieval over a library index (PAPER.md 5.2): build once, query per gait cycle.

:class:`RetrievalIndex` holds the index columns the ranking needs as contiguous float64 arrays, and two
copies of the usable rows, each cut into chunks of consecutive speed (the second shifted by half a chunk),
each chunk sorted by step length. :meth:`RetrievalIndex.query` returns the same top-k ranking as
``similarity.s_ret`` + ``similarity.body_distance`` + ``similarity.rank_with_ties`` over the whole table
(the ranking of ``pipeline.library.query`` before issue 8) -- the same rows in the same order with the same
values, not an approximation -- while scoring only rows that a bound cannot exclude.

Why it is exact. Each S_ret term ``t = 1 / (1 + |x_j - x'| / x_j)`` is at most 1, and for a stored
value x and the target x' it is at least tau exactly when ``tau x' <= x <= tau x' / (2 tau - 1)`` (no
upper limit when tau <= 1/2). The k-th best S_ret ``S_k`` of any k or more rows is a lower bound of the
whole table's k-th best, and a row can be among the first k positions (its tie group included) only if
``S_ret_j >= thr = S_k - tie_tolerance``. So a needed row has a speed term ``t3 >= (thr - a1 - a2) / a3``
(a window of chunks, by two bisections of the chunks' speed ranges) and a step-length term
``t1 >= (thr - a2 - a3) / a1`` (a window of step lengths inside each chunk: a step-length key bound).

A query first scores a guess: one contiguous run of a copy -- the rows of the chunk holding the target's
speed (in the copy where that speed lies in the chunk's middle half) whose step length is nearest the
target's. Their k-th best gives ``thr``; if the window of ``thr`` lies inside the run (its speeds in that one
chunk, and the rows just outside the run beyond its step-length bound: a chunk is sorted by step length),
the run holds every row of the window, hence every needed row, and its k-th best is the table's. Otherwise
the rows of the window are gathered from the first copy and scored. Either way only a superset of the
needed rows is ranked, with the paper's tie-break (groups of scores within ``tie_tolerance`` of the group's
best, ordered by body-feature distance, then by row position). The bounds carry a margin of 1e-9 in S_ret,
far above float64 rounding (~1e-16), so rounding can only add rows, never drop one; the scores are computed
with the operations of ``similarity.s_ret`` in its order, so they are equal to its values.

The result holds row positions (``iloc`` positions of the frame the index was built from), sample ids,
S_ret and body distances; building a DataFrame of it (``pipeline.library.query``) is left to the caller:
it costs more than the query.
"""

from __future__ import annotations

import bisect
import math
import operator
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
# below this many usable rows scoring every row is as fast as bounding
_FULL_BELOW_ROWS = 2048
# a chunk holds 4 quarters of this many rows times sqrt(usable rows) (at 1e5 rows: 3796 rows, 27 chunks):
# wide enough in speed that a query's speed window usually fits in the middle half of one chunk
_QUARTER_FACTOR = 3.0
# the guess: this many rows (at least k) either side of the target's step length in its chunk
_GUESS_ROWS = 220
# S_ret margin of the bounds: rounding (~1e-16) can only widen the windows, never narrow them
_MARGIN = 1e-9
# keys of rows in chunk c lie in [c, c + 0.5]; query bounds are clipped to [c - 0.25, c + 0.75]
_KEY_LO, _KEY_HI = -0.25, 0.75
# step-length key bounds are widened by this (key rounding is ~1e-17; the S_ret margin widens them ~1e-9)
_KEY_PAD = 1e-12
# ranked in plain Python up to this many rows (numpy's per-call cost dominates below)
_PYTHON_RANK_ROWS = 64
# up to this many rows the whole table is scored in plain Python (a few hundred float operations cost less
# than numpy's per-call overhead)
_PY_FULL_ROWS = 48
# runs of up to this many rows are scored as one flat block (longer ones by broadcasting)
_TILE_ROWS = 4096
_INF = math.inf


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


class _Layout:
    """A copy of the usable rows cut into chunks of consecutive speed, each chunk sorted by step length.

    Chunk c holds the rows at speed-order positions ``bounds[c]..bounds[c+1]-1`` (ties in speed keep row
    order), stored at copy positions ``starts[c]..ends[c]-1`` by step length (m usable rows, nc chunks).

    Attributes:
        perm: (m,) int64 row positions in the index frame, in copy order.
        xr: (m, 3) (l, T, V) of those rows [SI], row-major: a run of rows is one contiguous block.
        frac: (m,) ``(l - l_min) * l_scale`` in [0, 0.5]: non-decreasing inside a chunk (rounding is monotone).
        key: (m,) chunk number + frac: non-decreasing over the whole copy (for searchsorted); key_mv: a
            memoryview of it (for bisect).
        chunk_ids: (nc,) 0.0, 1.0, ... (key bounds of all the chunks at once).
        starts, ends: lists, chunk c at ``starts[c]..ends[c]-1``.
        vmin, vmax: lists, the chunk's smallest and largest speed (non-decreasing over the chunks).
    """

    def __init__(self, x: NDArray[np.float64], by_v: NDArray[np.int64], bounds: NDArray[np.int64],
                 lmin: float, lscale: float) -> None:
        sizes = np.diff(bounds)
        cid = np.repeat(np.arange(sizes.size), sizes)
        perm = by_v[np.lexsort((x[0, by_v], cid))]
        self.perm = perm.astype(np.int64)
        self.xr = np.ascontiguousarray(x[:, perm].T)
        self.frac = (self.xr[:, 0] - lmin) * lscale
        self.key = cid.astype(np.float64) + self.frac
        self.key_mv = memoryview(self.key)  # bisect on it: a scalar search without numpy's per-call cost
        self.chunk_ids = np.arange(sizes.size, dtype=np.float64)
        self.starts: list[int] = bounds[:-1].tolist()
        self.ends: list[int] = bounds[1:].tolist()
        v_by = x[2, by_v]
        self.vmin: list[float] = v_by[bounds[:-1]].tolist()
        self.vmax: list[float] = v_by[bounds[1:] - 1].tolist()


class RetrievalIndex:
    """An index table prepared for repeated S_ret queries (built once, O(N log N); a query O(rows scored)).

    Args:
        frame: the library index (``pipeline.library.read_index``), N rows with ``step_length_m``,
            ``period_s``, ``speed_mps`` [SI] and, for the tie-break, the body features of
            ``similarity.BODY_FEATURES`` [m] (those present are used), optionally ``sample_id``.
        weights: (a1, a2, a3) of S_ret, validated by ``similarity.check_retrieval_weights``.
        tie_tolerance: S_ret values within this of a group's best are tied (PAPER.md 5.2), >= 0.

    The frame's values are copied: changing the frame afterwards does not change the index. Memory: about
    (3 + 2 x 6) float64 per usable row for the parameters and the two sorted copies, plus the body features.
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
        # runs of up to _TILE_ROWS rows are scored as one flat block: the weights and a gather pattern of the
        # target repeated per row
        self._w_tile = np.tile(np.array(self.weights, dtype=np.float64), _TILE_ROWS)
        self._t_pick = np.tile(np.arange(3), _TILE_ROWS)
        good = np.flatnonzero(usable)
        self._ng = ng = int(good.size)
        # a small table is ranked in plain Python: (l, T, V) per row, None for an unusable value
        self._py_rows = ([tuple(float(v) if ok[i, r] else None for i, v in enumerate(x[:, r])) for r in range(n)]
                         if n <= _PY_FULL_ROWS else None)
        if ng < _FULL_BELOW_ROWS:  # every query scores every row: no sorted copies
            return
        # key = chunk + 0.5 (l - l_min) / l_span, l_min and l_span over the usable rows
        self._lmin = float(x[0, good].min())
        span = float(x[0, good].max()) - self._lmin
        self._lscale = 0.5 / span if span > 0 else 0.0  # 0: every key is its chunk (no step-length bound)
        by_v = good[np.argsort(x[2, good], kind="stable")]
        # copy A: chunks of 4 quarters from speed-order position 0; copy B: shifted by 2 quarters. Every
        # quarter q is in the middle half of one of them: A's chunk q // 4 when q % 4 is 1 or 2, else B's
        # chunk (q + 2) // 4
        self._quarter = qr = max(16, round(_QUARTER_FACTOR * math.sqrt(ng)))
        chunk = 4 * qr
        self._a = _Layout(x, by_v, np.r_[np.arange(0, ng, chunk), ng], self._lmin, self._lscale)
        self._b = _Layout(x, by_v, np.r_[0, np.arange(2 * qr, ng, chunk), ng], self._lmin, self._lscale)
        self._qv: list[float] = x[2, by_v[::qr]].tolist()  # speed at the start of each quarter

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
            d = np.where(ok, d, 0.0)
        d *= self._w
        # (a1 t1 + a2 t2) + a3 t3: a reduction over the 3 rows of a C-ordered (3, m) array adds them row by
        # row, in order, as s_ret does (not pairwise: that is only along a contiguous axis)
        return np.add.reduce(d, axis=0)

    def _score_rows(self, xr: NDArray[np.float64], tp: NDArray[np.float64]) -> NDArray[np.float64]:
        """S_ret of the rows of ``xr`` (m, 3), all usable, to the target ``tp`` (3,): :meth:`_score_x`'s
        operations on one flat contiguous block (numpy's fast path; no broadcasting over rows of 3)."""
        m = xr.shape[0]
        if m > _TILE_ROWS:
            d = xr - tp
            w: NDArray[np.float64] = self._w[:, 0]
        else:
            xr = xr.reshape(-1)
            d = xr - tp.take(self._t_pick[:3 * m])
            w = self._w_tile[:3 * m]
        np.abs(d, out=d)
        np.divide(d, xr, out=d)
        d += 1.0
        np.divide(1.0, d, out=d)
        d *= w
        d = d.reshape(-1)
        s = d[0::3] + d[1::3]  # (a1 t1 + a2 t2) + a3 t3, s_ret's order
        s += d[2::3]
        return s

    def scores(self, target: TargetLike) -> NDArray[np.float64]:
        """(N,) S_ret of every row to ``target`` (equal to ``similarity.s_ret`` over the frame)."""
        return self._score_x(self._x, _target_col(target), self._ok)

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
        tp = (float(target.step_length_m), float(target.period_s), float(target.speed_mps))
        if not (0.0 < tp[0] < _INF and 0.0 < tp[1] < _INF and 0.0 < tp[2] < _INF):
            tp = _target_params(target)  # raises, naming the parameter
        body = self._body_target(target) if target.body else []
        kk = self.n if k is None else min(int(k), self.n)
        if kk <= 0:
            e = np.zeros(0)
            return Ranking(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=object), e, e)
        if self._py_rows is not None:
            return self._rank_py(list(range(self.n)), self._score_py(tp), kk, body)
        rows, s, kth = self._candidates(tp, kk)
        return self._rank(rows, s, kk, body, kth)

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

    def _candidates(self, tp: tuple[float, float, float], k: int
                    ) -> tuple[NDArray[np.int64], NDArray[np.float64], float | None]:
        """Row positions, their S_ret and (when known) the table's k-th best S_ret.

        The rows are a superset of those that can reach the first k positions. The k-th best is returned when
        it was computed over a set that provably holds the table's top k (else None: :meth:`_rank` finds it).
        """
        ng = self._ng
        if ng < _FULL_BELOW_ROWS or 4 * k >= ng:
            return (*self._all(tp), None)
        tv = np.array(tp)
        lay, lo, hi = self._guess_run(tp, k)
        rows, s = lay.perm[lo:hi], self._score_rows(lay.xr[lo:hi], tv)
        part = s.copy()
        part.partition(s.size - k)
        kth = part.item(s.size - k)
        thr = kth - self.tie_tolerance - _MARGIN  # valid: k real rows reach kth
        win = self._window(lay, tp, thr)
        if win is not None and self._covers(lay, win, lo, hi):
            # every row with S_ret >= thr is in the run, the table's top k among them: kth is the table's
            return self._with_odd(rows, s, kth, thr, tv)
        if lay is not self._a:
            win = self._window(self._a, tp, thr)
        got = self._window_rows(self._a, win) if win is not None else None
        if got is None:
            return (*self._all(tp), None)
        rows, xr = got
        return self._with_odd(rows, self._score_rows(xr, tv), None, thr, tv)

    def _guess_run(self, tp: tuple[float, float, float], k: int) -> tuple[_Layout, int, int]:
        """The guess (copy, first, end): the ``g = max(_GUESS_ROWS, k)`` rows either side of the target's
        step length in the chunk holding its speed, in the copy where that speed is in the chunk's middle
        half (clipped to the chunk; at least k rows)."""
        qv = self._qv
        q = bisect.bisect_right(qv, tp[2]) - 1
        q = 0 if q < 0 else q
        if 1 <= q % 4 <= 2:
            lay, c = self._a, q // 4
        else:
            lay, c = self._b, (q + 2) // 4
        s_c, e_c = lay.starts[c], lay.ends[c]
        # the first row of chunk c at or after the target's step length (keys of chunk c: c + frac)
        p = bisect.bisect_left(lay.key_mv, c + (tp[0] - self._lmin) * self._lscale, s_c, e_c)
        g = _GUESS_ROWS if k <= _GUESS_ROWS else k
        lo, hi = max(p - g, s_c), min(p + g, e_c)
        if hi - lo < k:  # a short chunk: 2 g rows around p, across chunks (4 k < ng, so 2 g <= ng)
            lo = max(0, min(p - g, self._ng - 2 * g))
            hi = min(self._ng, lo + 2 * g)
        return lay, lo, hi

    def _window(self, lay: _Layout, tp: tuple[float, float, float], thr: float
                ) -> tuple[int, int, float, float] | None:
        """The chunks c0..c1-1 of ``lay`` and step-length key bounds [k_lo, k_hi] holding every row with
        S_ret >= thr (None: every chunk is in the speed window; score every row)."""
        a1, a2, a3 = self.weights
        l, v = tp[0], tp[2]
        # chunks whose speeds can give t3 >= tau3 (t1, t2 <= 1)
        tau3 = (thr - a1 - a2) / a3
        if tau3 <= 0.0:
            return None
        c0 = bisect.bisect_left(lay.vmax, tau3 * v)
        c1 = bisect.bisect_right(lay.vmin, tau3 * v / (2.0 * tau3 - 1.0)) if tau3 > 0.5 else len(lay.vmin)
        # in every such chunk, the step lengths that can give t1 >= tau1 (t2, t3 <= 1): key bounds
        tau1 = (thr - a2 - a3) / a1 if a1 > 0.0 else 0.0
        if tau1 <= 0.0:
            return c0, c1, _KEY_LO, _KEY_HI
        k_lo = (tau1 * l - self._lmin) * self._lscale - _KEY_PAD
        k_hi = (tau1 * l / (2.0 * tau1 - 1.0) - self._lmin) * self._lscale + _KEY_PAD if tau1 > 0.5 else _KEY_HI
        # clipped to [-0.25, 0.75]: the keys of chunk c stay apart from those of c - 1 and c + 1
        return c0, c1, min(max(k_lo, _KEY_LO), _KEY_HI), min(max(k_hi, _KEY_LO), _KEY_HI)

    def _covers(self, lay: _Layout, win: tuple[int, int, float, float], lo: int, hi: int) -> bool:
        """Whether the run ``lo..hi-1`` of ``lay`` holds every row of the window ``win``.

        The window's rows are those of chunks c0..c1-1 whose frac lies in [k_lo, k_hi]. For each such chunk
        the run must hold part of it, and the chunk's rows outside the run must lie outside [k_lo, k_hi]: frac
        is non-decreasing inside a chunk, so it is enough that the row just before the run has frac < k_lo
        and the row just after it frac > k_hi (or that the run reaches the chunk's first / last row).
        """
        c0, c1, k_lo, k_hi = win
        frac = lay.frac
        for c in range(c0, c1):
            s_c, e_c = lay.starts[c], lay.ends[c]
            a, b = max(lo, s_c), min(hi, e_c)
            if a >= b or (a > s_c and not frac.item(a - 1) < k_lo) or (b < e_c and not frac.item(b) > k_hi):
                return False
        return True

    def _window_rows(self, lay: _Layout, win: tuple[int, int, float, float]
                     ) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
        """Row positions and (m, 3) parameters of the rows of the window ``win`` in ``lay`` (None: they are
        a quarter of the table or more; scoring every row is as cheap)."""
        c0, c1, k_lo, k_hi = win
        # keys of chunk c are c + frac: [c + k_lo, c + k_hi] per chunk, one searchsorted for all of them
        bounds = lay.key.searchsorted(lay.chunk_ids[c0:c1, None] + (k_lo, k_hi)).tolist()
        if not bounds or 4 * sum(b - a for a, b in bounds) >= self._ng:
            return None
        if len(bounds) == 1:
            a, b = bounds[0]
            return lay.perm[a:b], lay.xr[a:b]
        return (np.concatenate([lay.perm[a:b] for a, b in bounds]),
                np.concatenate([lay.xr[a:b] for a, b in bounds]))

    def _with_odd(self, rows: NDArray[np.int64], s: NDArray[np.float64], kth: float | None, thr: float,
                  tv: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64], float | None]:
        """Add the rows with an unusable value when they can reach ``thr`` (their S_ret is at most the sum of
        their usable terms' weights); they can raise the k-th best, which is then left to :meth:`_rank`."""
        if self._odd.size and self._odd_best >= thr:
            rows = np.concatenate([rows, self._odd])
            s = np.concatenate([s, self._score_x(self._x[:, self._odd], tv[:, None], self._ok[:, self._odd])])  # type: ignore[index]
            kth = None
        return rows, s, kth

    def _all(self, tp: tuple[float, float, float]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        return self._arange, self._score_x(self._x, np.array(tp)[:, None], self._ok)

    def _rank(self, rows: NDArray[np.int64], s: NDArray[np.float64], k: int,
              body: Sequence[tuple[str, float]], kth: float | None = None) -> Ranking:
        """``similarity.rank_with_ties`` restricted to ``rows`` (a superset of the rows it can return);
        ``kth``: the k-th best S_ret of ``rows`` when the caller knows it."""
        tol = self.tie_tolerance
        m = s.size
        if m > k:
            # every row of the groups that fill the first k positions scores >= the k-th best - tol
            if kth is None:
                part = s.copy()
                part.partition(m - k)
                kth = part.item(m - k)
            keep = (s >= kth - tol).nonzero()[0]
            rows, s = rows[keep], s[keep]
        if rows.size <= _PYTHON_RANK_ROWS:
            return self._rank_py(rows.tolist(), s.tolist(), k, body, rows_np=rows, s_np=s, filtered=True)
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

    def _rank_py(self, rows: list[int], s: list[float], k: int, body: Sequence[tuple[str, float]], *,
                 rows_np: NDArray[np.int64] | None = None, s_np: NDArray[np.float64] | None = None,
                 filtered: bool = False) -> Ranking:
        """:meth:`_rank` for a few rows in plain Python floats (IEEE doubles: the values numpy gives).

        ``rows_np``, ``s_np``: ``rows`` and ``s`` as arrays when the caller has them (the result is then
        taken from them, not converted back); ``filtered``: the rows are already those scoring >= the k-th
        best - tol.
        """
        tol = self.tie_tolerance
        n = len(s)
        if n > k and not filtered:
            # only rows scoring >= the k-th best - tol can be in the groups that fill the first k positions
            floor0 = sorted(s)[n - k] - tol
            keep = [i for i, x in enumerate(s) if x >= floor0]
            if len(keep) < n:
                rows, s, rows_np, s_np, n = [rows[i] for i in keep], [s[i] for i in keep], None, None, len(keep)
        dist = self._distance_list(body, rows, rows_np) if body else [0.0] * n
        # by (-S_ret, row): the full ranking's stable sort of -S_ret (rows are unique: dist is never compared)
        srt = sorted(zip(map(operator.neg, s), rows, dist, range(n)))
        neg = [x[0] for x in srt]
        out: list[tuple[float, int, float, int]] = []
        start = 0
        while start < k and start < n:
            # the group: the following rows with -S_ret <= -(anchor - tol) (rank_with_ties' searchsorted)
            end = bisect.bisect_right(neg, -(-neg[start] - tol), start + 1)
            if end - start == 1:
                out.append(srt[start])
            else:  # within a group by (distance, row)
                out.extend(sorted(srt[start:end], key=_DISTANCE_THEN_ROW))
            start = end
        out = out[:k]
        if rows_np is not None and s_np is not None:
            pick = np.array([x[3] for x in out], dtype=np.int64)
            p, sv = rows_np[pick], s_np[pick]
        else:
            p = np.array([x[1] for x in out], dtype=np.int64)
            sv = np.array([-x[0] for x in out], dtype=np.float64)  # -(-s) is s
        dv = np.array([x[2] for x in out], dtype=np.float64) if body else np.zeros(p.size)
        return Ranking(p, self.ids[p], sv, dv)

    def _distance_list(self, body: Sequence[tuple[str, float]], rows: list[int],
                       rows_np: NDArray[np.int64] | None = None) -> list[float]:
        """:meth:`_distance` of a few rows in Python floats: the same operations, the same values."""
        if not body:
            return [0.0] * len(rows)
        idx = np.array(rows, dtype=np.int64) if rows_np is None else rows_np
        acc: list[float] = []
        for i, (name, t) in enumerate(body):
            rel = [(f - t) / t for f in self.features[name][idx].tolist()]
            # r * r is np.square's; the first feature's squares start the sum (numpy's mean does not add 0)
            acc = [r * r for r in rel] if i == 0 else [a + r * r for a, r in zip(acc, rel, strict=True)]
        nf = len(body)
        if nf > 1:  # a / 1 is a
            acc = [a / nf for a in acc]
        # sqrt (nan stays nan); not finite -> inf
        return [d if d < _INF else _INF for d in map(math.sqrt, acc)]


# sort key inside a tie group of (-S_ret, row, distance, i): distance, then row (rank_with_ties' lexsort)
_DISTANCE_THEN_ROW = operator.itemgetter(2, 1)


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
