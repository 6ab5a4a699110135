"""Benchmark of pipeline.robot: IK solves/s, FK poses/s, CoM/s, IK(FK) and FK-vs-PyBullet error.

Run: .venv/bin/python bench/bench_robot.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from pipeline.robot import kinematics as K  # noqa: E402
from pipeline.robot.model import ROLES, load_robot  # noqa: E402


def _rate(fn, n: int, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def main() -> None:
    from test_robot_kinematics import _pybullet_frames, _random_q

    for name in ("gorobot2", "minibot"):
        m = load_robot(name)
        n = 100_000
        q = _random_q(m, n, seed=0)
        soles = K.sole_poses(m, q)
        ik_rate = _rate(lambda: K.legs_ik(m, soles["l"].pos, soles["r"].pos, soles["l"].rot, soles["r"].rot), n)
        fk_rate = _rate(lambda: K.sole_poses(m, q), n)
        com_rate = _rate(lambda: K.centre_of_mass(m, q), n)
        q_ik = K.legs_ik(m, soles["l"].pos, soles["r"].pos, soles["l"].rot, soles["r"].rot)
        worst_pos, worst_rot = 0.0, 0.0
        for qq in _random_q(m, 20, seed=1):
            pb = _pybullet_frames(m, qq, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
            fr = K.link_transforms(m, qq)
            for lk in m.links:
                t = fr[m.link_index(lk.name)]
                worst_pos = max(worst_pos, float(np.abs(t[:3, :3] @ lk.com_m + t[:3, 3] - pb[lk.name][0]).max()))
                worst_rot = max(worst_rot, float(np.abs(t[:3, :3] - pb[lk.name][1]).max()))
        print(f"{name}: IK {ik_rate / 1e6:.2f} M leg-pair solves/s (= {2 * ik_rate / 1e6:.2f} M leg solves/s), "
              f"FK soles {fk_rate / 1e6:.2f} M poses/s, CoM {com_rate / 1e6:.2f} M/s (N = {n}, 1 thread)")
        print(f"{name}: max |IK(FK(q)) - q| = {np.abs(q_ik - q).max():.2e} rad over {n} random q; "
              f"FK vs PyBullet (20 random q, every link): {worst_pos:.2e} m, {worst_rot:.2e} (rotation entries)")
        assert len(ROLES) == 12


if __name__ == "__main__":
    main()
