"""Streaming walking-parameter extraction: the follower sees the person's capture one frame at a time.

:class:`OnlineGait` is fed one frame per call (:meth:`OnlineGait.push`, the capture's own rate, e.g.
480 Hz) and only ever uses frames already pushed. It applies the definitions of the kinematics stage
(pipeline/human/gait.py, docs/contracts.md) causally:

- ground contact of a foot by the paper's rule (6), ``|z_f - z0_f| <= delta1`` for the heel *or* the toe
  marker (``GaitConfig.delta1_m``), ``z0_f`` the marker's median height during the standing start (the
  first ``GaitConfig.min_standing_s``; the lowest height seen so far when the person does not stand);
  contacts shorter than ``min_contact_s`` are ignored, and two contacts the foot did not travel more than
  ``delta2_m`` forward between are one stance (the text's rule);
- ``step_length_m``: the forward travel of the foot (mid heel-toe) between the stance before and the
  stance after a swing (medians over the stances);
- ``stride_time_s`` (the paper's period): lift-off to the same foot's next lift-off;
  ``speed_mps = step_length_m / stride_time_s``: known at that next lift-off;
- the person's position: the forward coordinate of the pelvis markers' centroid (a frame missing a marker
  uses the others with their offsets from the centroid at the last complete frame, so no jump).

Cost: a few dozen numpy scalar operations per frame (bench/bench_follower.py measures it against the
480 Hz budget of 2.08 ms).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pipeline.human.gait import GaitConfig

SIDES = ("l", "r")
LONG_WINDOW_S = 12.0   # s: pelvis positions kept for speed_over (longer than the slowest stride, 8.2 s)
FOOT_MARKERS = {s: (f"heel_{s}", f"toe_{s}") for s in SIDES}
PELVIS_MARKERS = ("asis_l", "asis_r", "psis_l", "psis_r", "sacrum")


@dataclass(frozen=True)
class PersonStep:
    """One completed gait cycle of one foot, as the follower measured it online (lengths [m], times [s])."""

    side: str
    lift_s: float          # lift-off starting the swing
    land_s: float          # landing ending it
    next_lift_s: float     # the same foot's next lift-off (ends the cycle)
    step_length_m: float
    stride_time_s: float
    speed_mps: float
    first: bool = False    # the trial's first swing: from standing (feet side by side) it covers half a stride


@dataclass
class _Foot:
    z0: list[float] = field(default_factory=lambda: [float("nan"), float("nan")])
    in_contact: bool = True
    candidate_since: float | None = None   # raw state differs from in_contact since this time
    stance_x: list[float] = field(default_factory=list)   # foot x during the current stance's first frames
    stance_start_s: float = 0.0
    last_stance_x: float = float("nan")    # median x of the previous stance
    lift_s: float | None = None            # lift-off of the swing in progress / last swing
    pending: tuple[float, float, float] | None = None  # (lift, land, length) waiting for the next lift-off
    lifts: list[float] = field(default_factory=list)


class OnlineGait:
    """Causal gait-event and walking-parameter extraction over a marker stream.

    Args:
        markers: the marker names of each pushed row, in order (e.g. the ingested tracks' markers).
        rate_hz: the capture rate [Hz].
        cfg: the kinematics stage's gait settings (``[kinematics.gait]``), so the definitions agree.
    """

    def __init__(self, markers: list[str], rate_hz: float, cfg: GaitConfig | None = None) -> None:
        self.cfg = cfg or GaitConfig()
        self.rate_hz = float(rate_hz)
        idx = {m: i for i, m in enumerate(markers)}
        missing = [m for s in SIDES for m in FOOT_MARKERS[s] if m not in idx]
        if len(missing) == 4:
            raise ValueError("no heel or toe markers in the stream: gait events need the shoe markers")
        self._foot_idx = {s: [idx.get(m, -1) for m in FOOT_MARKERS[s]] for s in SIDES}
        self._pelvis_idx = [idx[m] for m in PELVIS_MARKERS if m in idx]
        if not self._pelvis_idx:
            raise ValueError("no pelvis markers (asis/psis/sacrum) in the stream: the person's position needs them")
        self._feet = {s: _Foot() for s in SIDES}
        self._prev_stance_x: dict[str, float] = {}
        self._calib: list[NDArray[np.float64]] = []
        self._calibrated = False
        self._t0: float | None = None
        self.steps: list[PersonStep] = []
        self.events: list[tuple[float, str, str]] = []   # (time, side, "toe_off" | "heel_strike")
        self.position_m = float("nan")
        self._pos_hist: deque[tuple[float, float]] = deque()
        self._pos_long: deque[tuple[float, float]] = deque()   # the last LONG_WINDOW_S of (t, position)
        self._pelvis_off: list[float] | None = None
        self.speed_now_mps = float("nan")   # pelvis speed over the last second
        self.time_s = float("nan")
        self.n_frames = 0
        self._over: list[float] = [float("nan"), float("nan")]   # pelvis x - mean heel / toe x, standing start
        self._mx = {s: [float("nan"), float("nan")] for s in SIDES}  # last seen heel, toe x per foot
        self._first_lift_s: float | None = None   # the trial's first lift-off (either foot)

    # ---------------------------------------------------------------------------------------------
    def push(self, t: float, row: NDArray[np.float64]) -> list[PersonStep]:
        """Feed one frame: ``row`` (M, 3) marker positions [m] (NaN = not seen) at time ``t`` [s].

        Returns the gait cycles completed by this frame (usually none).
        """
        self.n_frames += 1
        self.time_s = t
        if self._t0 is None:
            self._t0 = t
        xs = [float(row[i, 0]) for i in self._pelvis_idx]
        seen = [v == v for v in xs]  # v == v: not NaN
        if all(seen):
            self.position_m = sum(xs) / len(xs)
            # each marker's offset from the centroid, so a frame missing one does not shift the position
            self._pelvis_off = [v - self.position_m for v in xs]
        elif any(seen):
            off = self._pelvis_off or [0.0] * len(xs)  # never all seen (a marker absent): plain mean
            est = [v - o for v, o, ok in zip(xs, off, seen, strict=True) if ok]
            self.position_m = sum(est) / len(est)
        if any(seen) and self.position_m == self.position_m:
            long = self._pos_long
            long.append((t, self.position_m))
            while t - long[0][0] > LONG_WINDOW_S:
                long.popleft()
            hist = self._pos_hist
            hist.append((t, self.position_m))
            while t - hist[0][0] > 1.0:
                hist.popleft()
            t_old, x_old = hist[0]
            if t - t_old > 0.5:
                self.speed_now_mps = (self.position_m - x_old) / (t - t_old)
        if not self._calibrated:
            self._calib.append(np.array([row[i, 2] if i >= 0 else np.nan for s in SIDES for i in self._foot_idx[s]]))
            if t - self._t0 >= self.cfg.min_standing_s:
                z = np.vstack(self._calib)
                with np.errstate(all="ignore"):
                    z0 = np.nanmedian(z, axis=0) if np.isfinite(z).any() else np.full(4, np.nan)
                self._feet["l"].z0, self._feet["r"].z0 = z0[:2].tolist(), z0[2:].tolist()
                for k in (0, 1):  # heels, toes
                    xs2 = [float(row[self._foot_idx[s][k], 0]) for s in SIDES if self._foot_idx[s][k] >= 0]
                    if len(xs2) == 2 and all(v == v for v in xs2) and np.isfinite(self.position_m):
                        self._over[k] = self.position_m - 0.5 * (xs2[0] + xs2[1])
                self._calibrated = True
                self._calib = []
            return []
        done: list[PersonStep] = []
        for s in SIDES:
            st = self._foot_update(s, t, row)
            if st is not None:
                done.append(st)
        return done

    def _foot_update(self, side: str, t: float, row: NDArray[np.float64]) -> PersonStep | None:
        f = self._feet[side]
        cfg = self.cfg
        raw_contact = False
        seen = False
        xsum, nx = 0.0, 0
        for k, i in enumerate(self._foot_idx[side]):
            if i < 0:
                continue
            z = float(row[i, 2])
            if z != z:  # NaN: not seen
                continue
            seen = True
            x = float(row[i, 0])
            self._mx[side][k] = x
            xsum, nx = xsum + x, nx + 1
            z0 = f.z0[k]
            # ground height never seen standing: the lowest height so far (the low-percentile fallback, causal)
            if not z0 == z0 or z < z0:
                f.z0[k] = z0 = z
            if abs(z - z0) <= cfg.delta1_m:
                raw_contact = True
        if not seen:
            return None  # not seen: hold the state (the stream never looks ahead to fill the gap)
        x = xsum / nx
        if f.in_contact:
            f.stance_x.append(x)
        if raw_contact == f.in_contact:
            f.candidate_since = None
            return None
        if f.candidate_since is None:
            f.candidate_since = t
        # a change of state counts once it has lasted min_contact_s (landing) or one frame (lift-off)
        need = cfg.min_contact_s if raw_contact else 0.0
        if t - f.candidate_since < need:
            return None
        t_ev = f.candidate_since
        f.candidate_since = None
        if not raw_contact:  # lift-off
            f.in_contact = False
            if f.stance_x:
                f.last_stance_x = float(np.median(f.stance_x))
            f.lift_s = t_ev
            return self._lift_off(side, t_ev)
        # landing: a new stance only if the foot travelled more than delta2 since the last one
        f.in_contact = True
        f.stance_x = [x]
        if np.isfinite(f.last_stance_x) and not abs(x - f.last_stance_x) > cfg.delta2_m:
            # a dip of the marker, not a step: the swing is undone
            if f.lifts and f.lift_s is not None and f.lifts[-1] == f.lift_s:
                f.lifts.pop()
                self.events = [e for e in self.events if not (e[1] == side and e[0] == f.lift_s)]
            f.lift_s = None
            return None
        self.events.append((t_ev, side, "heel_strike"))
        f.stance_start_s = t_ev
        if f.lift_s is not None:
            f.pending = (f.lift_s, t_ev, float("nan"))
        return None

    def _lift_off(self, side: str, t_ev: float) -> PersonStep | None:
        f = self._feet[side]
        self.events.append((t_ev, side, "toe_off"))
        f.lifts.append(t_ev)
        if self._first_lift_s is None:
            self._first_lift_s = t_ev
        out = None
        if f.pending is not None:
            lift, land, _ = f.pending
            # step length: this stance (just ended) against the stance before the swing
            length = f.last_stance_x - self._prev_stance_x.get(side, float("nan"))
            stride = t_ev - lift
            if np.isfinite(length) and stride > 0:
                out = PersonStep(side, lift, land, t_ev, float(length), float(stride), float(length / stride),
                                 first=lift == self._first_lift_s)
                self.steps.append(out)
            f.pending = None
        self._prev_stance_x[side] = f.last_stance_x
        return out

    @property
    def last_step(self) -> PersonStep | None:
        """The latest completed gait cycle (None before the first)."""
        return self.steps[-1] if self.steps else None

    def speed_over(self, window_s: float) -> float:
        """The pelvis's mean forward speed over the last ``window_s`` [m/s] (at most LONG_WINDOW_S); NaN before
        that much has been seen. Over a whole stride it is the step speed's definition brought up to now."""
        long = self._pos_long
        if not long or not window_s > 0 or long[-1][0] - long[0][0] < min(window_s, LONG_WINDOW_S) - 1e-9:
            return float("nan")
        t_now, x_now = long[-1]
        t0 = t_now - min(window_s, LONG_WINDOW_S)
        i = bisect.bisect_left(long, (t0, -math.inf))
        t_a, x_a = long[min(i, len(long) - 1)]
        return (x_now - x_a) / (t_now - t_a) if t_now > t_a else float("nan")

    @property
    def last_full_step(self) -> PersonStep | None:
        """The latest completed gait cycle that is not the trial's first swing (a start from standing covers
        half a stride, so its length and speed are not the person's walking ones); None before one."""
        for st in reversed(self.steps):
            if not st.first:
                return st
        return None

    def speed_dip(self, window_s: float, span_s: float) -> tuple[float, float]:
        """(the pelvis's mean speed over the last ``window_s``, the smallest mean speed over any ``window_s``
        ending in the ``span_s`` before that) [m/s]; NaN until ``window_s + span_s`` has been seen.

        Over a stride the pelvis's speed dips once per step (at 0.2 m/s to 0.96 x its mean over 0.5 s, at the
        paper's 0.025 m/s to 0.80 x): a speed under the smallest of the stride before is a slow-down, seen
        sooner than by a long window. Computed on demand (the follower asks at the robot's landings).
        """
        long = self._pos_long
        if len(long) < 3 or not (window_s > 0 and span_s > 0):
            return float("nan"), float("nan")
        t = np.fromiter((p[0] for p in long), dtype=np.float64, count=len(long))
        x = np.fromiter((p[1] for p in long), dtype=np.float64, count=len(long))
        t_now = t[-1]
        if t_now - t[0] < window_s + span_s - 1e-9:
            return float("nan"), float("nan")
        v_now = float((x[-1] - np.interp(t_now - window_s, t, x)) / window_s)
        ends = t[(t >= t_now - window_s - span_s) & (t <= t_now - window_s)]
        if ends.size == 0:
            return v_now, float("nan")
        v_prev = (np.interp(ends, t, x) - np.interp(ends - window_s, t, x)) / window_s
        return v_now, float(v_prev.min())

    def step_speed(self, n: int = 3) -> float:
        """The person's recent walking speed by steps [m/s]: the median of the last ``n`` completed gait
        cycles' speeds (the trial's first, half, swing left out while there are others); NaN
        before the first. One mis-timed event (an early lift-off found in a marker gap makes a 2.14 s stride
        of a 2.74 s one: 0.257 m/s at 0.2 m/s) does not move it; a real slow-down moves it within a step or two.
        """
        full = [st.speed_mps for st in self.steps if not st.first] or [st.speed_mps for st in self.steps]
        return float(np.median(full[-max(1, int(n)):])) if full else float("nan")

    def closing_position(self, fraction: float, max_gap_m: float = 0.05, speed_steps: int = 3) -> float | None:
        """The person's predicted standing position [m] once both feet are down side by side (the same shoe
        marker of both feet closer than ``fraction`` x the last step length and than ``max_gap_m``: a person
        slowing down takes shorter steps, but the feet of a walking double support stay a step apart) and the
        pelvis has slowed below
        half the recent step speed (``step_speed(speed_steps)``): the markers' mean x plus the pelvis offset
        over them measured at the
        standing start; None otherwise."""
        if not self.steps or any(not f.in_contact for f in self._feet.values()):
            return None
        if not self.speed_now_mps < 0.5 * self.step_speed(speed_steps):
            return None
        for k in (0, 1):
            xl, xr = self._mx["l"][k], self._mx["r"][k]
            if np.isfinite(xl) and np.isfinite(xr) and np.isfinite(self._over[k]):
                if abs(xl - xr) >= min(fraction * self.steps[-1].step_length_m, max_gap_m):
                    return None
                return 0.5 * (xl + xr) + self._over[k]
        return None

    def walking(self) -> bool:
        """A foot is in the air now (a landing not yet confirmed counts as in the air)."""
        return any(not f.in_contact for f in self._feet.values())
