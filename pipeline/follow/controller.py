"""Following control (PAPER.md 5.2): the PD law on the following-distance error, retrieval, hysteresis.

Once per robot gait cycle the follower calls :meth:`FollowController.decide` with the person's latest
measured step length l_H and speed V_H (pipeline.follow.online), the following error e [m] and its rate
edot [m/s]:

    V'_H = V_H + K_P e + K_D edot
    l'_H = l_H (V'_H / V_H)^p        p = ``step_length_exponent`` (PAPER.md note: +1/2; printed: -1/2)
    T'_H = l'_H / V'_H

The library is ranked by S_ret to (l', T', V') with the body-feature tie-break (``pipeline.library.query``,
weights and tie tolerance of ``[library]``). The best sample replaces the current one only when their
similarity S_(f-1) (:func:`pipeline.similarity.s_ret_pair`) is below ``hysteresis_beta``; the switch happens
at the start of the next cycle (the splice, pipeline.follow.splice).

A target faster than every sample (or slower than every one) is *saturated*: the target speed is clipped to
the library's range before retrieval, and the decision says so.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pipeline import library, retrieval, similarity
from pipeline.config import param

DISTANCE_MODES = ("at_start", "fixed")


@dataclass(frozen=True)
class FollowConfig:
    """``[follow]`` of configs/pipeline.toml: following control, splicing and the simulated trial."""

    # following distance
    set_distance_m: float = param(0.5, unit="m", min=0.0, max=20.0,
                                  doc="the robot stands this far behind the person's start (pelvis to base)")
    distance_mode: str = param("at_start", choices=DISTANCE_MODES,
                               doc="set distance held: at_start = the distance when the robot's steady walking "
                                   "begins (it starts one cycle late); fixed = set_distance_m")
    # PD law (PAPER 5.2)
    kp_per_s: float = param(0.2, unit="1/s", min=0.0, max=10.0, doc="K_P: target speed change per metre of error")
    kd: float = param(0.0, min=0.0, max=10.0, doc="K_D: target speed change per m/s of error rate")
    person_speed: str = param("latest_step", choices=("latest_step", "last_step"),
                              doc="V_H of the PD law: the pelvis's mean speed over the last half stride time (one "
                                  "step), ending now (latest_step), or the last completed gait cycle's speed "
                                  "(last_step: a stride-long mean ending at its lift-off, up to a cycle behind)")
    error_estimate: str = param("cycle_mean", choices=("cycle_mean", "instant"),
                                doc="e of the PD law: the mean following error over the cycle just walked "
                                    "(cycle_mean) or its value at the decision's landing (instant)")
    step_length_exponent: float = param(0.5, min=-2.0, max=2.0,
                                        doc="l' = l_H (V'/V_H)^p; +1/2 per the PAPER.md note (printed: -1/2)")
    target_scale: str = param("robot", choices=("robot", "person"),
                              doc="robot: the person's step length times robot leg / person leg before retrieval "
                                  "(library samples are robot-sized; the speed is kept); person: as printed")
    min_target_speed_mps: float = param(0.002, unit="m/s", min=0.0, max=1.0, doc="the PD target never goes below")
    hysteresis_beta: float = param(0.97, min=0.0, max=1.0,
                                   doc="keep the current sample while S_(f-1) >= beta (PAPER 5.2)")
    # the person's stop
    stop_speed_mps: float = param(0.006, unit="m/s", min=0.0, max=1.0,
                                  doc="the person's pelvis slower than this (1 s window) and no foot in the air ...")
    stop_hold_s: float = param(0.5, unit="s", min=0.0, max=30.0, doc="... for this long = the person has stopped")
    closing_fraction: float = param(0.35, min=0.0, max=1.0,
                                    doc="both feet down closer than this x the step length = the person's closing "
                                        "step: the stop is planned for the predicted standing position")
    closing_gap_m: float = param(0.05, unit="m", min=0.0, max=0.5,
                                 doc="... and closer than this (a slowing person's walking double support is wider)")
    pause_speed_ratio: float = param(0.85, min=0.0, max=1.0,
                                     doc="at a landing, the person's pelvis slower than this x their recent step "
                                         "speed (step_speed_steps): the robot waits in double support (0 = never)")
    step_speed_steps: int = param(3, min=1, max=20,
                                  doc="the person's step speed the pause and the stop compare with: the median of "
                                      "this many latest gait cycles' speeds (one mis-timed gait event does not "
                                      "start a pause; 1 = the latest cycle's)")
    pause_short_window_s: float = param(0.5, unit="s", min=0.05, max=5.0,
                                        doc="... or the pelvis's speed over this window is under (1 - "
                                            "pause_dip_margin) x its slowest over the stride before")
    pause_dip_margin: float = param(0.05, min=0.0, max=1.0,
                                    doc="see pause_short_window_s (1 = that test off)")
    pause_ramp_s: float = param(0.4, unit="s", min=0.05, max=2.0,
                                doc="the robot's playback slows to rest (and restarts) over this long")
    final_band_mm: float = param(10.0, unit="mm", min=0.0, doc="settled when |error| stays within this (PAPER: 10)")
    # splice and transition (PAPER 5.3)
    splice_step_s: float = param(0.01, unit="s", min=0.001, max=0.5, doc="spacing of the splice candidates searched")
    velocity_safety: float = param(0.95, min=0.1, max=1.0, doc="a transition keeps |qdot| <= this share of the limit")
    min_zmp_margin_m: float = param(0.0, unit="m", min=-0.05, max=0.05,
                                    doc="a transition's multi-body ZMP stays this far inside the support polygon")
    max_jump_deg: float = param(10.0, unit="deg", min=0.0, max=180.0,
                                doc="a splice whose postures differ more than this (any joint) is refused")
    switch_qc_ratio: float = param(3.0, min=1.0, max=100.0,
                                   doc="a switch may splice at a pair of Q_c up to this x the best pair's, chosen "
                                       "by the following error predicted at the next landing (1 = smallest Q_c)")
    switch_fallbacks: int = param(4, min=0, max=100,
                                  doc="a refused switch tries up to this many samples between the current speed "
                                      "and the target (nearest the target first)")
    stop_halt: bool = param(True, doc="the stop may also halt in the present double support, feet apart, when "
                                      "that stands the robot nearer the set distance than any deceleration")
    stop_options: int = param(8, min=1, max=1000,
                              doc="the person has stopped: library decelerations tried (nearest travel first)")
    stop_qc_ratio: float = param(3.0, min=1.0, max=100.0,
                                 doc="a stop splice may take a pair of Q_c up to this x the best pair's, for a "
                                     "travel nearer the remaining distance")
    stop_tries: int = param(3, min=1, max=100, doc="splice pairs checked per deceleration (nearest travel first)")
    stop_adjust_max_m: float = param(0.02, unit="m", min=0.0, max=0.1,
                                     doc="the chosen stop's next stride is lengthened or shortened by up to this "
                                         "to stand nearer the set distance (the library's travels are discrete; "
                                         "0 = never)")
    stand_blend_s: float = param(1.0, unit="s", min=0.05, max=10.0,
                                 doc="quintic from the robot's standing pose onto the first sample's")
    # simulation (the rest comes from [verify]: step, solver, servo gains, contact model)
    friction: float = param(0.8, min=0.01, max=2.0, doc="foot-ground friction of the follow trial (PAPER: 0.8 static)")
    log_rate_hz: float = param(100.0, unit="Hz", min=1.0, max=1000.0, doc="rows per second of log.parquet")
    tail_s: float = param(3.0, unit="s", min=0.0, max=60.0, doc="simulated after the robot has stood up")

    def validate(self) -> None:
        if self.stand_blend_s <= 0:
            raise ValueError("stand_blend_s must be > 0")


@dataclass(frozen=True)
class Decision:
    """One per-cycle decision of the follower (SI units)."""

    time_s: float
    person_step_length_m: float
    person_speed_mps: float
    error_m: float
    error_rate_mps: float
    target_speed_mps: float
    target_step_length_m: float
    target_period_s: float
    best_id: str
    best_s_ret: float
    current_id: str | None
    s_prev: float               # S_(f-1) of the best to the current (1 when there is no current)
    chosen_id: str              # what the robot walks next
    switch: bool
    saturated: bool
    ranked: tuple[str, ...] = field(default=(), repr=False)
    saturation: str = ""        # "high": the target was faster than every sample; "low": slower; "": inside


def pd_target(person_step_length_m: float, person_speed_mps: float, error_m: float, error_rate_mps: float,
              cfg: FollowConfig) -> tuple[float, float, float]:
    """(V', l', T') of the PD law (PAPER.md 5.2) [m/s, m, s]; V' floored at ``min_target_speed_mps``."""
    v_h = max(float(person_speed_mps), cfg.min_target_speed_mps)
    v = max(v_h + cfg.kp_per_s * error_m + cfg.kd * error_rate_mps, cfg.min_target_speed_mps)
    step = float(person_step_length_m) * (v / v_h) ** cfg.step_length_exponent
    return v, step, step / v


class FollowController:
    """Per-cycle PD law, retrieval and hysteresis over a library index.

    Args:
        index: the library index (``pipeline.library.read_index``).
        cfg: ``[follow]``.
        weights: S_ret weights (a1, a2, a3) of ``[library]``.
        tie_tolerance: S_ret tie tolerance of ``[library]``.
    """

    def __init__(self, index: pd.DataFrame, cfg: FollowConfig, *, weights: Sequence[float],
                 tie_tolerance: float) -> None:
        if index.empty:
            raise ValueError("the library holds no samples")
        self.index = index.reset_index(drop=True)
        self.cfg = cfg
        self.weights = similarity.check_retrieval_weights(weights)
        self.tie_tolerance = tie_tolerance
        self._params = {r.sample_id: {"step_length_m": r.step_length_m, "period_s": r.period_s,
                                      "speed_mps": r.speed_mps} for r in self.index.itertuples()}
        v = self.index["speed_mps"].to_numpy(float)
        self.speed_range_mps = (float(np.nanmin(v)), float(np.nanmax(v)))
        # queried every cycle: the index itself, not library.query's DataFrame (which costs ~2.4 ms to build)
        self._retrieval = retrieval.RetrievalIndex(self.index, weights=self.weights, tie_tolerance=tie_tolerance)

    def params(self, sample_id: str) -> Mapping[str, float]:
        """Walking parameters of a library sample (step length, period, speed)."""
        return self._params[sample_id]

    def decide(self, time_s: float, *, person_step_length_m: float, person_speed_mps: float, error_m: float,
               error_rate_mps: float, current_id: str | None, body: Mapping[str, float] | None = None) -> Decision:
        """The cycle's decision: PD target, best sample by S_ret (+ body tie-break), hysteresis."""
        v, step, period = pd_target(person_step_length_m, person_speed_mps, error_m, error_rate_mps, self.cfg)
        lo, hi = self.speed_range_mps
        v_raw = v
        saturated = bool(v > hi or v < lo)
        if saturated:
            v_c = float(np.clip(v, lo, hi))
            step = float(person_step_length_m) * (v_c / max(person_speed_mps, self.cfg.min_target_speed_mps)) \
                ** self.cfg.step_length_exponent
            v, period = v_c, step / v_c
        feats = {k: float(x) for k, x in (body or {}).items()
                 if k in similarity.BODY_FEATURES and x is not None and np.isfinite(x) and x > 0}
        ranked = self._retrieval.query(library.Target(step, period, v, feats), min(5, len(self.index)))
        best = str(ranked.ids[0])
        if current_id is None or current_id == best:
            s_prev, chosen, switch = 1.0, best, current_id is None
        else:
            s_prev = similarity.s_ret_pair(self._params[current_id], self._params[best], weights=self.weights)
            switch = s_prev < self.cfg.hysteresis_beta
            chosen = best if switch else current_id
        return Decision(time_s, float(person_step_length_m), float(person_speed_mps), float(error_m),
                        float(error_rate_mps), v, step, period, best, float(ranked.s_ret[0]), current_id,
                        float(s_prev), chosen, bool(switch), saturated, tuple(str(i) for i in ranked.ids),
                        "high" if v_raw > hi else "low" if v_raw < lo else "")
