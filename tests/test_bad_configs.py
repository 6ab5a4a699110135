"""Bad configurations through the CLI: one error line naming the key, non-zero exit, no traceback, no output."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import main


def _config(tmp_path: Path, config_path: Path, table: str, key: str, line: str | None) -> Path:
    """A copy of the project config with ``key`` of ``[table]`` replaced by ``line`` (None: appended)."""
    text = config_path.read_text()
    head = f"[{table}]\n"
    start = text.index(head) + len(head)
    end = text.find("\n[", start)
    end = len(text) if end < 0 else end
    body = text[start:end]
    pat = re.compile(rf"^{re.escape(key)}\s*=.*$", re.MULTILINE)
    if line is None or not pat.search(body):
        body = body.rstrip("\n") + "\n" + (line or "") + "\n"
    else:
        body = pat.sub(line, body, count=1)
    out = tmp_path / "configs" / "pipeline.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    (out.parent / "markers").symlink_to(config_path.parent / "markers")
    out.write_text(text[:start] + body + text[end:])
    return out


def _assert_one_line(res, key: str) -> None:  # type: ignore[no-untyped-def]
    assert res.exit_code != 0
    assert "Traceback" not in res.output and res.exception is None or isinstance(res.exception, SystemExit)
    errors = [ln for ln in res.output.splitlines() if ln.lower().startswith("error:")]
    assert len(errors) == 1, res.output
    assert key in errors[0], res.output
    # besides the error line only a per-file stage's "0 ok, 1 failed" summary
    others = [ln for ln in res.output.splitlines() if ln and not ln.lower().startswith("error:")]
    assert all(re.fullmatch(r"\w+: 0 ok, 1 failed", ln) for ln in others), res.output


INGEST_CASES = [
    ("unknown key", "up_axiss", 'up_axiss = "auto"', "ingest.up_axiss"),
    ("wrong unit suffix", "heading_min_travel_m", "heading_min_travel_mm = 0.3", "ingest.heading_min_travel_mm"),
    ("out of range", "turning_threshold_deg", "turning_threshold_deg = 1000.0", "ingest.turning_threshold_deg"),
    ("below min", "mhad_nominal_rate_hz", "mhad_nominal_rate_hz = -5.0", "ingest.mhad_nominal_rate_hz"),
    ("wrong type", "heading_min_travel_m", 'heading_min_travel_m = "far"', "ingest.heading_min_travel_m"),
    ("not a choice", "up_axis", 'up_axis = "up"', "ingest.up_axis"),
    ("bool for a number", "detect_min_canonical", "detect_min_canonical = true", "ingest.detect_min_canonical"),
]


@pytest.mark.parametrize(("what", "key", "line", "named"), INGEST_CASES, ids=[c[0] for c in INGEST_CASES])
def test_bad_ingest_config_is_one_line_naming_the_key(what: str, key: str, line: str, named: str, walk_capture: Path,
                                                      tmp_path: Path, config_path: Path) -> None:
    """Unknown key, wrong unit suffix, out-of-range value, wrong type: one error line naming the key."""
    cfg = _config(tmp_path, config_path, "ingest", key, line)
    out = tmp_path / "out" / "walk.parquet"
    res = CliRunner().invoke(main, ["ingest", str(walk_capture), "-o", str(out), "--config", str(cfg)])
    _assert_one_line(res, named)
    assert not out.exists()


STAGE_CASES = [
    ("clean", "clean", "[clean] unknown", "cutoff_hzz = 6.0", "clean.cutoff_hzz", "x.parquet"),
    ("kinematics", "kinematics", "[kinematics] unknown", "contact_speed_mmps = 1.0", "kinematics.contact_speed_mmps",
     "x.parquet"),
    ("retarget", "retarget", "[retarget] out of range", "control_rate_hz = -1.0", "retarget.control_rate_hz",
     "x.parquet"),
    ("retarget", "retarget", "[retarget] wrong type", 'max_speed_mps = "fast"', "retarget.max_speed_mps", "x.parquet"),
    ("retarget", "retarget", "[retarget] missing robot file", 'robot = "nobot"', "retarget.robot", "x.parquet"),
    ("verify", "verify", "[verify] unknown", "frictions_mu = [0.8]", "verify.frictions_mu", "x.parquet"),
]


@pytest.mark.parametrize(("stage", "table", "what", "line", "named", "src"), STAGE_CASES, ids=[c[2] for c in STAGE_CASES])
def test_bad_stage_config_is_one_line_naming_the_key(stage: str, table: str, what: str, line: str, named: str,
                                                     src: str, tmp_path: Path, config_path: Path) -> None:
    """Every stage checks its table before reading its input: one error line naming the key."""
    key = line.split("=")[0].strip()
    cfg = _config(tmp_path, config_path, table, key, line)
    inp = tmp_path / "in" / src
    inp.parent.mkdir()
    inp.write_bytes(b"not read: the config is checked first")
    res = CliRunner().invoke(main, [stage, str(inp), "-o", str(tmp_path / "out" / src), "--config", str(cfg)])
    _assert_one_line(res, named)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_missing_robot_option_names_the_option(tmp_path: Path) -> None:
    """``retarget --robot`` naming a robot that does not exist: one line naming --robot and the file."""
    inp = tmp_path / "x.parquet"
    inp.write_bytes(b"")
    res = CliRunner().invoke(main, ["retarget", str(inp), "-o", str(tmp_path / "y.parquet"), "--robot", "nobot"])
    _assert_one_line(res, "--robot")
    assert "nobot.toml not found" in res.output


def test_missing_config_file_is_one_line(walk_capture: Path, tmp_path: Path) -> None:
    """A --config path that does not exist is one line naming the file."""
    res = CliRunner().invoke(main, ["ingest", str(walk_capture), "-o", str(tmp_path / "o.parquet"),
                                    "--config", str(tmp_path / "nope.toml")])
    assert res.exit_code != 0 and "Traceback" not in res.output
    assert "nope.toml" in res.output and len([ln for ln in res.output.splitlines() if ln.lower().startswith("error")]) == 1
