"""Benchmark of pipeline.retarget.balance on straight walks: tracking errors, margins, time per plan.

Run: .venv/bin/python bench/bench_balance.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from pipeline.retarget import balance as B  # noqa: E402
from pipeline.robot.model import load_robot  # noqa: E402


def main() -> None:
    from test_balance import _straight_walk

    cases = [
        ("gorobot2", dict(step_m=0.20, width_m=0.125, single_s=0.8, double_s=0.2), 0.44),
        ("gorobot2", dict(step_m=0.20, width_m=0.125, single_s=5.0, double_s=2.2), 0.44),  # the paper's 7.2 s
        ("minibot", dict(step_m=0.12, width_m=0.09, single_s=0.6, double_s=0.2), 0.42),
    ]
    for name, walk, pelvis_z in cases:
        m = load_robot(name)
        for dt in (0.005, 0.001):
            t, sl, sr, sup = _straight_walk(dt=dt, n_steps=6, **walk)
            ref = B.zmp_reference(t, sl[:, :2], sr[:, :2], sup)
            t0 = time.perf_counter()
            pre = B.preview_control(t, ref, 0.44)
            t_pre = time.perf_counter() - t0
            t0 = time.perf_counter()
            plan = B.plan_balance(m, t, {"l": sl, "r": sr}, sup, pelvis_z)
            t_plan = time.perf_counter() - t0
            e_cart = np.abs(pre.zmp - ref).max(axis=1)
            e_mb = np.abs(plan.zmp_multibody - plan.zmp_ref).max(axis=1)
            print(f"{name} {walk['single_s']}+{walk['double_s']} s/step, dt {dt * 1000:.0f} ms, {t[-1]:.1f} s: "
                  f"preview ZMP err max {e_cart.max() * 1000:.2f} mm; plan: multi-body ZMP err max "
                  f"{e_mb.max() * 1000:.2f} / p99 {np.percentile(e_mb, 99) * 1000:.2f} mm, min margin cart "
                  f"{plan.margin.min() * 1000:.1f} mm, multi-body {plan.margin_multibody.min() * 1000:.1f} mm, "
                  f"CoM residual {plan.residual_m:.1e} m; preview {t_pre:.2f} s, plan {t_plan:.2f} s")


if __name__ == "__main__":
    main()
