"""Tests of the synth stage: the ground truth is self-consistent and physical, the LEDs sit where the
truth says, the output is deterministic, and the CLI validates its options."""

from __future__ import annotations

import gzip
import io
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pipeline.capture.anthropometry import LEDS, body_from_height
from pipeline.capture.synth import SynthConfig, csv_bytes, parse_speed_profile, synthesize
from pipeline.cli import main
from pipeline.io.artifacts import read_json, read_parquet, sha256_file

# contract: processed/kinematics Parquet columns
CONTRACT_COLUMNS = (
    ["time_s"]
    + [f"{j}_centre_{s}_{c}" for j in ("hip", "knee", "ankle") for s in "lr" for c in "xyz"]
    + ["pelvis_x", "pelvis_y", "pelvis_z", "pelvis_yaw", "pelvis_roll", "pelvis_pitch"]
    + [f"{a}_{s}" for s in "lr" for a in ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch",
                                           "ankle_roll")]
    + [f"sole_{s}_{c}" for s in "lr" for c in "xyz"]
    + ["contact_l", "contact_r"]
)


# independent rotation matrices (not synth's) so the tests pin the contract's convention
def _rx(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    m[..., 0, 0] = 1
    m[..., 1, 1], m[..., 1, 2], m[..., 2, 1], m[..., 2, 2] = c, -s, s, c
    return m


def _ry(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    m[..., 1, 1] = 1
    m[..., 0, 0], m[..., 0, 2], m[..., 2, 0], m[..., 2, 2] = c, s, -s, c
    return m


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    m[..., 2, 2] = 1
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    return m


def _mm(*ms: np.ndarray) -> np.ndarray:
    out = ms[0]
    for m in ms[1:]:
        out = np.einsum("nij,njk->nik", out, m)
    return out


def _mv(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("nij,j->ni", m, v) if v.ndim == 1 else np.einsum("nij,nj->ni", m, v)


def _fk(df: pd.DataFrame, body: dict, side: str) -> dict[str, np.ndarray]:
    """Contract FK from the truth's pelvis pose and angles: hip, knee, ankle, sole and segment rotations."""
    rp = _mm(_rz(df.pelvis_yaw.to_numpy(float)), _rx(df.pelvis_roll.to_numpy(float)),
             _ry(df.pelvis_pitch.to_numpy(float)))
    a = {k: df[f"{k}_{side}"].to_numpy(float) for k in ("hip_yaw", "hip_roll", "hip_pitch", "knee_pitch",
                                                       "ankle_pitch", "ankle_roll")}
    sign = 1.0 if side == "l" else -1.0
    pelvis = df[["pelvis_x", "pelvis_y", "pelvis_z"]].to_numpy(float)
    hip = pelvis + _mv(rp, np.array([0.0, sign * body["hip_spacing_m"] / 2, 0.0]))
    rt = _mm(rp, _rz(a["hip_yaw"]), _rx(a["hip_roll"]), _ry(a["hip_pitch"]))
    rs = _mm(rt, _ry(a["knee_pitch"]))
    rf = _mm(rs, _ry(a["ankle_pitch"]), _rx(a["ankle_roll"]))
    knee = hip + _mv(rt, np.array([0, 0, -body["thigh_length_m"]]))
    ankle = knee + _mv(rs, np.array([0, 0, -body["shank_length_m"]]))
    sole = ankle + _mv(rf, np.array([0, 0, -body["ankle_height_m"]]))
    return {"hip": hip, "knee": knee, "ankle": ankle, "sole": sole, "pelvis": rp, f"thigh_{side}": rt,
            f"shank_{side}": rs, f"foot_{side}": rf}


def _pts(df: pd.DataFrame, name: str) -> np.ndarray:
    return df[[f"{name}_x", f"{name}_y", f"{name}_z"]].to_numpy(float)


@pytest.fixture(scope="module")
def normal():
    """A normal-speed walk (1.1 m/s, 1.70 m), 120 Hz, no noise or gaps: the truth and its capture."""
    cfg = SynthConfig(height_m=1.70, speed_mps=1.1, rate_hz=120.0, noise_mm=0.0, occlusion="none", heading_deg=0.0)
    return cfg, synthesize(cfg)


@pytest.fixture(scope="module")
def slow():
    """The paper's slow walk (1.75 m, 200 mm in 7.2 s), 60 Hz."""
    cfg = SynthConfig(height_m=1.75, speed_mps=0.2 / 7.2, step_length_m=0.2, rate_hz=60.0, noise_mm=0.0,
                      occlusion="none")
    return cfg, synthesize(cfg)


@pytest.fixture(scope="module", params=["normal", "slow"])
def walk(request, normal, slow):
    return normal if request.param == "normal" else slow


def test_truth_has_the_contract_columns(normal) -> None:
    """The truth Parquet frame has exactly the kinematics contract's columns, contacts as bool."""
    _, cap = normal
    assert list(cap.truth.columns) == CONTRACT_COLUMNS
    assert cap.truth.contact_l.dtype == bool and cap.truth.contact_r.dtype == bool
    assert np.allclose(np.diff(cap.truth.time_s), 1 / 120.0)


def test_segment_lengths_are_constant(walk) -> None:
    """Hip-knee and knee-ankle distances equal the body's thigh and shank lengths in every frame."""
    _, cap = walk
    df, body = cap.truth, cap.summary["body"]
    for s in "lr":
        thigh = np.linalg.norm(_pts(df, f"hip_centre_{s}") - _pts(df, f"knee_centre_{s}"), axis=1)
        shank = np.linalg.norm(_pts(df, f"knee_centre_{s}") - _pts(df, f"ankle_centre_{s}"), axis=1)
        assert np.abs(thigh - body["thigh_length_m"]).max() < 1e-9
        assert np.abs(shank - body["shank_length_m"]).max() < 1e-9
    hips = np.linalg.norm(_pts(df, "hip_centre_l") - _pts(df, "hip_centre_r"), axis=1)
    assert np.abs(hips - body["hip_spacing_m"]).max() < 1e-9
    mid = 0.5 * (_pts(df, "hip_centre_l") + _pts(df, "hip_centre_r"))
    assert np.abs(mid - _pts(df, "pelvis")).max() < 1e-9


def test_fk_of_truth_angles_reproduces_joint_centres(walk) -> None:
    """The contract's chain (Rz Rx Ry hip, Ry knee, Ry Rx ankle) applied to the truth angles gives the truth centres."""
    _, cap = walk
    df, body = cap.truth, cap.summary["body"]
    for s in "lr":
        fk = _fk(df, body, s)
        for joint in ("hip", "knee", "ankle"):
            assert np.abs(fk[joint] - _pts(df, f"{joint}_centre_{s}")).max() < 1e-9, (s, joint)
        assert np.abs(fk["sole"] - _pts(df, f"sole_{s}")).max() < 1e-9


def test_sign_convention_matches_the_contract(normal) -> None:
    """Hip flexion is negative when the foot is ahead of the hip; knees bend positive; ankle dorsiflexion negative."""
    _, cap = normal
    df = cap.truth
    for s in "lr":
        ahead = _pts(df, f"ankle_centre_{s}")[:, 0] - _pts(df, f"hip_centre_{s}")[:, 0]
        hp = df[f"hip_pitch_{s}"].to_numpy()
        far = np.abs(ahead) > 0.2
        # thigh forward <=> hip pitch negative (knee flexion can only add to the forward lean of the foot)
        assert np.all(hp[far & (ahead > 0)] < 0)
        assert df[f"knee_pitch_{s}"].min() >= 0
        # foot flat with the shank leaning forward (knee ahead of ankle) is dorsiflexion: negative
        flat = df[f"contact_{s}"].to_numpy() & (np.abs(_pts(df, f"sole_{s}")[:, 2]) < 1e-9)
        lean = _pts(df, f"knee_centre_{s}")[:, 0] - _pts(df, f"ankle_centre_{s}")[:, 0]
        ap = df[f"ankle_pitch_{s}"].to_numpy()
        sel = flat & (lean > 0.05)
        assert sel.any() and np.all(ap[sel] < 0)


def _foot_points(df: pd.DataFrame, body_full: dict, side: str, body: dict) -> tuple[np.ndarray, np.ndarray]:
    rf = _fk(df, body, side)[f"foot_{side}"]
    sole = _pts(df, f"sole_{side}")
    heel = sole + _mv(rf, np.array([-body_full["heel_from_ankle_m"], 0, 0]))
    toe = sole + _mv(rf, np.array([body_full["toe_from_ankle_m"], 0, 0]))
    return heel, toe


def test_stance_foot_does_not_slide(walk) -> None:
    """In contact the sole's lowest edge is on the floor and the point on the floor does not move (< 0.1 mm)."""
    _, cap = walk
    df, body, full = cap.truth, cap.summary["body"], cap.summary["synth"]["body_full"]
    for s in "lr":
        heel, toe = _foot_points(df, full, s, body)
        contact = df[f"contact_{s}"].to_numpy()
        low = np.minimum(heel[:, 2], toe[:, 2])
        assert np.abs(low[contact]).max() < 1e-6
        # split into stance intervals; in each, every point that touches the floor stays put
        edges = np.flatnonzero(np.diff(contact.astype(int))) + 1
        for seg in np.split(np.arange(len(df)), edges):
            if not contact[seg[0]]:
                continue
            for p in (heel, toe):
                on = seg[np.abs(p[seg, 2]) < 1e-7]
                if len(on) > 1:
                    assert np.ptp(p[on, :2], axis=0).max() < 1e-4, s


def test_swing_foot_clears_the_floor(walk) -> None:
    """In swing the whole sole is above the floor, and each swing lifts the sole centre by > 2 cm."""
    _, cap = walk
    df, body, full = cap.truth, cap.summary["body"], cap.summary["synth"]["body_full"]
    for s in "lr":
        heel, toe = _foot_points(df, full, s, body)
        swing = ~df[f"contact_{s}"].to_numpy()
        assert np.minimum(heel[swing, 2], toe[swing, 2]).min() > -1e-9
    for step in cap.summary["steps"]:
        if step["step_length_m"] > 0.1:
            assert step["step_height_m"] > 0.02


def test_events_agree_with_contacts_and_foot_motion(walk) -> None:
    """Heel strikes and toe-offs are where contact switches, and the feet move only between them."""
    cfg, cap = walk
    df = cap.truth
    t = df.time_s.to_numpy()
    for s in "lr":
        contact = df[f"contact_{s}"].to_numpy()
        on = t[np.flatnonzero(~contact[:-1] & contact[1:]) + 1]
        off = t[np.flatnonzero(contact[:-1] & ~contact[1:]) + 1]
        ev = cap.summary["events"]
        hs = np.array([e["time_s"] for e in ev if e["side"] == s and e["kind"] == "heel_strike"])
        to = np.array([e["time_s"] for e in ev if e["side"] == s and e["kind"] == "toe_off"])
        assert len(hs) == len(on) and len(to) == len(off)
        assert np.abs(hs - on).max() <= 1.0 / cfg.rate_hz + 1e-9
        assert np.abs(to - off).max() <= 1.0 / cfg.rate_hz + 1e-9
        # the sole centre is (nearly) still except between toe-off and heel strike (+ the rockers)
        sole = _pts(df, f"sole_{s}")
        speed = np.linalg.norm(np.gradient(sole, t, axis=0), axis=1)
        flat = contact & (np.abs(sole[:, 2]) < 1e-9)
        flat[1:-1] &= flat[:-2] & flat[2:]  # central differences: both neighbours flat too
        assert speed[flat].max() < 1e-6
        assert (speed[~contact] > 0.01).mean() > 0.9


def test_speed_is_step_length_over_period(walk) -> None:
    """Per step and overall: speed = step length / stride time, and the steady values are the requested ones."""
    cfg, cap = walk
    summ = cap.summary
    for st in summ["steps"]:
        if st["stride_time_s"] is not None:
            assert st["speed_mps"] == pytest.approx(st["step_length_m"] / st["stride_time_s"], rel=1e-12)
            assert st["duty_ratio"] == pytest.approx(st["single_support_s"] / st["double_support_s"])
    assert summ["n_steady_steps"] >= 2
    assert summ["speed_mps"] == pytest.approx(cfg.speed_mps, rel=1e-3)
    assert summ["cadence_steps_per_min"] == pytest.approx(120.0 / summ["stride_time_s"])
    if cfg.step_length_m:
        assert summ["step_length_m"] == pytest.approx(cfg.step_length_m, rel=1e-3)
        assert summ["stride_time_s"] == pytest.approx(cfg.step_length_m / cfg.speed_mps, rel=1e-3)
    # the pelvis covers the distance the feet do
    df = cap.truth
    travel = df.pelvis_x.iloc[-1] - df.pelvis_x.iloc[0]
    assert travel == pytest.approx(df.sole_l_x.iloc[-1] - df.sole_l_x.iloc[0], abs=1e-6)
    assert travel == pytest.approx(df.sole_r_x.iloc[-1] - df.sole_r_x.iloc[0], abs=1e-6)


def test_walk_starts_and_ends_standing(walk) -> None:
    """The walk starts and ends with both feet down, still, side by side under the pelvis."""
    cfg, cap = walk
    df = cap.truth
    n_still = int(0.5 * cfg.rate_hz)
    for part in (df.iloc[:n_still], df.iloc[-n_still:]):
        assert part.contact_l.all() and part.contact_r.all()
        assert np.ptp(part[["pelvis_x", "pelvis_y", "pelvis_z"]].to_numpy(), axis=0).max() < 1e-9
        assert part.sole_l_x.iloc[0] == pytest.approx(part.sole_r_x.iloc[0], abs=1e-9)
        assert part.pelvis_x.iloc[0] == pytest.approx(part.sole_l_x.iloc[0], abs=1e-6)


def test_pelvis_stays_over_the_feet(walk) -> None:
    """The pelvis is between the feet laterally and within half a stride of the stance feet forward."""
    _, cap = walk
    df = cap.truth
    stride = cap.summary["step_length_m"]
    yl, yr = df.ankle_centre_l_y.to_numpy(), df.ankle_centre_r_y.to_numpy()
    py = df.pelvis_y.to_numpy()
    assert np.all((py < yl) & (py > yr))
    for s in "lr":
        c = df[f"contact_{s}"].to_numpy()
        assert np.abs(df.pelvis_x.to_numpy()[c] - df[f"sole_{s}_x"].to_numpy()[c]).max() < 0.5 * stride + 0.05


def _read_capture(data: bytes) -> pd.DataFrame:
    if data[:2] == b"\x1f\x8b":
        data = gzip.decompress(data)
    return pd.read_csv(io.BytesIO(data))


def _ps_to_world(ps_mm: np.ndarray, heading_deg: float) -> np.ndarray:
    """Inverse of synth's mapping: PhaseSpace (Y up, Z = -world Y) [mm], turned by heading -> world [m]."""
    w = np.stack([ps_mm[:, 0], -ps_mm[:, 2], ps_mm[:, 1]], axis=1) / 1000.0
    h = -math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    return np.stack([c * w[:, 0] - s * w[:, 1], s * w[:, 0] + c * w[:, 1], w[:, 2]], axis=1)


def test_leds_sit_at_their_stated_offsets(normal) -> None:
    """Every LED of the CSV is its segment origin + R_segment @ offset (offsets from the truth JSON), to 0.01 mm."""
    cfg, cap = normal
    cfg = replace(cfg, heading_deg=37.0)
    cap = synthesize(cfg)
    csv = _read_capture(csv_bytes(cap.table, gz=True))
    df, body = cap.truth, cap.summary["body"]
    frames = {}
    origins = {"pelvis": _pts(df, "pelvis")}
    for s in "lr":
        fk = _fk(df, body, s)
        frames.update({k: v for k, v in fk.items() if "_" in k or k == "pelvis"})
        origins.update({f"thigh_{s}": fk["hip"], f"shank_{s}": fk["knee"], f"foot_{s}": fk["ankle"]})
    for led in cap.summary["synth"]["leds"]:
        i = led["id"]
        ps = csv[[f"{i}_x", f"{i}_y", f"{i}_z"]].to_numpy(float)
        assert (csv[f"{i}_cond"] > 0).all()
        world = _ps_to_world(ps, cfg.heading_deg)
        seg = led["segment"]
        expect = origins[seg] + _mv(frames[seg], np.asarray(led["offset_m"]))
        assert np.abs(world - expect).max() < 2e-5, led["name"]


def test_led_offsets_are_anatomical() -> None:
    """Lateral LEDs sit outside their joints by half the joint width + base; the hip LED is lateral, low, in front."""
    from pipeline.capture.anthropometry import led_offsets

    b = body_from_height(1.75)
    off = led_offsets(b, led_base_m=0.01)
    assert off["knee_lat_l"][1][1] == pytest.approx(b.knee_width_m / 2 + 0.01)
    assert off["knee_lat_r"][1][1] == pytest.approx(-(b.knee_width_m / 2 + 0.01))
    assert off["ankle_lat_l"][1][1] == pytest.approx(b.ankle_width_m / 2 + 0.01)
    hip = off["hip_l"][1]
    assert 0.06 < hip[1] < 0.12 and hip[2] < 0 and hip[0] > 0
    assert sorted(name for _, name, _ in LEDS) == sorted(off)
    # Harrington's regression holds exactly for the pelvis LEDs
    asis = 0.5 * (off["asis_l"][1] + off["asis_r"][1])
    psis = 0.5 * (off["psis_l"][1] + off["psis_r"][1])
    pw = off["asis_l"][1][1] - off["asis_r"][1][1]
    pd_ = asis[0] - psis[0]
    hjc = np.array([0.0, b.hip_spacing_m / 2, 0.0]) - asis
    assert hjc == pytest.approx([-(0.24 * pd_ + 0.0099), 0.33 * pw + 0.0073, -(0.30 * pw + 0.0109)])


def test_noise_and_occlusion_levels() -> None:
    """Noise has the requested sd; gaps are cond -1 with 0 0 0 and grow with the occlusion level."""
    base = SynthConfig(speed_mps=1.2, rate_hz=120.0, noise_mm=1.0, occlusion="none", seed=3)
    clean = _read_capture(csv_bytes(synthesize(replace(base, noise_mm=0.0)).table, gz=False))
    noisy = _read_capture(csv_bytes(synthesize(base).table, gz=False))
    diff = (noisy - clean)[[c for c in noisy.columns if c.endswith(("_x", "_y", "_z"))]].to_numpy()
    assert diff.std() == pytest.approx(1.0, rel=0.05)
    missing = []
    for level in ("none", "low", "medium", "high"):
        df = _read_capture(csv_bytes(synthesize(replace(base, occlusion=level)).table, gz=False))
        cond = df[[f"{i}_cond" for i, _, _ in LEDS]].to_numpy()
        xyz = df[[f"{i}_{c}" for i, _, _ in LEDS for c in "xyz"]].to_numpy().reshape(len(df), len(LEDS), 3)
        assert np.all(xyz[cond <= 0] == 0.0)
        assert set(np.unique(cond)) <= {-1, 1}
        missing.append((cond <= 0).mean())
    assert missing[0] == 0 and missing[1] < missing[2] < missing[3] < 0.3 and missing[1] > 0


def test_speed_profile_changes_the_steady_speed() -> None:
    """With a speed profile the steady strides run at each requested speed in turn."""
    cfg = SynthConfig(height_m=1.68, speed_mps=0.6, rate_hz=60.0, noise_mm=0.0, occlusion="none", steady_cycles=3)
    cap = synthesize(cfg, parse_speed_profile("9:1.2"))
    steady = [s["speed_mps"] for s in cap.summary["steps"] if s["steady"]]
    assert any(abs(v - 0.6) < 1e-3 for v in steady) and any(abs(v - 1.2) < 1e-3 for v in steady)
    # faster strides are longer and quicker (Grieve's square root: stride ratio sqrt(2))
    s06 = [s for s in cap.summary["steps"] if s["steady"] and abs(s["speed_mps"] - 0.6) < 1e-3][0]
    s12 = [s for s in cap.summary["steps"] if s["steady"] and abs(s["speed_mps"] - 1.2) < 1e-3][0]
    assert s12["step_length_m"] / s06["step_length_m"] == pytest.approx(math.sqrt(2), rel=1e-3)
    levels = {round(r["target_speed_mps"], 6): r for r in cap.summary["steady_by_speed"]}
    assert set(levels) == {0.6, 1.2}
    assert levels[1.2]["speed_mps"] == pytest.approx(1.2, rel=1e-3) and levels[1.2]["n_steps"] >= 2
    # every steady stride runs at its level's speed exactly; the summary is one level's, never a median across
    for st in cap.summary["steps"]:
        if st["steady"] and st["speed_mps"] is not None:
            assert st["speed_mps"] == pytest.approx(st["target_speed_mps"], rel=1e-6)
    assert any(cap.summary["speed_mps"] == r["speed_mps"] for r in levels.values())


def test_gait_starts_and_stops_with_shorter_steps(walk) -> None:
    """No step is much longer than a steady one; the first and last steps are shorter; angles stay in human ranges."""
    _, cap = walk
    steps = cap.summary["steps"]
    stride = cap.summary["step_length_m"]
    lengths = np.array([s["step_length_m"] for s in steps])
    assert lengths.max() < 1.1 * stride
    assert lengths[0] < 0.8 * stride and lengths[-1] < 0.8 * stride and lengths[0] >= 0.25 * stride
    df = cap.truth
    for s in "lr":
        hp, kp = np.degrees(df[f"hip_pitch_{s}"]), np.degrees(df[f"knee_pitch_{s}"])
        ap, hr = np.degrees(df[f"ankle_pitch_{s}"]), np.degrees(df[f"hip_roll_{s}"])
        assert -50 < hp.min() and hp.max() < 25 and kp.max() < 80
        assert -35 < ap.min() and ap.max() < 25 and np.abs(hr).max() < 12


def test_gait_relation_hits_the_anchors() -> None:
    """The default relation gives the paper's 200 mm / 7.2 s at 1.75 m and Perry's 1.41 m at 1.37 m/s."""
    from pipeline.capture.synth import Gait

    b = body_from_height(1.75)
    cfg = SynthConfig()
    g = Gait(b.leg_length_m, cfg.stride_coef, cfg.stride_exponent, cfg.swing_time_intercept_s, cfg.swing_time_slope)
    assert float(g.stride_m(0.2 / 7.2)) == pytest.approx(0.2, rel=0.01)
    assert float(g.stride_m(1.37)) == pytest.approx(1.41, rel=0.01)
    assert g.swing_s(1.03) / 1.03 == pytest.approx(0.40, abs=0.01)


@pytest.mark.parametrize("text", ["1:0.5,0.5:1", "x:1", "3:-1", "3:0,5:1", "2:5"])
def test_bad_speed_profiles_are_refused(text: str) -> None:
    """Backward times, non-numbers, negative or absurd speeds and a restart after a stop are refused."""
    with pytest.raises(ValueError):
        parse_speed_profile(text)


def _cli(args: list[str]):
    return CliRunner().invoke(main, ["synth", *args])


def test_cli_writes_capture_and_truth(tmp_path: Path) -> None:
    """`walklib synth -o x.csv.gz` writes the gzipped wide CSV, truth Parquet and JSON with provenance."""
    out = tmp_path / "p170_test.csv.gz"
    r = _cli(["-o", str(out), "--height-m", "1.7", "--speed-mps", "1.0", "--rate-hz", "100", "--seed", "4",
              "--occlusion", "medium", "--heading-deg", "20", "--noise-mm", "0.5"])
    assert r.exit_code == 0, r.output
    df = _read_capture(out.read_bytes())
    assert list(df.columns[:6]) == ["frame", "time_s", "0_x", "0_y", "0_z", "0_cond"]
    assert len(df.columns) == 2 + 4 * 21
    truth, meta = read_parquet(tmp_path / "p170_test.truth.parquet")
    assert list(truth.columns) == CONTRACT_COLUMNS
    assert np.allclose(truth.time_s.to_numpy(), df.time_s.to_numpy(), atol=1e-6)
    assert meta["provenance"]["stage"] == "synth" and meta["provenance"]["inputs"] == {}
    assert meta["capture_sha256"] == sha256_file(out)
    summ = read_json(tmp_path / "p170_test.truth.json")
    assert summ["body"]["height_m"] == 1.7 and summ["synth"]["config"]["heading_deg"] == 20.0
    assert summ["provenance"]["config_sha256"]
    # floor at PhaseSpace Y = 0 (heel LEDs 35 mm up when flat), walking direction = heading
    sac = df[["4_x", "4_z"]].to_numpy()
    d = sac[-1] - sac[0]
    assert math.degrees(math.atan2(-d[1], d[0])) == pytest.approx(20.0, abs=0.5)


def test_cli_is_deterministic(tmp_path: Path) -> None:
    """The same options write byte-identical capture, truth Parquet and truth JSON."""
    shas = []
    for sub in ("a", "b"):
        out = tmp_path / sub / "same.csv.gz"
        r = _cli(["-o", str(out), "--rate-hz", "60", "--seed", "9", "--speed-profile", "4:0.8"])
        assert r.exit_code == 0, r.output
        shas.append([sha256_file(out.with_name(n)) for n in ("same.csv.gz", "same.truth.parquet", "same.truth.json")])
    assert shas[0] == shas[1]
    r = _cli(["-o", str(tmp_path / "c" / "same.csv.gz"), "--rate-hz", "60", "--seed", "10", "--speed-profile", "4:0.8"])
    assert r.exit_code == 0
    assert sha256_file(tmp_path / "c" / "same.csv.gz") != shas[0][0]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--height-m", "2.5"], "--height-m"),
        (["--height-m", "0.8"], "--height-m"),
        (["--speed-mps", "-0.3"], "--speed-mps"),
        (["--rate-hz", "0"], "--rate-hz"),
        (["--noise-mm", "-1"], "--noise-mm"),
        (["--speed-profile", "3:1,2:0.5"], "increase"),
        (["--duration-s", "3"], "too short"),
        (["--occlusion", "sometimes"], "--occlusion"),
        (["--speed-mps", "fast"], "--speed-mps"),
    ],
)
def test_cli_rejects_nonsense_with_one_line(tmp_path: Path, args: list[str], words: str) -> None:
    """Bad options exit non-zero with a one-line message naming the problem, and write nothing."""
    out = tmp_path / "bad.csv.gz"
    r = _cli(["-o", str(out), *args])
    assert r.exit_code != 0
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], r.output
    assert list(tmp_path.iterdir()) == []


def test_cli_refuses_a_non_csv_name(tmp_path: Path) -> None:
    """The capture name must end with .csv or .csv.gz."""
    r = _cli(["-o", str(tmp_path / "x.parquet")])
    assert r.exit_code != 0 and ".csv" in r.output


def test_raw_examples_match_their_truth(root: Path) -> None:
    """Every shipped capture in raw/ has its truth files, and the truth's capture sha256 is the file's."""
    captures = sorted((root / "raw").rglob("*.csv.gz"))
    assert captures, "raw/ has no captures"
    for cap in captures:
        tid = cap.name[: -len(".csv.gz")]
        summ = json.loads((cap.parent / f"{tid}.truth.json").read_text())
        assert summ["capture"]["sha256"] == sha256_file(cap), cap
        assert (cap.parent / f"{tid}.truth.parquet").exists()


def test_slowing_down_mid_walk_shortens_steps_first() -> None:
    """Braking from 1.2 to 0.3 m/s: no stride longer than the fast one, the hips stay in their human range."""
    cfg = SynthConfig(height_m=1.75, speed_mps=1.2, rate_hz=50.0, noise_mm=0.0, occlusion="none")
    cap = synthesize(cfg, parse_speed_profile("6:0.3"))
    fast = max(s["step_length_m"] for s in cap.summary["steps"] if s["steady"])
    assert max(s["step_length_m"] for s in cap.summary["steps"]) < 1.1 * fast
    for s in "lr":
        hp = np.degrees(cap.truth[f"hip_pitch_{s}"])
        assert -50 < hp.min() and hp.max() < 25
    assert {round(r["target_speed_mps"], 6) for r in cap.summary["steady_by_speed"]} == {1.2, 0.3}
