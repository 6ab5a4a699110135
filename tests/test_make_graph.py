"""make knows the graph: a full build, then only what a touched capture or a changed config table needs.

The Makefile runs in a temp copy of the project files it reads (Makefile, configs/, pyproject.toml and a
raw/ of two captures) with ``WALKLIB=<fake>``: the fake forwards ``config ...`` (the stamps) to the real
CLI in-process and, for every other stage, logs its argv and writes the files later rules expect, so no
heavy stage runs.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TRIALS = ("p160_a", "p180_b")
CHAIN = ("ingest", "clean", "kinematics", "retarget", "verify")

FAKE = '''#!{python}
"""Fake walklib for make tests: real `config`, logged stand-ins for the stages."""
import sys
from pathlib import Path

argv = sys.argv[1:]
if argv[0] == "config":
    from pipeline.cli import main
    sys.argv = ["walklib", *argv]
    main()
    sys.exit(0)
with open({log!r}, "a") as fh:
    fh.write(" ".join(argv) + "\\n")
out = Path(argv[argv.index("-o") + 1])
if argv[0] == "library":
    out.mkdir(parents=True, exist_ok=True)
    (out / "index.parquet").write_text("fake\\n")
else:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("fake\\n")
    stem = out.name.split(".")[0]
    if argv[0] == "clean":
        (out.parent / (stem + ".qc.json")).write_text("{{}}\\n")
    if argv[0] == "kinematics":
        (out.parent / (stem + ".json")).write_text("{{}}\\n")
'''


@pytest.fixture()
def project(tmp_path: Path) -> Path:
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    proj = tmp_path / "proj"
    proj.mkdir()
    shutil.copy(ROOT / "Makefile", proj / "Makefile")
    shutil.copy(ROOT / "pyproject.toml", proj / "pyproject.toml")
    shutil.copytree(ROOT / "configs", proj / "configs")
    (proj / "raw").mkdir()
    for t in TRIALS:
        (proj / "raw" / f"{t}.csv.gz").write_bytes(b"not read by the fake\n")
    (proj / "installed").write_text("")  # the INSTALLED prerequisite, newer than pyproject.toml
    fake = proj / "fake_walklib"
    fake.write_text(FAKE.format(python=sys.executable, log=str(proj / "log.txt")))
    fake.chmod(0o755)
    return proj


def make(proj: Path, *targets: str) -> list[str]:
    """Run make in proj; return the stage commands the fake logged (stage and input file name)."""
    log = proj / "log.txt"
    log.write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    res = subprocess.run(["make", "--no-print-directory", *targets, f"WALKLIB={proj / 'fake_walklib'}",
                          f"INSTALLED={proj / 'installed'}"], cwd=proj, capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    return [f"{ln.split()[0]} {Path(ln.split()[1]).name.split('.')[0]}" for ln in log.read_text().splitlines()]


def chain(trial: str, stages: tuple[str, ...] = CHAIN) -> list[str]:
    return [f"{s} {trial}" for s in stages]


def _edit_table(config: Path, table: str, line: str) -> None:
    """Add a line right under [table] (a changed value: the section's hash changes)."""
    text = config.read_text()
    head = f"\n[{table}]\n"
    assert text.count(head) == 1
    config.write_text(text.replace(head, head + line + "\n"))


def test_make_rebuilds_only_what_changed(project: Path) -> None:
    """Full build: every stage once per trial; again: nothing; a touched capture: its chain + the library;
    a changed [kinematics]: kinematics, retarget, verify of every trial + the library, nothing before;
    a changed [library]: only the library. (One test: each make runs the real config stamps, ~1 s each.)"""
    first = make(project, "build-library")
    assert sorted(first) == sorted(chain(TRIALS[0]) + chain(TRIALS[1]) + ["library verified"])
    assert first[-1] == "library verified"
    assert make(project, "build-library") == []

    time.sleep(0.01)
    (project / "raw" / f"{TRIALS[1]}.csv.gz").touch()
    assert make(project, "build-library") == chain(TRIALS[1]) + ["library verified"]

    config = project / "configs" / "pipeline.toml"
    _edit_table(config, "kinematics", "test_only_key = 1  # make-graph test")
    again = make(project, "build-library")
    after = ("kinematics", "retarget", "verify")
    assert sorted(again) == sorted(chain(TRIALS[0], after) + chain(TRIALS[1], after) + ["library verified"])
    assert not any(c.startswith(("ingest", "clean")) for c in again)

    _edit_table(config, "library", "test_only_key = 2  # make-graph test")
    assert make(project, "build-library") == ["library verified"]


def test_second_build_and_clean_refused_while_a_build_holds_the_lock(project: Path) -> None:
    """While a build holds .walklib-build.lock (beside processed/, so deleting processed/ cannot split it), a
    second `make build-library` and `make clean` refuse at once with one message and run nothing."""
    import fcntl

    (project / "processed").mkdir()
    (project / "processed" / "keep.txt").write_text("x")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    with open(project / ".walklib-build.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        for target in ("build-library", "clean"):
            res = subprocess.run(["make", "--no-print-directory", target, f"WALKLIB={project / 'fake_walklib'}",
                                  f"INSTALLED={project / 'installed'}"], cwd=project, capture_output=True,
                                 text=True, env=env, timeout=60)
            assert res.returncode != 0
            assert "lock .walklib-build.lock" in res.stdout + res.stderr
    assert (project / "processed" / "keep.txt").exists()
    assert not (project / "log.txt").exists() or (project / "log.txt").read_text() == ""
