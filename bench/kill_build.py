"""Kill a library build with SIGKILL at random moments, re-run it, and check nothing was lost or half written.

On a temp copy of the project (the Makefile and configs/, code and venv reused from this checkout through
``BIN=... WALKLIB=... INSTALLED=...``) with a small raw/ of short synthetic captures (``walklib synth``):

1. a reference build, uninterrupted (``make build-library``), timed;
2. a second folder, where ``make build-library`` is started and its whole process group SIGKILLed at a
   random moment, ``--kills`` times (each kill notes which stage was running); after every kill every
   output file under processed/ (Parquet and JSON, not the hidden temp files) must be complete and
   readable;
3. the killed folder's build is then run to completion, and every Parquet/JSON output of it is compared
   (sha256) with the reference's: index.parquet and samples.parquet of the library must be identical (the
   other stage outputs too; this doubles as the two-clean-builds determinism check on one machine).

Prints how many kills were survived, what was lost (files that differ or are missing) and the figures.
Run: ``.venv/bin/python bench/kill_build.py [--kills 20] [--captures 2] [--seed 0] [--keep]``
(about 10-15 min on the shared 2-core machine). Writes bench/out/kill_build.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / ".venv" / "bin"
WALKLIB = VENV_BIN / "walklib"
STAGES = ("ingest", "clean", "kinematics", "retarget", "verify", "library", "config")


def sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def make_project(folder: Path, raw_src: Path, code: Path) -> None:
    """A minimal project: the Makefile and configs/ of the frozen clone ``code``, and raw/."""
    folder.mkdir(parents=True)
    shutil.copy2(code / "Makefile", folder / "Makefile")
    shutil.copytree(code / "configs", folder / "configs")
    shutil.copytree(raw_src, folder / "raw")


def freeze_code(dst: Path) -> Path:
    """A clone of this checkout's HEAD: both builds run its code (PYTHONPATH), so commits others make to the
    shared tree during the run change neither the code nor the code_version recorded in every output."""
    subprocess.run(["git", "clone", "-q", "--depth", "1", f"file://{ROOT}", str(dst)], check=True)
    os.environ["PYTHONPATH"] = str(dst)
    return dst


def make_cmd(folder: Path) -> list[str]:
    # INSTALLED points at an existing file newer than nothing we touch: make never re-installs
    return ["make", "--no-print-directory", "-C", str(folder), "build-library", f"BIN={VENV_BIN}",
            f"WALKLIB={WALKLIB}", f"INSTALLED={ROOT / 'pyproject.toml'}",
            f"CONFIG={folder / 'configs' / 'pipeline.toml'}"]


def running_stage(pgid: int) -> str:
    """Which walklib stage a process of the group is running (from /proc), or 'make' between stages."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if os.getpgid(int(d.name)) != pgid:
                continue
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ProcessLookupError):
            continue
        argv = [a.decode(errors="replace") for a in argv if a]
        if any(a.endswith("walklib") for a in argv[:2]):
            i = next(i for i, a in enumerate(argv) if a.endswith("walklib"))
            if i + 1 < len(argv):
                found.append(argv[i + 1])
    for s in STAGES:
        if s in found:
            return s
    return "make"


def outputs(folder: Path) -> list[Path]:
    """Every visible stage output under processed/ (temp files start with a dot and are skipped)."""
    proc = folder / "processed"
    if not proc.exists():
        return []
    out = []
    for p in sorted(proc.rglob("*")):
        rel = p.relative_to(proc)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        if p.suffix in (".parquet", ".json"):
            out.append(p)
    return out


def half_written(folder: Path) -> list[str]:
    """Output files that are not complete, readable Parquet/JSON."""
    import pyarrow.parquet as pq

    bad = []
    for p in outputs(folder):
        try:
            if p.suffix == ".parquet":
                pq.read_table(p)
            else:
                json.loads(p.read_text())
        except Exception as exc:  # noqa: BLE001 - any failure to read is what we look for
            bad.append(f"{p.relative_to(folder)}: {type(exc).__name__}: {exc}")
    return bad


def library_hashes(folder: Path) -> dict[str, str]:
    lib = folder / "processed" / "library"
    if not (lib / "index.parquet").is_file():
        return {}
    real = Path(os.path.realpath(lib))
    return {n: sha256(real / n) for n in ("index.parquet", "samples.parquet", "rejected.parquet")}


def all_hashes(folder: Path) -> dict[str, str]:
    """sha256 of every stage output (the library by its resolved files, not the version folder name)."""
    res = {}
    for p in outputs(folder):
        rel = p.relative_to(folder / "processed")
        if rel.parts[0].endswith(".versions"):
            continue
        res[str(rel)] = sha256(p)
    res.update({f"library/{k}": v for k, v in library_hashes(folder).items()})
    return res


def run_build(folder: Path, log: Path) -> tuple[int, float]:
    t0 = time.monotonic()
    with open(log, "ab") as fh:
        rc = subprocess.run(make_cmd(folder), stdout=fh, stderr=subprocess.STDOUT, check=False).returncode
    return rc, time.monotonic() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--captures", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate-hz", type=float, default=60.0)
    ap.add_argument("--max-delay-s", type=float, default=40.0,
                    help="latest kill moment [s] (also at most 35 %% of the reference build's time)")
    ap.add_argument("--keep", action="store_true", help="keep the temp folder")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="walklib-kill-"))
    report: dict = {"kills": [], "command": " ".join(sys.argv)}
    try:
        code = freeze_code(tmp / "code")
        head = subprocess.run(["git", "-C", str(code), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        report["code_commit"] = head
        raw = tmp / "raw"
        raw.mkdir()
        for k in range(args.captures):
            subprocess.run([str(WALKLIB), "synth", "-o", str(raw / f"walk{k}.csv.gz"), "--seed", str(k + 1),
                            "--rate-hz", str(args.rate_hz), "--speed-mps", f"{1.0 + 0.2 * k:.2f}",
                            "--occlusion", "none"], check=True, capture_output=True)
        for f in raw.glob("*.truth.*"):  # the Makefile takes every *.csv.gz; truth files are not captures
            f.rename(tmp / f.name)
        ref, killed = tmp / "ref", tmp / "killed"
        make_project(ref, raw, code)
        make_project(killed, raw, code)

        print(f"reference build ({args.captures} captures at {args.rate_hz:g} Hz) ...", flush=True)
        rc, t_ref = run_build(ref, tmp / "ref.log")
        print(f"  rc {rc}, {t_ref:.0f} s", flush=True)
        report.update(reference_rc=rc, reference_s=t_ref)
        if rc != 0:
            print((tmp / "ref.log").read_text()[-3000:])
            return 1
        ref_hashes = all_hashes(ref)

        survived = 0
        for i in range(args.kills):
            # kill moments spread over the whole remaining build: early (ingest) to late (verify, library)
            delay = rng.uniform(0.3, max(1.0, min(args.max_delay_s, t_ref * 0.35)))
            with open(tmp / "killed.log", "ab") as fh:
                proc = subprocess.Popen(make_cmd(killed), stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
                try:
                    proc.wait(timeout=delay)
                    stage, finished = "finished", True
                except subprocess.TimeoutExpired:
                    stage, finished = running_stage(proc.pid), False
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
                    time.sleep(0.2)  # let the killed children go
                    # any straggler of the group (a joblib worker) must not outlive the kill
                    try:
                        os.killpg(proc.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
            bad = half_written(killed)
            ok = not bad
            survived += ok
            rec = {"kill": i + 1, "after_s": round(delay, 2), "stage": stage, "outputs": len(outputs(killed)),
                   "half_written": bad}
            report["kills"].append(rec)
            print(f"kill {i + 1:2d} at {delay:5.1f} s during {stage:10s}: {len(outputs(killed)):3d} outputs, "
                  f"{'all readable' if ok else 'HALF WRITTEN: ' + '; '.join(bad)}", flush=True)
            if finished:
                # the build got through: start again from clean stage outputs of one stage, so later kills
                # still land in the middle of work (the library itself is kept: its swap is tested too)
                victim = rng.choice(["ingested", "tracks", "kinematics", "samples", "verified"])
                shutil.rmtree(killed / "processed" / victim, ignore_errors=True)
                rec["removed_for_next"] = victim
        print("final re-run ...", flush=True)
        rc, t_final = run_build(killed, tmp / "killed.log")
        got = all_hashes(killed)
        lost = sorted(k for k in ref_hashes if k not in got)
        differ = sorted(k for k in ref_hashes if k in got and got[k] != ref_hashes[k])
        extra = sorted(k for k in got if k not in ref_hashes)
        lib_same = library_hashes(killed) == library_hashes(ref) and bool(library_hashes(ref))
        stages = sorted({r["stage"] for r in report["kills"]})
        report.update(final_rc=rc, final_s=t_final, survived=survived, lost=lost, differ=differ, extra=extra,
                      library_identical=lib_same, stages_killed=stages, n_outputs=len(ref_hashes),
                      library=library_hashes(ref))
        print(f"\nkills survived: {survived}/{args.kills} (stages hit: {', '.join(stages)})")
        print(f"final re-run: rc {rc}, {t_final:.0f} s")
        print(f"library index.parquet + samples.parquet identical to the uninterrupted build's: {lib_same}")
        print(f"stage outputs compared: {len(ref_hashes)}; missing: {lost or 'none'}; differing: {differ or 'none'}; "
              f"extra: {extra or 'none'}")
        out = ROOT / "bench" / "out"
        out.mkdir(exist_ok=True)
        (out / "kill_build.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
        return 0 if (rc == 0 and survived == args.kills and lib_same and not lost and not differ) else 1
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
