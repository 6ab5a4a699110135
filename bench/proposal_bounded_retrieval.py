"""Proposal (not used by the pipeline): an exact top-k S_ret ranking that touches only a speed window.

S_ret <= a1 + a2 + a3 * t3(V_j), so once k rows are scored, a row can enter the top k only if its speed
term t3 >= tau = (S_k - tie_tolerance - a1 - a2) / a3, i.e. V_j in [V'/(1 + c), V'/(1 - c)] with
c = 1/tau - 1: two searchsorted on a speed-sorted copy of the index. Start with the m rows nearest in
speed, widen to the bound's window until it holds. Exact (same top 1 as the full ranking); prints median
and p99 latency per size. Body-feature tie-break and the result frame are left out (see the report).

    .venv/bin/python bench/proposal_bounded_retrieval.py
"""
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from bench_retrieval import generated_index
from pipeline import library, similarity
w = library.LibraryConfig().weights
a1, a2, a3 = w
def s_of(L, T, V, l, t, v):
    return a1/(1+np.abs(L-l)/L) + a2/(1+np.abs(T-t)/T) + a3/(1+np.abs(V-v)/V)
for n in (1000, 100000, 1000000):
    df = generated_index(n)
    order = np.argsort(df.speed_mps.to_numpy(), kind="stable")
    V = df.speed_mps.to_numpy()[order]; L = df.step_length_m.to_numpy()[order]; T = df.period_s.to_numpy()[order]
    def bb(l, t, v, k=10, tol=1e-3, m=256):
        i = int(np.searchsorted(V, v)); lo, hi = max(0, i - m // 2), min(n, i + m // 2)
        while True:
            s = s_of(L[lo:hi], T[lo:hi], V[lo:hi], l, t, v)
            kk = min(k, s.size)
            sk = np.partition(s, s.size - kk)[s.size - kk]
            tau = (sk - tol - a1 - a2) / a3
            if tau <= 0:
                lo2, hi2 = 0, n
            else:
                c = 1 / tau - 1
                lo2 = int(np.searchsorted(V, v / (1 + c)))
                hi2 = n if c >= 1 else int(np.searchsorted(V, v / (1 - c), side="right"))
            if lo2 >= lo and hi2 <= hi:
                cand = np.flatnonzero(s >= sk - tol)
                return order[lo + cand[np.argsort(-s[cand], kind="stable")][:k]]
            lo, hi = min(lo, lo2), max(hi, hi2)
    rng = np.random.default_rng(3); ts = []; ok = 0
    full_s = None
    for i in range(300):
        l = rng.uniform(0.08, 0.25); t = rng.uniform(0.8, 7.0)
        a = time.perf_counter(); o = bb(l, t, l / t); ts.append(time.perf_counter() - a)
        if i < 30:
            sref = similarity.s_ret(df.step_length_m.to_numpy(), df.period_s.to_numpy(), df.speed_mps.to_numpy(), target_step_length_m=l, target_period_s=t, target_speed_mps=l/t, weights=w)
            ok += int(np.isclose(sref[o[0]], sref.max()))
    print(n, "bb median us", round(np.median(ts) * 1e6, 1), "p99", round(np.percentile(ts, 99) * 1e6, 1), "top1 exact", ok, "/30")
