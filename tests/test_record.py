"""Tests of the rerun recordings: each kind read back with the SDK (entity paths, timelines, row counts)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from viz_data import JOINTS, MARKERS, build_tree, mini_robot

from pipeline import record
from pipeline.cli import main
from pipeline.io.artifacts import read_json, read_parquet, write_parquet


@pytest.fixture(autouse=True)
def _rerun_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rerun's analytics settings go to temporary folders, never the user's."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg_config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg_data"))


@pytest.fixture()
def tree(tmp_path: Path) -> dict[str, Path]:
    paths = build_tree(tmp_path)
    paths["urdf"] = mini_robot(tmp_path / "robots")
    return paths


def _trial(tree: dict[str, Path], target: Path, cfg: record.RecordConfig | None = None) -> dict:
    tracks, meta = read_parquet(tree["tracks"])
    raw, _ = read_parquet(tree["ingested"])
    kin, _ = read_parquet(tree["kinematics"])
    summary = read_json(tree["kinematics_json"])
    record.save_recording(target, lambda rec: record.log_trial(rec, tracks, meta, raw=raw, kinematics=kin,
                                                                 summary=summary, cfg=cfg or record.RecordConfig()),
                          recording_id="t")
    return record.read_recording(target)


def _points_per_row(path: Path, entity: str) -> list[int]:
    from rerun.chunk import RrdReader

    out: list[int] = []
    for ch in RrdReader(str(path)).store().stream().filter(content=entity).to_chunks():
        rb = ch.to_record_batch()
        if "Points3D:positions" in rb.schema.names:
            out += [len(v or []) for v in rb.column("Points3D:positions").to_pylist()]
    return out


def test_trial_recording_layout(tree: dict[str, Path], tmp_path: Path) -> None:
    """A trial recording has markers, fills, joints, skeleton, angles and events on time and frame timelines."""
    info = _trial(tree, tmp_path / "rec" / "demo.trial.rrd")
    n = 240
    assert {"time", "frame"} <= set(info["timelines"])
    for e in ["/world/human/markers/raw", "/world/human/markers/filled", "/world/human/joints",
              "/world/human/skeleton"]:
        assert info["rows"][e] == n, e
    for j in JOINTS:
        assert info["rows"][f"/plots/angles_deg/{j}"] == n
    assert info["rows"]["/events"] == 12 and info["rows"]["/world/human/events"] == 12
    assert info["static"]["/"] == 1 and info["static"]["/summary"] == 1
    assert [p.name for p in (tmp_path / "rec").iterdir()] == ["demo.trial.rrd"]  # no temp file left


def test_trial_recording_shows_gaps_and_fills(tree: dict[str, Path], tmp_path: Path) -> None:
    """Raw markers are absent inside gaps; the filled samples are exactly the tracks' fill > 0 samples."""
    target = tmp_path / "demo.trial.rrd"
    _trial(tree, target)
    tracks, _ = read_parquet(tree["tracks"])
    raw, _ = read_parquet(tree["ingested"])
    seen = np.stack([np.isfinite(raw[f"{m}_x"].to_numpy()) for m in MARKERS], axis=1)
    filled = np.stack([tracks[f"{m}_fill"].to_numpy() > 0 for m in MARKERS], axis=1)
    assert _points_per_row(target, "/world/human/markers/raw") == seen.sum(axis=1).tolist()
    assert _points_per_row(target, "/world/human/markers/filled") == filled.sum(axis=1).tolist()
    assert _points_per_row(target, "/world/human/joints") == [8] * 240  # 3 joint centres + sole per side


def test_trial_recording_decimates_3d_views(tree: dict[str, Path], tmp_path: Path) -> None:
    """At max_rate_hz below the capture rate the 3-D views are decimated; the angle series are not."""
    info = _trial(tree, tmp_path / "d.rrd", record.RecordConfig(max_rate_hz=30.0))
    assert info["rows"]["/world/human/markers/raw"] == 120
    assert info["rows"]["/world/human/skeleton"] == 120
    assert info["rows"]["/plots/angles_deg/hip_pitch_l"] == 240


def test_urdf_forward_kinematics(tree: dict[str, Path]) -> None:
    """Link poses from the URDF: zero pose stacks the offsets; a knee bend swings the foot about +Y."""
    import rerun.urdf as rru

    t = rru.UrdfTree.from_file_path(tree["urdf"])
    q = np.array([0.0, 0.5])
    poses = record.urdf_link_poses(t, {"knee_pitch_l": q}, 2)
    foot0 = poses["foot_l"][0, :3, 3]
    assert np.allclose(foot0, [0.0, 0.0625, -0.05 - 0.2 - 0.18])
    knee = poses["knee_pitch_link_l"][1, :3, 3]
    foot1 = poses["foot_l"][1, :3, 3]
    # shank 0.18 m rotated by +0.5 rad about +Y: the foot moves backwards (-x) and up
    assert np.allclose(foot1 - knee, [-0.18 * np.sin(0.5), 0.0, -0.18 * np.cos(0.5)])


def test_gorobot2_soles_one_leg_length_below_the_pelvis(root: Path) -> None:
    """With GOROBOT-II's URDF and TOML, straight legs put both soles 490 mm below the base (PAPER 1)."""
    import rerun.urdf as rru

    urdf = root / "configs" / "robots" / "gorobot2.urdf"
    if not urdf.is_file():
        pytest.skip("configs/robots/gorobot2.urdf not present")
    robot = record.robot_files(urdf)
    t = rru.UrdfTree.from_file_path(robot.urdf)
    soles = record.sole_positions(t, robot, {}, 1)
    assert set(soles) == {"l", "r"}
    for s in soles.values():
        assert abs(s[0, 2] + 0.490) < 1e-6
    assert abs((soles["l"][0, 1] - soles["r"][0, 1]) - 0.125) < 1e-6  # ankle spacing 125 mm


def test_base_puts_support_sole_on_plan(tree: dict[str, Path]) -> None:
    """The floating base is placed so that the supporting sole's FK position equals the planned sole."""
    import rerun.urdf as rru

    sample, _ = read_parquet(tree["sample"])
    robot = record.robot_files(tree["urdf"])
    t = rru.UrdfTree.from_file_path(robot.urdf)
    angles = {j: sample[j].to_numpy() for j in JOINTS}
    soles = record.sole_positions(t, robot, angles, len(sample))
    base = record.base_positions(sample, soles)
    assert base is not None
    for side, name in (("l", "left"), ("r", "right")):
        rows = sample["support"].to_numpy() == name
        assert rows.any()
        planned = sample[[f"sole_{side}_{a}_m" for a in "xyz"]].to_numpy()[rows]
        np.testing.assert_allclose(base[rows] + soles[side][rows], planned, atol=1e-9)


def test_base_follows_planned_pelvis(tree: dict[str, Path]) -> None:
    """When the sample plans its pelvis (pelvis_*_m), the base is exactly that."""
    sample, _ = read_parquet(tree["sample"])
    for i, a in enumerate("xyz"):
        sample[f"pelvis_{a}_m"] = 0.3 * i + sample["time_s"]
    base = record.base_positions(sample, {})
    assert base is not None
    np.testing.assert_array_equal(base, sample[["pelvis_x_m", "pelvis_y_m", "pelvis_z_m"]].to_numpy())


def test_support_polygon_covers_feet() -> None:
    """Single support gives the foot's rectangle; double support the hull of both feet."""
    import pandas as pd

    df = pd.DataFrame({"support": ["left", "double"], "sole_l_x_m": [0.0, 0.0], "sole_l_y_m": [0.1, 0.1],
                       "sole_l_z_m": [0.0, 0.0], "sole_r_x_m": [0.2, 0.2], "sole_r_y_m": [-0.1, -0.1],
                       "sole_r_z_m": [0.0, 0.0]})
    single, double = record.support_polygons(df, 0.16, 0.10)
    assert len(single) == 5 and np.allclose(single[0], single[-1])
    assert np.isclose(single[:, 0].max() - single[:, 0].min(), 0.16)
    assert np.isclose(double[:, 0].max(), 0.28) and np.isclose(double[:, 1].min(), -0.15)


def test_sample_recording_layout(tree: dict[str, Path], tmp_path: Path) -> None:
    """A sample recording has the URDF, a transform column per joint, the base, the plan and the CoP."""
    sample, meta = read_parquet(tree["sample"])
    target = tmp_path / "demo.sample.rrd"
    record.save_recording(target, lambda rec: record.log_sample(rec, sample, meta, record.robot_files(tree["urdf"]),
                                                                  verified=read_json(tree["verified"])),
                          recording_id="s")
    info = record.read_recording(target)
    n = len(sample)
    assert info["timelines"] == ["time"]
    assert "/world/robot/minibot/visual_geometries/foot_l/visual_0" in info["entities"]
    for j in JOINTS:
        assert info["rows"][f"/robot_transforms/{j}"] == n
        assert info["rows"][f"/plots/joints_deg/{j}"] == n
    for e in ["/robot_transforms/base", "/world/plan/com", "/world/plan/zmp", "/world/plan/soles",
              "/world/plan/support_polygon"]:
        assert info["rows"][e] == n, e
    assert info["rows"]["/world/verify/cop"] == 30
    assert info["rows"]["/events"] == 5  # squat, accelerate, steady, decelerate, stand


def test_sample_recording_without_cop_is_plan_only(tree: dict[str, Path], tmp_path: Path) -> None:
    """Without a CoP trace in the verify JSON, the recording holds the plan only."""
    sample, meta = read_parquet(tree["sample"])
    target = tmp_path / "p.rrd"
    ver = {k: v for k, v in read_json(tree["verified"]).items() if k != "cop_trace"}
    record.save_recording(target, lambda rec: record.log_sample(rec, sample, meta, record.robot_files(tree["urdf"]),
                                                                  verified=ver), recording_id="p")
    info = record.read_recording(target)
    assert "/world/verify/cop" not in info["entities"] and "/world/plan/zmp" in info["entities"]


def test_follow_recording_layout(tree: dict[str, Path], tmp_path: Path) -> None:
    """A follow recording has both bodies, the error plot, the current sample and each switch."""
    log, _ = read_parquet(tree["follow_log"])
    tracks, tmeta = read_parquet(tree["tracks"])
    target = tmp_path / "f1.follow.rrd"
    record.save_recording(target, lambda rec: record.log_follow(rec, log, read_json(tree["follow_summary"]),
                                                                  person=tracks, person_meta=tmeta),
                          recording_id="f")
    info = record.read_recording(target)
    assert info["rows"]["/plots/error_mm"] == 600
    assert info["rows"]["/world/person/position"] == 600 and info["rows"]["/world/robot/position"] == 600
    assert info["rows"]["/world/person/markers"] == 240
    assert info["rows"]["/follow/sample"] == 2  # the first sample, then one switch
    assert info["rows"]["/follow/decisions"] == 2  # one per decision in summary.json
    assert info["rows"]["/events"] == 3


def test_follow_recording_animates_robot_when_log_has_joints(tree: dict[str, Path], tmp_path: Path) -> None:
    """A follow log carrying the URDF's joint columns animates the robot model instead of a point."""
    log, _ = read_parquet(tree["follow_log"])
    for j in JOINTS:
        log[j] = 0.1 * np.sin(log["time_s"].to_numpy())
    target = tmp_path / "fj.rrd"
    record.save_recording(target, lambda rec: record.log_follow(rec, log, None, robot=record.robot_files(tree["urdf"])),
                          recording_id="fj")
    info = record.read_recording(target)
    assert info["rows"]["/robot_transforms/knee_pitch_l"] == 600 and info["rows"]["/robot_transforms/base"] == 600
    assert "/world/robot/position" not in info["entities"]


def test_failed_recording_leaves_no_file(tmp_path: Path) -> None:
    """A build that raises half-way leaves neither the target nor a temp file."""
    import rerun as rr

    def build(rec: object) -> None:
        rec.log("x", rr.Points3D([[0.0, 0.0, 0.0]]))  # type: ignore[attr-defined]
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        record.save_recording(tmp_path / "x.rrd", build, recording_id="x")
    assert list(tmp_path.iterdir()) == []


def test_cli_record_all(tree: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`walklib record all` writes one verified .rrd per trial, sample and follow trial."""
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["record", "all", "-o", "reports/recordings", "--robots", "robots"])
    assert res.exit_code == 0, res.output
    out = sorted(p.name for p in (tmp_path / "reports" / "recordings").iterdir())
    assert out == ["demo.sample.rrd", "demo.trial.rrd", "f1.follow.rrd"]
    rerun_cli = shutil.which("rerun") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun")
    if Path(rerun_cli).exists():
        for name in out:
            r = subprocess.run([rerun_cli, "rrd", "verify", f"reports/recordings/{name}"], capture_output=True,
                               text=True, timeout=60, check=False)
            assert r.returncode == 0, r.stdout + r.stderr


def test_cli_record_all_skips_missing_follow(tree: dict[str, Path], tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Without reports/follow, `record all` says so and records the rest."""
    monkeypatch.chdir(tmp_path)
    shutil.rmtree(tmp_path / "reports" / "follow")
    res = CliRunner().invoke(main, ["record", "all", "-o", "out", "--robots", "robots"])
    assert res.exit_code == 0, res.output
    assert "no follow recordings" in res.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["demo.sample.rrd", "demo.trial.rrd"]


def test_cli_record_trial_bad_input(tree: dict[str, Path], tmp_path: Path) -> None:
    """A tracks file without time_s is one error line naming the file, exit 1, and no .rrd."""
    import pandas as pd

    bad = tmp_path / "processed" / "tracks" / "bad.parquet"
    write_parquet(pd.DataFrame({"a_x": [0.0], "a_y": [0.0], "a_z": [0.0]}), bad, {})
    target = tmp_path / "bad.rrd"
    res = CliRunner().invoke(main, ["record", "trial", str(bad), "-o", str(target)])
    assert res.exit_code == 1
    assert "bad.parquet: no time_s" in res.output and "Traceback" not in res.output
    assert not target.exists() and not list(tmp_path.glob(".bad.rrd*"))


def test_cli_record_sample_single_file(tree: dict[str, Path], tmp_path: Path) -> None:
    """`walklib record sample FILE -o x.rrd` writes exactly that file."""
    target = tmp_path / "x.rrd"
    res = CliRunner().invoke(main, ["record", "sample", str(tree["sample"]), "-o", str(target),
                                    "--robots", str(tmp_path / "robots")])
    assert res.exit_code == 0, res.output
    assert target.is_file() and "/robot_transforms/base" in record.read_recording(target)["entities"]
