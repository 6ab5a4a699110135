"""Retarget on kinematics with long marker gaps (NaN stretches clean could not fill)."""

from __future__ import annotations

import numpy as np

from pipeline.retarget.compose import human_swings


def _walk(n: int = 400, rate: float = 100.0) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    t = np.arange(n) / rate
    contacts = {"l": np.ones(n, bool), "r": np.ones(n, bool)}
    soles = {"l": np.zeros((n, 3)), "r": np.zeros((n, 3))}
    soles["l"][:, 1], soles["r"][:, 1] = 0.1, -0.1
    # left swings at 0.5-1.0 s and 2.5-3.0 s, right at 1.5-2.0 s; each moves forward 0.3 m, lifts 0.05 m
    x = {"l": 0.0, "r": 0.0}
    for side, a, b in (("l", 50, 100), ("r", 150, 200), ("l", 250, 300)):
        contacts[side][a:b] = False
        u = np.linspace(0, 1, b - a + 2)
        soles[side][a - 1:b + 1, 0] = x[side] + 0.3 * u
        soles[side][a - 1:b + 1, 2] = 0.05 * np.sin(np.pi * u)
        soles[side][b + 1:, 0] = x[side] + 0.3
        x[side] += 0.3
    return t, soles, contacts


def test_all_swings_found_without_gaps() -> None:
    """Every complete swing of a gap-free walk is found, in time order."""
    t, soles, contacts = _walk()
    sw = human_swings(t, soles, contacts)
    assert [s.side for s in sw] == ["l", "r", "l"]
    assert all(np.all(np.isfinite(s.other_end)) for s in sw)


def test_swing_whose_stance_sole_is_unseen_is_skipped() -> None:
    """A swing whose other (stance) sole is NaN at its landing is not used (it would poison the origin)."""
    t, soles, contacts = _walk()
    soles["r"][95:110] = np.nan  # right sole unseen around the first left landing (sample 100)
    sw = human_swings(t, soles, contacts)
    assert [(s.side, round(s.lift_s, 2)) for s in sw] == [("r", 1.49), ("l", 2.49)]
    assert all(np.all(np.isfinite(s.other_end)) for s in sw)
