"""Tests of the HTML reports: pages exist, images they link exist, numbers they show come from the artefacts."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from viz_data import build_tree, mini_robot

from pipeline import report
from pipeline.cli import main

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "pipeline.toml"


class _Page(HTMLParser):
    """Collects images, links and every table cell / number span with its attributes and text."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.links: list[str] = []
        self.cells: list[tuple[dict[str, str], str]] = []
        self._open: list[tuple[dict[str, str], list[str]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "img":
            self.images.append(a["src"])
        if tag == "a":
            self.links.append(a["href"])
        if tag in ("td", "span") and (tag == "td" or "data-src" in a):
            self._open.append((a, []))

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "span") and self._open and (tag == "td" or "data-src" in self._open[-1][0]):
            a, text = self._open.pop()
            self.cells.append((a, "".join(text).strip()))

    def handle_data(self, data: str) -> None:
        for _, text in self._open:
            text.append(data)


def _parse(path: Path) -> _Page:
    p = _Page()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def _walk(obj: object, parts: list[str]) -> object:
    for part in parts:
        part = part.replace("~1", "/").replace("~0", "~")
        obj = obj[int(part)] if isinstance(obj, list) else obj[part]  # type: ignore[index]
    return obj


def _resolve(root: Path, src: str) -> object:
    """The value a data-src points at, read independently of pipeline.report."""
    path, _, pointer = src.partition("#")
    f = root / path
    parts = [p for p in pointer.split("/") if p != ""]
    if f.suffix == ".json":
        return _walk(json.loads(f.read_text()), parts)
    if f.suffix == ".toml":
        return _walk(tomllib.loads(f.read_text()), parts)
    assert f.suffix == ".parquet", src
    table = pq.read_table(f)
    if parts[0] == "meta":
        return _walk(json.loads(table.schema.metadata[b"walklib"]), parts[1:])
    df = table.to_pandas()
    if parts[0] == "gaps":
        bad = df[f"{parts[1]}_fill"].to_numpy() != 0
        return int(np.sum(bad[1:] & ~bad[:-1]) + bad[0])
    assert parts[0] == "rows", src
    key, _, val = parts[1].partition("=")
    row = df.iloc[int(val)] if key == "index" else df[df[key].astype(str) == val].iloc[0]
    return row[parts[2]].item() if hasattr(row[parts[2]], "item") else row[parts[2]]


def _check_numbers(page: _Page, root: Path) -> int:
    """Every number shown in a table cell has a source, and equals the source's value (to display precision)."""
    checked = 0
    for attrs, text in page.cells:
        looks_numeric = text.replace(".", "", 1).replace("-", "", 1).isdigit()
        if "data-src" not in attrs:
            assert not looks_numeric, f"number {text!r} without a source"
            continue
        value = _resolve(root, attrs["data-src"])
        if text == "n/a":
            assert value is None or (isinstance(value, float) and math.isnan(value)), attrs
        elif text in ("yes", "no") and isinstance(value, (bool, np.bool_)):
            assert (text == "yes") == bool(value), attrs
        elif looks_numeric:
            shown = float(text)
            expected = float(value) * float(attrs.get("data-scale", 1.0))  # type: ignore[arg-type]
            assert math.isclose(shown, expected, rel_tol=1e-3, abs_tol=1e-9), (attrs, text, value)
        else:
            assert text == str(value), (attrs, text, value)
        checked += 1
    return checked


def _all_pages(out: Path) -> list[Path]:
    return sorted(out.rglob("*.html"))


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, report.Written]:
    """A fake project tree with every artefact, reported once (the figures take a few seconds)."""
    root = tmp_path_factory.mktemp("proj")
    build_tree(root)
    mini_robot(root / "robots")
    (root / "reports" / "recordings").mkdir(parents=True)
    (root / "reports" / "recordings" / "demo.trial.rrd").write_bytes(b"x")
    shutil.copy(CONFIG, root / "pipeline.toml")
    layout = report.Layout(out=root / "reports", processed=root / "processed", follow=root / "reports" / "follow",
                           recordings=root / "reports" / "recordings", robots=root / "robots",
                           config=root / "pipeline.toml", root=root)
    return root, report.write_reports(layout, report.ReportConfig(dpi=50))


def test_every_page_is_written(built: tuple[Path, report.Written]) -> None:
    """index, the trial, the library and the follow trial each get a page; nothing failed."""
    root, written = built
    out = root / "reports"
    assert written.warnings == []
    names = {p.relative_to(out).as_posix() for p in written.pages}
    assert names == {"index.html", "trials/demo.html", "library.html", "following/f1.html"}
    assert not list(out.rglob("*.tmp"))


def test_linked_images_and_pages_exist(built: tuple[Path, report.Written]) -> None:
    """Every <img> and every local link of every page points at an existing file."""
    root, _ = built
    for page in _all_pages(root / "reports"):
        parsed = _parse(page)
        text = page.read_text()
        for src in parsed.images + [h for h in parsed.links if "://" not in h]:
            if src.startswith("#"):
                assert f'id="{src[1:]}"' in text, f"{page.name}: anchor {src}"
            else:
                assert (page.parent / src).resolve().is_file(), f"{page.name}: {src}"
    trial = _parse(root / "reports" / "trials" / "demo.html")
    assert {Path(s).name for s in trial.images} == {"fig5_tracks.png", "fig6_sticks.png", "fig7_angles.png",
                                                    "sample_plan.png"}
    for png in (root / "reports").rglob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_numbers_come_from_the_artefacts(built: tuple[Path, report.Written]) -> None:
    """Each number a page shows resolves through its data-src to the same value in the artefact."""
    root, _ = built
    counts = {p.name: _check_numbers(_parse(p), root) for p in _all_pages(root / "reports")}
    assert counts["demo.html"] > 200 and counts["library.html"] > 20 and counts["f1.html"] > 8


def test_trial_page_content(built: tuple[Path, report.Written]) -> None:
    """The trial page's quality table counts the gaps of the tracks and quotes the fit table per joint."""
    root, _ = built
    page = _parse(root / "reports" / "trials" / "demo.html")
    by_src = {a["data-src"]: t for a, t in page.cells if "data-src" in a}
    assert by_src["processed/tracks/demo.parquet#gaps/knee_lat_r"] == "2"  # one linear fill, one NaN run
    assert by_src["processed/tracks/demo.parquet#gaps/hip_l"] == "1"
    assert by_src["processed/samples/demo.parquet#meta/fit/table/hip_pitch_l/sines/r2"] == "0.99"
    assert by_src["processed/samples/demo.parquet#meta/fit/summary/gaussian/sse"] == "2.4"
    assert by_src["processed/kinematics/demo.json#/speed_mps"] == "0.8"


def test_follow_page_beside_the_paper(built: tuple[Path, report.Written]) -> None:
    """The follow page shows the summary's errors next to the paper's 52/49 mm and 10 mm from the config."""
    root, _ = built
    page = _parse(root / "reports" / "following" / "f1.html")
    by_src = {a["data-src"]: t for a, t in page.cells if "data-src" in a}
    assert by_src["pipeline.toml#/report/paper_max_following_error_mm/0"] == "52"
    assert by_src["pipeline.toml#/report/paper_max_following_error_mm/1"] == "49"
    assert by_src["pipeline.toml#/report/paper_final_error_mm"] == "10"
    text = (root / "reports" / "following" / "f1.html").read_text()
    assert text.count("within</span>") == 2


def test_pages_say_what_is_missing(tmp_path: Path) -> None:
    """With kinematics JSON, sample, library and follow trials gone, pages are still written and name them."""
    build_tree(tmp_path)
    (tmp_path / "processed" / "kinematics" / "demo.json").unlink()
    (tmp_path / "processed" / "samples" / "demo.parquet").unlink()
    shutil.rmtree(tmp_path / "processed" / "library")
    shutil.rmtree(tmp_path / "reports" / "follow")
    layout = report.Layout(out=tmp_path / "reports", processed=tmp_path / "processed",
                           follow=tmp_path / "reports" / "follow", recordings=tmp_path / "reports" / "recordings",
                           robots=tmp_path / "robots", root=tmp_path)
    written = report.write_reports(layout, report.ReportConfig(dpi=40))
    assert written.warnings == []
    trial = (tmp_path / "reports" / "trials" / "demo.html").read_text()
    assert "Missing: the kinematics summary" in trial and "processed/kinematics/demo.json" in trial
    assert "Missing: the fit comparison" in trial and "processed/samples/demo.parquet" in trial
    lib = (tmp_path / "reports" / "library.html").read_text()
    assert "Missing: the library index" in lib and "processed/library/index.parquet" in lib
    index = (tmp_path / "reports" / "index.html").read_text()
    assert "Missing: follow trials" in index and "Missing: rerun recordings" in index
    for page in _all_pages(tmp_path / "reports"):
        _check_numbers(_parse(page), tmp_path)
    # deterministic: the same artefacts give the same bytes
    first = {p: p.read_bytes() for p in (tmp_path / "reports").rglob("*") if p.is_file()}
    report.write_reports(layout, report.ReportConfig(dpi=40))
    assert {p: p.read_bytes() for p in (tmp_path / "reports").rglob("*") if p.is_file()} == first


def test_cli_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`walklib report -o reports` writes reports/index.html linking the trial, library and follow pages;
    an unreadable artefact is named as such on its page."""
    build_tree(tmp_path, follow=True)
    for sub in ("ingested", "tracks", "kinematics", "samples"):  # keep the test light: few figures
        shutil.rmtree(tmp_path / "processed" / sub)
    (tmp_path / "processed" / "verified" / "demo.json").write_text("{not json")
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "pipeline.toml"
    cfg.write_text(CONFIG.read_text().replace("\ndpi = 110 ", "\ndpi = 40 "))
    assert "dpi = 40" in cfg.read_text()
    res = CliRunner().invoke(main, ["report", "-o", "reports", "--robots", "robots", "--config", str(cfg), "-j", "2"])
    assert res.exit_code == 0, res.output
    index = _parse(tmp_path / "reports" / "index.html")
    assert {"trials/demo.html", "library.html", "following/f1.html"} <= set(index.links)
    trial = (tmp_path / "reports" / "trials" / "demo.html").read_text()
    assert "Missing: the verification result" in trial and "unreadable" in trial


def test_cli_report_with_nothing_built(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Before any stage ran, `walklib report` still writes an index and a library page saying what is missing."""
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["report", "-o", "reports"])
    assert res.exit_code == 0, res.output
    index = (tmp_path / "reports" / "index.html").read_text()
    assert "Missing: trials" in index and "Missing: follow trials" in index
    assert "Missing: the library index" in (tmp_path / "reports" / "library.html").read_text()


def test_fill_runs_and_number_format() -> None:
    """Gap runs count filled and NaN stretches; numbers show 4 significant digits."""
    assert report.fill_runs(np.array([0, 1, 1, 0, -1, 0, 2])) == 3
    assert report.fill_runs(np.array([1, 0])) == 1 and report.fill_runs(np.zeros(3)) == 0
    assert report.fmt_number(0.123456) == "0.1235" and report.fmt_number(2.0) == "2"
    assert report.fmt_number(12345.678) == "12345.7" and report.fmt_number(1.5e-5) == "1.5e-05"
    assert report.fmt_number(0.99996) == "0.99996"  # an R^2 near 1 is not shown as 1


def test_gait_window_and_scaling() -> None:
    """The Fig. 6 stride is the heel-strike pair nearest mid-trial; Fig. 7 spans first to last heel strike;
    the scaled person is (p - origin) * k with the hip, mean and ankle ratios."""
    events = [{"side": "l", "kind": "heel_strike", "time_s": t} for t in (1.0, 2.2, 3.4, 4.6)]
    events += [{"side": "r", "kind": "toe_off", "time_s": 2.0}]
    time_s = np.linspace(0.0, 6.0, 61)
    assert report.gait_window({"events": events}, time_s) == (2.2, 3.4)
    assert report.gait_window({"events": events}, time_s, whole=True) == (1.0, 4.6)
    assert report.gait_window({"events": []}, time_s) is None
    kin = pd.DataFrame({f"{n}_{s}_{a}": [1.0] for n in ("hip_centre", "knee_centre", "ankle_centre", "sole")
                        for s in "lr" for a in "xyz"})
    ratios = {f"k_hip_{d}": 0.5 for d in ("forward", "lateral", "vertical")}
    ratios |= {f"k_ankle_{d}": 0.25 for d in ("forward", "lateral", "vertical")}
    chains = report.scaled_chains(kin, {"ratios": ratios, "origin_m": [0.0, 0.0, 0.0]})
    assert chains is not None
    np.testing.assert_allclose(chains[0][0, :, 0], [0.5, 0.375, 0.25, 0.25])
    assert report.scaled_chains(kin, {"ratios": {}}) is None


def test_report_config_rejects_bad_values(tmp_path: Path) -> None:
    """The [report] table is validated: a negative dpi names the key."""
    from pipeline.config import load_section
    from pipeline.errors import ConfigError

    p = tmp_path / "c.toml"
    p.write_text("[report]\ndpi = -1\n")
    with pytest.raises(ConfigError, match="report.dpi"):
        load_section(p, "report", report.ReportConfig)


def test_library_tables_match_parquet(built: tuple[Path, report.Written]) -> None:
    """The library page lists every index row and every rejected sample with its reason."""
    root, _ = built
    text = (root / "reports" / "library.html").read_text()
    index = pd.read_parquet(root / "processed" / "library" / "index.parquet")
    rejected = pd.read_parquet(root / "processed" / "library" / "rejected.parquet")
    for sid in index["sample_id"]:
        assert f"#rows/sample_id={sid}/speed_mps" in text
    for reason in rejected["reason"]:
        assert reason in text
