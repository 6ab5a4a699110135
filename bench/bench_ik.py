"""Leg IK: the analytic ``pipeline.robot.kinematics.legs_ik`` against a numerical IK (scipy
``least_squares`` on the forward kinematics ``sole_poses``) on the same sole targets, and their agreement.

    .venv/bin/python bench/bench_ik.py [--robot gorobot2] [--targets 100] [--batch 100000]

Targets are the FK of random walking-range poses inside the joint limits (knees bent 0.1-1.8 rad). The
analytic solver is timed one target per call (like the numerical one) and batched; the numerical solver
starts from a bent-knee standing pose, bounded by the joint limits. Figures: solves/s (one solve = both
legs of one pose), ratio analytic/numerical, largest joint difference and sole position error. Prints a
table and writes bench/out/ik.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def random_poses(model, n: int, seed: int = 0) -> np.ndarray:  # type: ignore[no-untyped-def]
    """(n, 12) joint angles inside the limits (the middle 60 % of each range; knees 0.1-1.8 rad)."""
    from pipeline.robot.model import ROLES

    rng = np.random.default_rng(seed)
    mid, half = (model.lower + model.upper) / 2, (model.upper - model.lower) / 2
    q = rng.uniform(mid - 0.6 * half, mid + 0.6 * half, size=(n, 12))
    for side in "lr":
        q[:, ROLES.index(f"knee_pitch_{side}")] = rng.uniform(0.1, 1.8, size=n)
    return q


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="gorobot2")
    ap.add_argument("--targets", type=int, default=100, help="targets solved numerically (and one by one)")
    ap.add_argument("--batch", type=int, default=100_000, help="targets of the batched analytic call")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "ik.json")
    args = ap.parse_args()

    from scipy.optimize import least_squares

    from pipeline.robot import kinematics as K
    from pipeline.robot.model import ROLES, load_robot

    m = load_robot(args.robot)
    q_true = random_poses(m, args.targets, seed=0)
    soles = K.sole_poses(m, q_true)
    pl, pr, rl, rr = soles["l"].pos, soles["r"].pos, soles["l"].rot, soles["r"].rot

    # analytic, one target per call
    t0 = time.process_time()
    q_an = np.stack([K.legs_ik(m, pl[i], pr[i], rl[i], rr[i]) for i in range(args.targets)])
    an_single_s = (time.process_time() - t0) / args.targets
    # analytic, batched
    qb = random_poses(m, args.batch, seed=1)
    sb = K.sole_poses(m, qb)
    t0 = time.process_time()
    K.legs_ik(m, sb["l"].pos, sb["r"].pos, sb["l"].rot, sb["r"].rot)
    an_batch_s = (time.process_time() - t0) / args.batch

    # numerical: least squares on FK (sole positions [m] and rotation entries), bounded by the limits
    q0 = np.zeros(12)
    for side in "lr":
        q0[ROLES.index(f"hip_pitch_{side}")] = -0.3
        q0[ROLES.index(f"knee_pitch_{side}")] = 0.6
        q0[ROLES.index(f"ankle_pitch_{side}")] = -0.3
    lo, hi = m.lower, m.upper

    def residual(q: np.ndarray, i: int) -> np.ndarray:
        s = K.sole_poses(m, q)
        return np.concatenate([s["l"].pos - pl[i], s["r"].pos - pr[i], 0.1 * (s["l"].rot - rl[i]).ravel(),
                               0.1 * (s["r"].rot - rr[i]).ravel()])

    q_num = np.empty_like(q_true)
    nfev = []
    t0 = time.process_time()
    for i in range(args.targets):
        sol = least_squares(residual, np.clip(q0, lo, hi), bounds=(lo, hi), args=(i,), xtol=1e-12, ftol=1e-12,
                            gtol=1e-12)
        q_num[i] = sol.x
        nfev.append(sol.nfev)
    num_s = (time.process_time() - t0) / args.targets

    def sole_err(q: np.ndarray) -> np.ndarray:
        s = K.sole_poses(m, q)
        return np.maximum(np.linalg.norm(s["l"].pos - pl, axis=1), np.linalg.norm(s["r"].pos - pr, axis=1))

    diff = np.abs(q_num - q_an).max(axis=1)
    agree = diff < 1e-4
    res = {
        "robot": args.robot, "targets": args.targets, "batch": args.batch,
        "analytic_single_solves_per_s": 1.0 / an_single_s, "analytic_batched_solves_per_s": 1.0 / an_batch_s,
        "numerical_solves_per_s": 1.0 / num_s, "numerical_median_fev": float(np.median(nfev)),
        "ratio_single": num_s / an_single_s, "ratio_batched": num_s / an_batch_s,
        "analytic_max_joint_error_rad": float(np.abs(q_an - q_true).max()),
        "analytic_max_sole_error_m": float(sole_err(q_an).max()),
        "numerical_max_sole_error_m": float(sole_err(q_num).max()),
        "numerical_median_sole_error_m": float(np.median(sole_err(q_num))),
        "agreement_share_within_1e-4_rad": float(agree.mean()),
        "max_joint_difference_rad_where_agree": float(diff[agree].max()) if agree.any() else None,
        "timer": "process CPU time (the machine is shared)",
    }
    print(f"leg IK, {args.robot}, solve = both legs of one pose (CPU time)")
    print(f"  analytic one per call : {res['analytic_single_solves_per_s']:>12,.0f} solves/s")
    print(f"  analytic batched      : {res['analytic_batched_solves_per_s']:>12,.0f} solves/s (N = {args.batch})")
    print(f"  numerical (scipy LS)  : {res['numerical_solves_per_s']:>12,.1f} solves/s "
          f"(median {res['numerical_median_fev']:.0f} FK evaluations)")
    print(f"  ratio analytic/numerical: {res['ratio_single']:,.0f}x one per call, {res['ratio_batched']:,.0f}x batched")
    print(f"  agreement: {agree.mean():.0%} of {args.targets} targets within 1e-4 rad; sole error analytic "
          f"{res['analytic_max_sole_error_m']:.1e} m, numerical max {res['numerical_max_sole_error_m']:.1e} m "
          f"(median {res['numerical_median_sole_error_m']:.1e} m); analytic vs true q {res['analytic_max_joint_error_rad']:.1e} rad")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
