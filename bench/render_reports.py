"""Render every HTML report page in headless Chromium, as a user's browser would, and screenshot it.

Checks per page: the local images it links exist, Chromium renders it (exit 0, a screenshot), and the
screenshot is not blank (share of non-white pixels). Prints a table and writes the screenshots to
bench/out/screenshots/ for a person to look at.

Needs Debian's ``chromium`` (``apt-get install -y chromium``); without it the script says so and exits 0.

Run: ``.venv/bin/python bench/render_reports.py [reports/]``
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reports", nargs="?", type=Path, default=ROOT / "reports")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "screenshots")
    ap.add_argument("--height", type=int, default=4000, help="window height [px] (the page is cut there)")
    args = ap.parse_args()
    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        print("render_reports: no chromium on PATH (apt-get install -y chromium): skipped")
        return 0
    pages = sorted(args.reports.rglob("*.html"))
    if not pages:
        print(f"render_reports: no pages under {args.reports} (run `walklib report -o {args.reports}`)")
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    from PIL import Image  # matplotlib depends on pillow

    bad = 0
    print(f"{'page':40s} {'images':>7s} {'missing':>8s} {'render s':>9s} {'ink %':>6s}")
    for page in pages:
        text = page.read_text(encoding="utf-8")
        imgs = re.findall(r'<img src="([^"]+)"', text)
        missing = [s for s in imgs if not (page.parent / s).is_file()]
        shot = args.out / (page.relative_to(args.reports).as_posix().replace("/", "__") + ".png")
        with tempfile.TemporaryDirectory() as profile:
            t0 = time.perf_counter()
            r = subprocess.run([browser, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={shot}",
                                f"--window-size=1200,{args.height}", page.resolve().as_uri()],
                               capture_output=True, text=True, timeout=120, check=False)
            dt = time.perf_counter() - t0
        ink = float("nan")
        if r.returncode == 0 and shot.is_file():
            im = Image.open(shot).convert("L")
            hist = im.histogram()
            ink = 100.0 * (1 - sum(hist[250:]) / max(1, sum(hist)))
        ok = r.returncode == 0 and not missing and ink > 0.5
        bad += not ok
        print(f"{page.relative_to(args.reports).as_posix():40s} {len(imgs):7d} {len(missing):8d} {dt:9.2f} {ink:6.1f}"
              + ("" if ok else "  <-- check"))
        for m in missing:
            print(f"    missing image: {m}")
    print(f"screenshots in {args.out}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
