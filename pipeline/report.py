"""Static HTML reports with PNG plots: per trial, the library, each follow trial, and an index.

``walklib report -o reports/`` writes::

    reports/index.html                  links to everything below
    reports/trials/<t>.html             quality, Figs. 5-7, fit comparison, walking parameters, body
    reports/trials/<t>/*.png
    reports/library.html                coverage, sample table, rejected samples, verification metrics
    reports/library/*.png
    reports/following/<t>.html          the follow trial's error curve and its numbers beside the paper's
    reports/following/<t>/*.png

Every page is built from the artefacts alone and says which artefact is missing where one is. Every
number in a table is rendered by :func:`num`, which records where it came from (``data-src``: artefact
path relative to the project root, then ``#`` and a JSON pointer; ``meta/...`` for Parquet metadata,
``rows/<key>=<value>/<column>`` for a Parquet cell, ``gaps/<marker>`` for the count of filled or NaN
runs of ``<marker>_fill``) and the factor applied for display (``data-scale``). The tests resolve those
sources independently and compare. Files are written atomically (HTML and PNG).
"""

from __future__ import annotations

import html
import itertools
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.config import param
from pipeline.errors import WalklibError
from pipeline.io.artifacts import read_json, read_parquet, write_bytes_atomic

WALK_KEYS = (  # (person key in the kinematics JSON, robot key in the sample's params, label)
    ("step_length_m", "step_length_m", "step length [m]"),
    ("step_height_m", "step_height_m", "step height [m]"),
    ("stride_time_s", "period_s", "period [s]"),
    ("speed_mps", "speed_mps", "speed [m/s]"),
    ("cadence_steps_per_min", None, "cadence [steps/min]"),
    ("single_support_s", "single_support_s", "single support [s]"),
    ("double_support_s", "double_support_s", "double support [s]"),
    ("duty_ratio", "duty_ratio", "duty ratio tS/tD"),
)
BODY_KEYS = ("height_m", "leg_length_m", "thigh_length_m", "shank_length_m", "ankle_height_m", "hip_spacing_m",
             "ankle_spacing_m")
VERIFY_KEYS = ("max_tracking_error_deg", "rms_tracking_error_deg", "min_cop_margin_mm", "max_foot_slip_mm",
               "max_trunk_tilt_deg", "distance_walked_m", "planned_distance_m", "final_position_error_mm")
INDEX_SHOWN = ("sample_id", "source_trial", "robot_name", "step_length_m", "step_height_m", "period_s", "speed_mps",
               "duty_ratio", "height_m", "leg_length_m", "fit_family", "fit_r2_min", "fit_rmse_max_deg",
               "max_tracking_error_deg", "min_cop_margin_mm", "max_foot_slip_mm", "min_friction_passed", "duration_s")
FOLLOW_KEYS = ("max_following_error_mm", "final_error_mm", "rms_following_error_mm", "settling_time_s", "switches",
               "fell", "largest_transition_jump_deg", "transitions_inside_limits", "saturated")
DECISION_KEYS = ("time_s", "person_speed_mps", "person_step_length_m", "error_mm", "target_speed_mps",
                 "target_step_length_m", "target_period_s", "best", "s_ret", "s_prev", "chosen", "saturated")


@dataclass(frozen=True)
class ReportConfig:
    """``[report]`` of configs/pipeline.toml: how the reports look and the paper's figures they quote."""

    dpi: int = param(110, min=30, max=600, doc="PNG resolution [dots per inch]")
    figure_width_in: float = param(10.0, unit="in", min=3.0, max=30.0, doc="figure width")
    max_rate_hz: float = param(100.0, unit="Hz", min=1.0, max=10000.0, doc="plotted series decimated to this rate")
    fig5_marker: str = param("hip_l", doc="marker shown in Fig. 5 (the paper: a hip LED)")
    stick_figures: int = param(12, min=2, max=100, doc="stick figures per gait cycle in Fig. 6")
    paper_max_following_error_mm: tuple[float, ...] = param((52.0, 49.0), unit="mm", min=0.0,
                                                            doc="the paper's largest following errors")
    paper_final_error_mm: float = param(10.0, unit="mm", min=0.0, doc="the paper's error after following ends")
    max_table_rows: int = param(500, min=10, doc="rows shown of a long table (the library's samples)")


@dataclass(frozen=True)
class Layout:
    """Where the artefacts are and where the reports go. ``root`` is what ``data-src`` paths are relative to."""

    out: Path
    processed: Path = Path("processed")
    follow: Path = Path("reports/follow")
    recordings: Path = Path("reports/recordings")
    robots: Path = Path("configs/robots")
    config: Path | None = None
    root: Path = Path(".")

    def rel(self, p: Path) -> str:
        return Path(os.path.relpath(p, self.root)).as_posix()


# --------------------------------------------------------------------------------------------------
# HTML pieces

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:0 auto;max-width:1100px;padding:1em 2em;color:#222}
h1{font-size:1.6em;border-bottom:2px solid #357;padding-bottom:.2em}h2{font-size:1.25em;margin-top:1.6em;color:#246}
table{border-collapse:collapse;margin:.5em 0 1em;font-size:.88em}th,td{border:1px solid #ccc;padding:.25em .55em}
th{background:#eef2f7;text-align:left}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr:nth-child(even) td{background:#fafbfc}img{max-width:100%;border:1px solid #ddd;margin:.3em 0}
.missing{background:#fff4e5;border-left:4px solid #f90;padding:.4em .8em}.ok{color:#170}.bad{color:#b00;font-weight:600}
.scroll{overflow-x:auto;max-width:100%}td.long{min-width:22em}.toc{font-size:.9em;line-height:1.6}code{background:#f3f3f3;padding:0 .25em}nav a{margin-right:1em}.caption{color:#555;font-size:.9em;margin-top:0}
"""


def esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def fmt_number(v: float) -> str:
    """Display form of a number: 4 significant digits, no exponent for everyday magnitudes."""
    f = float(v)
    if f == int(f) and abs(f) < 1e9:
        return str(int(f))
    if 1e3 <= abs(f) < 1e9:
        return f"{f:.1f}"
    if 0.999 < abs(f) < 1.0:  # R^2 close to 1: four digits would round it to 1
        return f"{f:.6f}".rstrip("0")
    return f"{f:.4g}"


def num(value: Any, src: str, *, scale: float = 1.0) -> str:
    """A table cell for a number from an artefact: the display value plus where it came from."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return f'<td class="num na" data-src="{esc(src)}">n/a</td>'
    if isinstance(value, (bool, np.bool_)):
        return f'<td data-src="{esc(src)}">{"yes" if value else "no"}</td>'
    if not _is_number(value):
        long = ' class="long"' if len(str(value)) > 40 else ""
        return f'<td{long} data-src="{esc(src)}">{esc(value)}</td>'
    shown = fmt_number(float(value) * scale)
    extra = f' data-scale="{scale:g}"' if scale != 1.0 else ""
    return f'<td class="num" data-src="{esc(src)}"{extra}>{shown}</td>'


def num_at(mapping: Mapping[str, Any] | None, key: str, src: str, *, scale: float = 1.0) -> str:
    """``num(mapping[key])`` when the key is there; a plain "-" (no source) when it is not."""
    if not isinstance(mapping, Mapping) or key not in mapping:
        return text_cell("-")
    return num(mapping[key], src, scale=scale)


def num_span(value: Any, src: str, *, scale: float = 1.0) -> str:
    return num(value, src, scale=scale).replace("<td", "<span", 1).replace("</td>", "</span>")


def text_cell(x: Any) -> str:
    text = str(x)
    return f'<td class="long">{esc(text)}</td>' if len(text) > 40 else f"<td>{esc(text)}</td>"


def table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """An HTML table (scrolls sideways when wide); ``rows`` hold ready cells (``<td>...</td>``)."""
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(r) + "</tr>" for r in rows)
    return f'<div class="scroll"><table>\n<tr>{head}</tr>\n{body}\n</table></div>\n'


def missing(what: str, path: Path | str | None = None, why: str = "not found") -> str:
    where = f" (<code>{esc(path)}</code> {esc(why)})" if path is not None else ""
    return f'<p class="missing">Missing: {esc(what)}{where}.</p>\n'


def image(page_dir: Path, png: Path, alt: str, caption: str = "") -> str:
    rel = Path(os.path.relpath(png, page_dir)).as_posix()
    cap = f'<p class="caption">{esc(caption)}</p>' if caption else ""
    return f'<img src="{esc(rel)}" alt="{esc(alt)}">\n{cap}\n'


def link(page_dir: Path, target: Path, text: str) -> str:
    return f'<a href="{esc(Path(os.path.relpath(target, page_dir)).as_posix())}">{esc(text)}</a>'


def _with_contents(body: str) -> str:
    """Give every <h2> an id and put a list of links to them on top (when there are several)."""
    heads = re.findall(r"<h2>(.*?)</h2>", body)
    if len(heads) < 3:
        return body
    ids = [f"s{i}" for i in range(len(heads))]
    it = iter(ids)
    body = re.sub(r"<h2>", lambda _m: f'<h2 id="{next(it)}">', body)
    toc = " &middot; ".join(f'<a href="#{i}">{h}</a>' for i, h in zip(ids, heads, strict=True))
    return f'<p class="toc">{toc}</p>\n{body}'


def page(title: str, body: str, *, page_dir: Path, index: Path, nav_links: bool = True) -> str:
    body = _with_contents(body)
    nav = ""
    if nav_links:
        nav = f"<nav>{link(page_dir, index, 'index')}{link(page_dir, index.parent / 'library.html', 'library')}</nav>"
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{esc(title)}</title>"
            f"<style>{CSS}</style></head>\n<body>\n{nav}\n<h1>{esc(title)}</h1>\n{body}</body></html>\n")


# --------------------------------------------------------------------------------------------------
# artefact access


@dataclass
class Artefacts:
    """What exists for one trial (paths; frames read lazily)."""

    trial: str
    layout: Layout
    _cache: dict[str, Any] = field(default_factory=dict)

    def path(self, kind: str) -> Path:
        p, t = self.layout.processed, self.trial
        return {
            "ingested": p / "ingested" / f"{t}.parquet", "tracks": p / "tracks" / f"{t}.parquet",
            "qc": p / "tracks" / f"{t}.qc.json", "kinematics": p / "kinematics" / f"{t}.parquet",
            "kinematics_json": p / "kinematics" / f"{t}.json", "sample": p / "samples" / f"{t}.parquet",
            "verified": p / "verified" / f"{t}.json",
        }[kind]

    def get(self, kind: str) -> Any:
        """The artefact (JSON dict or (frame, meta)), or None when missing or unreadable."""
        if kind not in self._cache:
            p = self.path(kind)
            val = None
            if p.is_file():
                try:
                    val = read_json(p) if p.suffix == ".json" else read_parquet(p)
                except WalklibError as exc:
                    self._cache[f"{kind}:error"] = str(exc)
            self._cache[kind] = val
        return self._cache[kind]

    def why(self, kind: str) -> str:
        return "unreadable" if f"{kind}:error" in self._cache else "not found"


def trial_ids(layout: Layout) -> list[str]:
    """Every trial with any per-trial artefact (tracks, kinematics, sample, verified)."""
    from pipeline.io.artifacts import trial_id

    ids: set[str] = set()
    for sub, pat in (("tracks", "*.parquet"), ("kinematics", "*.parquet"), ("samples", "*.parquet"),
                     ("verified", "*.json"), ("ingested", "*.parquet")):
        folder = layout.processed / sub
        if folder.is_dir():
            for f in folder.glob(pat):
                try:
                    ids.add(trial_id(f))
                except WalklibError:
                    continue
    return sorted(ids)


def follow_ids(layout: Layout) -> list[str]:
    if not layout.follow.is_dir():
        return []
    return sorted(d.name for d in layout.follow.iterdir()
                  if d.is_dir() and ((d / "summary.json").is_file() or (d / "log.parquet").is_file()))


def qc_markers(qc: Mapping[str, Any]) -> tuple[dict[str, Mapping[str, Any]], str]:
    """Per-marker QC records and the JSON pointer prefix they live under (``/markers/`` or ``/``)."""
    if isinstance(qc.get("markers"), Mapping):
        return {k: v for k, v in qc["markers"].items() if isinstance(v, Mapping)}, "/markers/"
    return {k: v for k, v in qc.items() if isinstance(v, Mapping) and "missing_pct" in v}, "/"


def fill_runs(fill: np.ndarray) -> int:
    """Number of runs of non-measured samples (filled or left NaN) in a ``<m>_fill`` column: the gaps."""
    bad = np.asarray(fill) != 0
    return int(np.count_nonzero(np.diff(np.r_[0, bad.astype(np.int8)]) == 1))


def _pointer(*parts: Any) -> str:
    return "/" + "/".join(str(p).replace("~", "~0").replace("/", "~1") for p in parts)


# --------------------------------------------------------------------------------------------------
# robot geometry for Fig. 6


def gait_window(summary: Mapping[str, Any] | None, time_s: np.ndarray | None, *,
                whole: bool = False) -> tuple[float, float] | None:
    """A time window [s] of steady walking from the gait events: one stride between two heel strikes of the
    same foot nearest the middle of the trial, or (``whole``) the first to the last heel strike."""
    if not summary or time_s is None or not len(time_s):
        return None
    events = [e for e in summary.get("events") or [] if isinstance(e, Mapping) and e.get("kind") == "heel_strike"]
    best: tuple[float, float] | None = None
    mid = 0.5 * (float(time_s[0]) + float(time_s[-1]))
    for side in ("l", "r"):
        hs = sorted(float(e["time_s"]) for e in events if e.get("side") == side and _is_number(e.get("time_s")))
        if len(hs) < 2:
            continue
        if whole:
            cand = (hs[0], hs[-1])
            if best is None or cand[1] - cand[0] > best[1] - best[0]:
                best = cand
            continue
        pairs = list(itertools.pairwise(hs))
        cand = min(pairs, key=lambda p: abs(0.5 * (p[0] + p[1]) - mid))
        if best is None or abs(0.5 * sum(cand) - mid) < abs(0.5 * sum(best) - mid):
            best = cand
    return best


def scaled_chains(kin: pd.DataFrame, scaling: Mapping[str, Any] | None) -> list[np.ndarray] | None:
    """The person's hip-knee-ankle-sole chains scaled as the retarget stage scaled them (PAPER 3.1)."""
    from pipeline.plots import human_chains

    if not isinstance(scaling, Mapping) or not isinstance(scaling.get("ratios"), Mapping):
        return None
    r = scaling["ratios"]
    try:
        k_hip = np.array([float(r[f"k_hip_{d}"]) for d in ("forward", "lateral", "vertical")])
        k_ankle = np.array([float(r[f"k_ankle_{d}"]) for d in ("forward", "lateral", "vertical")])
    except (KeyError, TypeError, ValueError):
        return None
    origin = np.asarray(scaling.get("origin_m", (0.0, 0.0, 0.0)), dtype=float)
    ks = np.stack([k_hip, 0.5 * (k_hip + k_ankle), k_ankle, k_ankle])  # hip, knee, ankle, sole
    out = []
    for ch in human_chains(kin):
        if ch.shape[1] != 4:
            return None
        out.append((ch - origin) * ks[None])
    return out


def steady_start(sample: pd.DataFrame) -> float | None:
    """Time [s] of the sample's first steady row (None without phases or a steady part)."""
    if "phase" not in sample:
        return None
    steady = sample["phase"].astype(str).to_numpy() == "steady"
    return float(sample["time_s"].to_numpy()[steady][0]) if steady.any() else None


def robot_chains(sample: pd.DataFrame, meta: Mapping[str, Any], layout: Layout) -> tuple[list[np.ndarray] | None, dict[str, str]]:
    """Robot hip-knee-ankle-sole chains (N, 4, 3) [m] per side from the sample (URDF FK), and role -> joint.

    Returns (None, role map) when the robot's files cannot be found.
    """
    from pipeline import record

    robot = meta.get("robot") or {}
    urdf_name = robot.get("urdf") or (f"{robot.get('name')}.urdf" if robot.get("name") else None)
    toml_name = robot.get("toml") or (Path(urdf_name).with_suffix(".toml").name if urdf_name else None)
    roles: dict[str, str] = {}
    urdf = next((p for p in (Path(urdf_name), layout.robots / Path(urdf_name).name) if p.is_file()), None) if urdf_name else None
    toml = next((p for p in (Path(toml_name), layout.robots / Path(toml_name).name) if p.is_file()), None) if toml_name else None
    if toml is not None:
        with open(toml, "rb") as fh:
            roles = {str(k): str(v) for k, v in (tomllib.load(fh).get("joints") or {}).items()}
    if urdf is None:
        return None, roles
    import rerun.urdf as rru

    files = record.robot_files(urdf, toml)
    tree = rru.UrdfTree.from_file_path(urdf)
    n = len(sample)
    names = record.joint_columns(sample, tree)
    if not roles:
        roles = {j: j for j in names}
    angles = {j: sample[j].to_numpy(dtype=float) for j in names}
    poses = record.urdf_link_poses(tree, angles, n)
    soles = record.sole_positions(tree, files, angles, n) if files.soles else {}
    base = record.base_positions(sample, soles)
    if base is None:
        base = np.zeros((n, 3))
    child = {j.name: j.child_link for j in tree.joints()}
    chains = []
    for s in ("l", "r"):
        pts = []
        for role in ("hip_pitch", "knee_pitch", "ankle_pitch"):
            j = roles.get(f"{role}_{s}")
            if j in child and child[j] in poses:
                pts.append(poses[child[j]][:, :3, 3])
        if s in soles:
            pts.append(soles[s])
        if len(pts) < 2:
            return None, roles
        chains.append(np.stack(pts, axis=1) + base[:, None, :])
    return chains, roles


# --------------------------------------------------------------------------------------------------
# pages


@dataclass
class Written:
    """Files a report run wrote."""

    pages: list[Path] = field(default_factory=list)
    images: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _save(fig: Any, png: Path, cfg: ReportConfig, written: Written) -> None:
    from pipeline.plots import save_png

    save_png(fig, png, dpi=cfg.dpi)
    written.images.append(png)


def _write_page(path: Path, text: str, written: Written) -> None:
    write_bytes_atomic(text.encode("utf-8"), path)
    path.chmod(0o644)
    written.pages.append(path)


def trial_page(tid: str, layout: Layout, cfg: ReportConfig, written: Written) -> Path:
    """Write ``trials/<tid>.html`` and its figures."""
    from pipeline import plots, record

    a = Artefacts(tid, layout)
    page_dir = layout.out / "trials"
    fig_dir = page_dir / tid
    out = page_dir / f"{tid}.html"
    w = cfg.figure_width_in
    body = []

    recs = [(k, layout.recordings / f"{tid}.{k}.rrd") for k in ("trial", "sample")]
    recs = [(k, p) for k, p in recs if p.is_file()]
    if recs:
        body.append("<p>Recordings: " + ", ".join(f"<code>rerun {esc(layout.rel(p))}</code>" for _, p in recs) + "</p>")

    # --- what the stages said
    qc = a.get("qc")
    tracks = a.get("tracks")
    kj = a.get("kinematics_json")
    sample = a.get("sample")
    smeta = sample[1] if sample else {}
    warned = warnings_list([("ingest/clean", (tracks[1] if tracks else {}).get("warnings")),
                            ("kinematics", (kj or {}).get("warnings")), ("retarget", smeta.get("warnings"))])
    if warned:
        body.append("<h2>Warnings</h2>" + warned)

    # --- quality
    body.append("<h2>Data quality</h2>")
    if qc is None:
        body.append(missing("the clean stage's quality report", layout.rel(a.path("qc")), a.why("qc")))
    else:
        src = layout.rel(a.path("qc"))
        markers, prefix = qc_markers(qc)
        tr_src = layout.rel(a.path("tracks"))
        rows = []
        for m, rec in markers.items():
            filled = rec.get("filled_pct") if isinstance(rec.get("filled_pct"), Mapping) else {}
            methods = [k for k, v in filled.items() if _is_number(v) and v > 0]
            gaps_cell = text_cell("?")
            p = prefix + m.replace("~", "~0").replace("/", "~1")
            if _is_number(rec.get("n_gaps")):
                gaps_cell = num(rec["n_gaps"], f"{src}#{p}/n_gaps")
            elif tracks is not None and f"{m}_fill" in tracks[0]:
                gaps_cell = num(fill_runs(tracks[0][f"{m}_fill"].to_numpy()), f"{tr_src}#gaps/{m}")
            rows.append([text_cell(m), gaps_cell, num_at(rec, "missing_pct", f"{src}#{p}/missing_pct")]
                        + [num_at(filled, k, f"{src}#{p}/filled_pct/{k}") for k in ("linear", "pchip", "rigid")]
                        + [text_cell(", ".join(methods) or "-"),
                           num_at(rec, "longest_gap_s", f"{src}#{p}/longest_gap_s"),
                           num_at(rec, "left_nan_pct", f"{src}#{p}/left_nan_pct"),
                           num_at(rec, "spikes_removed", f"{src}#{p}/spikes_removed")])
        body.append(table(["marker", "gaps", "missing %", "filled linear %", "filled pchip %", "filled rigid %",
                           "method", "longest gap [s]", "left NaN %", "spikes removed"], rows))
        totals = {k: v for k, v in qc.items() if _is_number(v)}
        if isinstance(qc.get("totals"), Mapping):
            totals |= {f"totals/{k}": v for k, v in qc["totals"].items() if _is_number(v)}
        if totals:
            body.append("<p>Trial totals:</p>" + table(["quantity", "value"],
                        [[text_cell(k), num(v, f"{src}#/{k}")] for k, v in sorted(totals.items())]))

    # --- Fig. 5
    body.append("<h2>Raw vs cleaned marker track (Fig. 5)</h2>")
    if tracks is None:
        body.append(missing("cleaned marker tracks", layout.rel(a.path("tracks")), a.why("tracks")))
    else:
        tdf, tmeta = tracks
        names = record.marker_names(tdf, tmeta)
        marker = cfg.fig5_marker if cfg.fig5_marker in names else None
        fills = {m: int((tdf[f"{m}_fill"] > 0).sum()) for m in names if f"{m}_fill" in tdf}
        if marker is None or fills.get(marker, 0) == 0:
            best = max(fills, key=lambda m: fills[m], default=None) if fills else None
            if best is not None and fills[best] > 0:
                marker = best
            elif marker is None and names:
                marker = names[0]
        if marker is None:
            body.append(missing("markers in the tracks", layout.rel(a.path("tracks")), "has none"))
        else:
            raw = a.get("ingested")
            png = fig_dir / "fig5_tracks.png"
            _save(plots.marker_tracks(raw[0] if raw else None, tdf, marker, width_in=w, max_rate_hz=cfg.max_rate_hz),
                  png, cfg, written)
            note = "" if raw else " (no ingested tracks: raw samples not shown)"
            body.append(image(page_dir, png, f"Fig. 5 {marker}",
                              f"Marker {marker}: grey dots raw, blue cleaned, shading = filled by method{note}."))
            if raw is None:
                body.append(missing("the raw (ingested) tracks", layout.rel(a.path("ingested")), a.why("ingested")))

    # --- walking parameters and body
    body.append("<h2>Walking parameters</h2>")
    if kj is None:
        body.append(missing("the kinematics summary", layout.rel(a.path("kinematics_json")), a.why("kinematics_json")))
    if kj is not None or sample is not None:
        ksrc, ssrc = layout.rel(a.path("kinematics_json")), layout.rel(a.path("sample"))
        params = smeta.get("params") or {}
        trust = (kj or {}).get("trust") or {}
        spread = (kj or {}).get("spread") or {}
        rows = []
        for hk, rk, label in WALK_KEYS:
            t = trust.get(hk, "")
            rows.append([text_cell(label),
                         num_at(kj, hk, f"{ksrc}#/{hk}"),
                         num(spread.get(hk), f"{ksrc}#/spread/{hk}") if hk in spread else text_cell(""),
                         text_cell("yes" if t is True else (t or "")),
                         num_at(params, rk, f"{ssrc}#meta/params/{rk}") if rk and sample is not None else text_cell("-")])
        body.append(table(["parameter", "person", "spread", "trusted", "robot sample"], rows))
        if sample is None:
            body.append(missing("the robot sample", ssrc, a.why("sample")))
    body.append("<h2>Body geometry</h2>")
    bd = (kj or {}).get("body") if kj else None
    if not isinstance(bd, Mapping):
        body.append(missing("body geometry (kinematics JSON body)", layout.rel(a.path("kinematics_json")), a.why("kinematics_json") if kj is None else "has no body"))
    else:
        ksrc = layout.rel(a.path("kinematics_json"))
        keys = [k for k in BODY_KEYS if k in bd] + sorted(k for k in bd if k not in BODY_KEYS and _is_number(bd[k]))
        body.append(table(["quantity", "person"], [[text_cell(k), num(bd[k], f"{ksrc}#/body/{k}")] for k in keys]))
    if kj is not None and isinstance(kj.get("methods"), Mapping):
        rows = flat_rows(kj["methods"], f"{layout.rel(a.path('kinematics_json'))}#/methods")
        if rows:
            body.append("<details><summary>How the kinematics stage got them (methods)</summary>"
                        + table(["part", "method"], rows) + "</details>")

    # --- Figs. 6 and 7
    kin = a.get("kinematics")
    hp = (kj or {}).get("stride_time_s") if kj else None
    rp = (smeta.get("params") or {}).get("period_s")
    chains, roles = (robot_chains(sample[0], smeta, layout) if sample is not None else (None, {}))
    window = gait_window(kj, kin[0]["time_s"].to_numpy(dtype=float) if kin else None)
    body.append("<h2>Stick figures before and after scaling (Fig. 6)</h2>")
    if kin is None:
        body.append(missing("the kinematics (joint centres)", layout.rel(a.path("kinematics")), a.why("kinematics")))
    else:
        png = fig_dir / "fig6_sticks.png"
        scaled = scaled_chains(kin[0], smeta.get("scaling")) if sample else None
        _save(plots.stick_figures(kin[0], chains, robot_time_s=sample[0]["time_s"].to_numpy() if chains else None,
                                  scaled_chains=scaled,
                                  human_period_s=hp, robot_period_s=rp, n_figures=cfg.stick_figures, width_in=w,
                                  human_window_s=window, robot_steady_start_s=steady_start(sample[0]) if sample else None),
              png, cfg, written)
        body.append(image(page_dir, png, "Fig. 6", "Sagittal stick figures over one gait cycle: the person's joint "
                          "centres; the same scaled by the sample's k_ij about its origin (hip ratios on the hips, "
                          "ankle ratios on ankles and soles, their mean on the knees); and the robot's (URDF forward "
                          "kinematics of the sample on its planned pelvis)."))
        if sample is None:
            body.append(missing("the robot sample (after scaling)", layout.rel(a.path("sample")), a.why("sample")))
        elif chains is None:
            body.append(missing("the robot's URDF for the sample", layout.robots, "has no matching file"))
    body.append("<h2>Person vs robot joint angles (Fig. 7)</h2>")
    if kin is None:
        body.append(missing("the kinematics (joint angles)", layout.rel(a.path("kinematics")), a.why("kinematics")))
    else:
        png = fig_dir / "fig7_angles.png"
        jm = {r: j for r, j in roles.items()} if roles else {c: c for c in (sample[0].columns if sample else [])}
        walk = gait_window(kj, kin[0]["time_s"].to_numpy(dtype=float), whole=True)
        _save(plots.joint_angles(kin[0], sample[0] if sample else None, jm, human_period_s=hp, robot_period_s=rp,
                                 width_in=w, human_window_s=walk), png, cfg, written)
        body.append(image(page_dir, png, "Fig. 7", "Left leg; each curve against its own gait cycles "
                          "(person: first to last heel strike; robot: the steady part of the sample)."))

    # --- fit comparison
    body.append("<h2>Fit comparison</h2>")
    fit = smeta.get("fit") if sample else None
    if not isinstance(fit, Mapping) or not fit:
        body.append(missing("the fit comparison (sample metadata fit)", layout.rel(a.path("sample")),
                            a.why("sample") if sample is None else "has no fit"))
    else:
        body.append(fit_table(fit, layout.rel(a.path("sample")), joint_order=list(sample[0].columns)))

    # --- the sample's plan, its own checks and its verification
    body.append("<h2>Robot sample and its verification</h2>")
    ver = a.get("verified")
    if isinstance(smeta.get("checks"), Mapping) and smeta["checks"]:
        ssrc = layout.rel(a.path("sample"))
        rows = flat_rows(smeta["checks"], f"{ssrc}#meta/checks", depth=1)
        if rows:
            body.append("<p>The retarget stage's checks on the final trajectory:</p>"
                        + table(["check", "value"], rows))
    if sample is not None:
        png = fig_dir / "sample_plan.png"
        _save(plots.sample_plan(sample[0], record.cop_trace(ver), width_in=w), png, cfg, written)
        body.append(image(page_dir, png, "sample plan", "Planned CoM and ZMP against the soles"
                          + ("; pink: the CoP measured in the verification run." if record.cop_trace(ver) is not None
                             else "; the verify JSON has no CoP trace.")))
    else:
        body.append(missing("the robot sample", layout.rel(a.path("sample")), a.why("sample")))
    if ver is None:
        body.append(missing("the verification result", layout.rel(a.path("verified")), a.why("verified")))
    else:
        body.append(verification_table(ver, layout.rel(a.path("verified"))))

    text = page(f"Trial {tid}", "\n".join(body), page_dir=page_dir, index=layout.out / "index.html")
    _write_page(out, text, written)
    return out


def fit_table(fit: Mapping[str, Any], src: str, *, joint_order: Sequence[str] = ()) -> str:
    """The fit comparison (PAPER 3.4): SSE, R^2, RMSE per joint and family, the overall summary, the choice.

    Reads ``fit.table.<joint>.<family>`` (+ ``fit.summary.<family>``, ``chosen``, ``stored``,
    ``fallback_reason``) or the flat ``fit.<joint>.<family>`` layout.
    """
    per_joint = fit.get("table") if isinstance(fit.get("table"), Mapping) else fit
    base = "meta/fit/table" if "table" in fit and isinstance(fit["table"], Mapping) else "meta/fit"
    joints = [j for j, v in per_joint.items() if isinstance(v, Mapping)
              and any(isinstance(x, Mapping) for x in v.values())]
    order = {c: i for i, c in enumerate(joint_order)}
    joints.sort(key=lambda j: (order.get(j, len(order)), j))
    fams: list[str] = []
    for j in joints:
        fams += [f for f, v in per_joint[j].items() if isinstance(v, Mapping) and f not in fams]
    chosen = fit.get("chosen")
    rows = []
    for j in joints:
        rec_ = per_joint[j]
        cells = [text_cell(j)]
        for f in fams:
            st = rec_.get(f) if isinstance(rec_.get(f), Mapping) else {}
            cells += [num(st.get(q), f"{src}#{base}/{j}/{f}/{q}") for q in ("sse", "r2", "rmse")]
        cells.append(text_cell(rec_.get("chosen", chosen or "")))
        rows.append(cells)
    summary = fit.get("summary") if isinstance(fit.get("summary"), Mapping) else None
    if summary:
        cells = ["<td><b>all joints</b></td>"]
        for f in fams:
            st = summary.get(f) if isinstance(summary.get(f), Mapping) else {}
            cells += [num(st.get(q), f"{src}#meta/fit/summary/{f}/{q}") for q in ("sse", "r2", "rmse")]
        cells.append(text_cell(chosen or ""))
        rows.append(cells)
    header = ["joint"] + [f"{f} {q}" for f in fams for q in ("SSE", "R²", "RMSE [rad]")] + ["chosen"]
    out = table(header, rows)
    notes = []
    if _is_number(fit.get("n_terms")):
        notes.append(f"terms per fit: {num_span(fit['n_terms'], f'{src}#meta/fit/n_terms')}")
    if fit.get("stored"):
        notes.append(f"stored trajectory: {esc(fit['stored'])}")
    if fit.get("fallback_reason"):
        notes.append(f"why: {esc(fit['fallback_reason'])}")
    if notes:
        out += "<p>" + "; ".join(notes) + "</p>\n"
    return out


def flat_rows(obj: Mapping[str, Any], src: str, *, depth: int = 2, prefix: str = "") -> list[list[str]]:
    """(key path, value) rows of a nested mapping's scalars (numbers with their source), ``depth`` levels deep."""
    rows: list[list[str]] = []
    for k in sorted(obj):
        v = obj[k]
        key = f"{prefix}{k}"
        ptr = f"{src}/{str(k).replace('~', '~0').replace('/', '~1')}"
        if isinstance(v, Mapping):
            if depth > 1:
                rows += flat_rows(v, ptr, depth=depth - 1, prefix=f"{key}/")
        elif isinstance(v, list):
            if v and all(isinstance(x, str) for x in v):
                rows.append([text_cell(key), text_cell("; ".join(v))])
        elif v is None or isinstance(v, (str, bool, np.bool_)) or _is_number(v):
            rows.append([text_cell(key), num(v, ptr)])
    return rows


def warnings_list(sources: Sequence[tuple[str, Any]]) -> str:
    """The stages' warnings about this trial, as a list naming the stage (empty string when none)."""
    items = [(stage, str(w)) for stage, ws in sources if isinstance(ws, list) for w in ws]
    if not items:
        return ""
    return "<ul>" + "".join(f"<li><b>{esc(stage)}</b>: {esc(w)}</li>" for stage, w in items) + "</ul>\n"


def verification_table(ver: Mapping[str, Any], src: str) -> str:
    """The verify JSON's verdict and metrics, overall and per friction value."""
    fr = ver.get("by_friction") if isinstance(ver.get("by_friction"), Mapping) else {}
    cols = ["overall"] + [f"friction {k}" for k in fr]
    rows = []
    keys = ["passed", "fell", "reason", *VERIFY_KEYS]
    keys += sorted(k for k, v in ver.items() if k not in keys and _is_number(v))
    for key in keys:
        cells = [text_cell(key), num(ver.get(key), f"{src}#/{key}") if key in ver else text_cell("-")]
        for k, rec in fr.items():
            cells.append(num(rec.get(key), f"{src}#/by_friction/{k}/{key}") if isinstance(rec, Mapping) and key in rec
                         else text_cell("-"))
        rows.append(cells)
    return table(["metric", *cols], rows)


def library_page(layout: Layout, cfg: ReportConfig, written: Written, trials: Sequence[str] = ()) -> Path:
    """Write ``library.html``: coverage, sample table, rejected samples and why, verification metrics."""
    from pipeline import plots

    page_dir = layout.out
    fig_dir = layout.out / "library"
    out = layout.out / "library.html"
    lib = layout.processed / "library"
    lib_real = Path(os.path.realpath(lib)) if lib.exists() else lib  # read one version (the link may swap)
    body = []

    def read(name: str) -> tuple[pd.DataFrame | None, str]:
        p = lib_real / name
        src = layout.rel(lib / name)
        if not p.is_file():
            return None, src
        try:
            return read_parquet(p)[0], src
        except WalklibError:
            return None, src

    index, isrc = read("index.parquet")
    body.append("<h2>Coverage of speed, step length and period</h2>")
    if index is None:
        body.append(missing("the library index", layout.rel(lib / "index.parquet")))
    else:
        png = fig_dir / "coverage.png"
        _save(plots.coverage(index, width_in=cfg.figure_width_in), png, cfg, written)
        body.append(image(page_dir, png, "coverage", "One point per accepted sample (robot walking parameters)."))
        body.append("<h2>Samples</h2>")
        cols = [c for c in INDEX_SHOWN if c in index.columns]
        rows = []
        if len(index) > cfg.max_table_rows:
            body.append(f"<p>The first {cfg.max_table_rows} of {len(index)} samples (the whole table is "
                        f"<code>{esc(isrc)}</code>).</p>")
        for _, r in index.head(cfg.max_table_rows).iterrows():
            sid = str(r.get("sample_id", ""))
            cells = []
            for c in cols:
                v = r[c]
                if c == "sample_id":
                    tp = layout.out / "trials" / f"{sid}.html"
                    cells.append(f"<td>{link(page_dir, tp, sid)}</td>" if sid in trials else text_cell(sid))
                elif _is_number(v):
                    cells.append(num(v, f"{isrc}#rows/sample_id={sid}/{c}"))
                else:
                    cells.append(text_cell(v))
            rows.append(cells)
        body.append(table(cols, rows))
    body.append("<h2>Rejected samples</h2>")
    rej, rsrc = read("rejected.parquet")
    if rej is None:
        body.append(missing("the rejected samples table", layout.rel(lib / "rejected.parquet")))
    elif rej.empty:
        body.append("<p>No sample was rejected.</p>")
    else:
        cols = [c for c in ("sample_id", "source_trial", "reason") if c in rej] + \
            [c for c in rej.columns if c not in ("sample_id", "source_trial", "reason")]
        rows = []
        for _, r in rej.iterrows():
            sid = str(r.get("sample_id", ""))
            rows.append([f"<td>{link(page_dir, layout.out / 'trials' / f'{sid}.html', sid)}</td>"
                         if c == "sample_id" and sid in trials else
                         num(r[c], f"{rsrc}#rows/sample_id={sid}/{c}") if _is_number(r[c]) else text_cell(r[c])
                         for c in cols])
        body.append(table(cols, rows))

    body.append("<h2>Verification metrics</h2>")
    vdir = layout.processed / "verified"
    vfiles = sorted(vdir.glob("*.json")) if vdir.is_dir() else []
    if index is not None:
        metrics = [m for m in VERIFY_KEYS if m in index.columns]
        if metrics and len(index):
            png = fig_dir / "verification.png"
            _save(plots.verification_metrics(index, metrics, width_in=cfg.figure_width_in), png, cfg, written)
            body.append(image(page_dir, png, "verification metrics", "From the library index (accepted samples)."))
    if not vfiles:
        body.append(missing("verification results", layout.rel(vdir)))
    else:
        keys = ("passed", "fell", "reason", *VERIFY_KEYS)
        rows = []
        for f in vfiles:
            try:
                v = read_json(f)
            except WalklibError:
                rows.append([text_cell(f.stem)] + [text_cell("unreadable")] * len(keys))
                continue
            src = layout.rel(f)
            name = (f"<td>{link(page_dir, layout.out / 'trials' / f'{f.stem}.html', f.stem)}</td>"
                    if f.stem in trials else text_cell(f.stem))
            rows.append([name] + [num(v.get(k), f"{src}#/{k}") if k in v else text_cell("-") for k in keys])
        body.append("<p>Every verified sample (accepted or not):</p>" + table(["sample", *keys], rows))

    text = page("Walking-sample library", "\n".join(body), page_dir=page_dir, index=layout.out / "index.html")
    _write_page(out, text, written)
    return out


def follow_page(fid: str, layout: Layout, cfg: ReportConfig, written: Written) -> Path:
    """Write ``following/<fid>.html``: the error curve and the summary beside the paper's numbers."""
    from pipeline import plots

    page_dir = layout.out / "following"
    fig_dir = page_dir / fid
    out = page_dir / f"{fid}.html"
    folder = layout.follow / fid
    body = []
    rec = layout.recordings / f"{fid}.follow.rrd"
    if rec.is_file():
        body.append(f"<p>Recording: <code>rerun {esc(layout.rel(rec))}</code></p>")
    sp = folder / "summary.json"
    summary = None
    if sp.is_file():
        try:
            summary = read_json(sp)
        except WalklibError:
            summary = None
    body.append("<h2>Numbers beside the paper's</h2>")
    csrc = layout.rel(layout.config) if layout.config else "config"
    paper_max = " / ".join(num_span(v, f"{csrc}#/report/paper_max_following_error_mm/{i}")
                           for i, v in enumerate(cfg.paper_max_following_error_mm))
    paper_final = "within &plusmn;" + num_span(cfg.paper_final_error_mm, f"{csrc}#/report/paper_final_error_mm")
    if summary is None:
        body.append(missing("the follow summary", layout.rel(sp), "not found or unreadable"))
    else:
        src = layout.rel(sp)
        worst = max(cfg.paper_max_following_error_mm) if cfg.paper_max_following_error_mm else math.inf
        rows = []
        for k in FOLLOW_KEYS + tuple(k for k in summary if k not in FOLLOW_KEYS and k not in ("provenance", "trial")
                                     and (_is_number(summary[k]) or isinstance(summary[k], (bool, str)))):
            v = summary.get(k)
            ref, verdict = "", ""
            if k == "max_following_error_mm":
                ref = paper_max
                if _is_number(v):
                    verdict = '<span class="ok">within</span>' if abs(v) <= worst else '<span class="bad">above</span>'
            elif k == "final_error_mm":
                ref = paper_final
                if _is_number(v):
                    verdict = ('<span class="ok">within</span>' if abs(v) <= cfg.paper_final_error_mm
                               else '<span class="bad">outside</span>')
            elif k == "fell":
                ref = "no (the robot walked)"
            rows.append([text_cell(k), num(v, f"{src}#/{k}") if k in summary else text_cell("-"),
                         f"<td>{ref}</td>", f"<td>{verdict}</td>"])
        body.append(table(["quantity", "ours", "paper", "ours vs paper"], rows))
        decisions = [d for d in summary.get("decisions") or [] if isinstance(d, Mapping)]
        if decisions:
            keys = [k for k in DECISION_KEYS if any(k in d for d in decisions)]
            rows = [[num_at(d, k, f"{src}#/decisions/{i}/{k}") for k in keys] for i, d in enumerate(decisions)]
            body.append("<h2>Decisions (once per gait cycle)</h2>" + table(keys, rows))
    body.append("<h2>Following error (Figs. 15, 16)</h2>")
    lp = folder / "log.parquet"
    log = None
    if lp.is_file():
        try:
            log = read_parquet(lp)[0]
        except WalklibError:
            log = None
    if log is None:
        body.append(missing("the follow log", layout.rel(lp), "not found or unreadable"))
    else:
        png = fig_dir / "error.png"
        _save(plots.follow_error(log, paper_max_mm=cfg.paper_max_following_error_mm,
                                 paper_final_mm=cfg.paper_final_error_mm, width_in=cfg.figure_width_in,
                                 max_rate_hz=cfg.max_rate_hz), png, cfg, written)
        body.append(image(page_dir, png, "following error", "Dashed: the paper's largest errors; green band: "
                          "the paper's final error; purple lines: sample switches."))
        if "sample_id" in log:
            from pipeline.record import sample_ids

            sid = sample_ids(log)
            t = log["time_s"].to_numpy(dtype=float)
            change = [i for i in np.flatnonzero(np.r_[True, sid[1:] != sid[:-1]]) if sid[i]]
            rows = [[num(t[i], f"{layout.rel(lp)}#rows/index={i}/time_s"), text_cell(sid[i])] for i in change]
            body.append("<p>Samples followed:</p>" + table(["from time [s]", "sample"], rows))
    theirs = folder / "error.png"
    if theirs.is_file():
        body.append("<h2>The follow stage's own figure</h2>" + image(page_dir, theirs, "error.png (follow stage)"))
    text = page(f"Follow trial {fid}", "\n".join(body), page_dir=page_dir, index=layout.out / "index.html")
    _write_page(out, text, written)
    return out


def index_page(trials: Sequence[str], follows: Sequence[str], layout: Layout, written: Written) -> Path:
    """Write ``index.html`` linking every page and listing the recordings."""
    out = layout.out / "index.html"
    page_dir = layout.out
    body = ["<h2>Trials</h2>"]
    if not trials:
        body.append(missing("trials", layout.rel(layout.processed), "has no per-trial artefacts"))
    else:
        kinds = ("tracks", "kinematics", "sample", "verified")
        rows = []
        for t in trials:
            a = Artefacts(t, layout)
            cells = [f"<td>{link(page_dir, layout.out / 'trials' / f'{t}.html', t)}</td>"]
            cells += [text_cell("yes" if a.path(k).is_file() else "missing") for k in kinds]
            v = a.get("verified")
            cells.append(text_cell("-" if v is None else ("passed" if v.get("passed") else "rejected")))
            kj = a.get("kinematics_json")
            ksrc = layout.rel(a.path("kinematics_json"))
            cells += [num_at(kj, "speed_mps", f"{ksrc}#/speed_mps"), num_at(kj, "step_length_m", f"{ksrc}#/step_length_m")]
            params = (a.get("sample") or (None, {}))[1].get("params") if a.path("sample").is_file() else None
            ssrc = layout.rel(a.path("sample"))
            cells += [num_at(params, "speed_mps", f"{ssrc}#meta/params/speed_mps"),
                      num_at(params, "step_length_m", f"{ssrc}#meta/params/step_length_m")]
            rows.append(cells)
        body.append(table(["trial", "tracks", "kinematics", "sample", "verified", "verdict", "person speed [m/s]",
                           "person step [m]", "robot speed [m/s]", "robot step [m]"], rows))
    body.append("<h2>Library</h2>")
    body.append(f"<p>{link(page_dir, layout.out / 'library.html', 'The walking-sample library')}</p>")
    body.append("<h2>Follow trials</h2>")
    if not follows:
        body.append(missing("follow trials", layout.rel(layout.follow), "has none yet"))
    else:
        rows = []
        for f in follows:
            sp = layout.follow / f / "summary.json"
            try:
                summ = read_json(sp) if sp.is_file() else None
            except WalklibError:
                summ = None
            src = layout.rel(sp)
            rows.append([f"<td>{link(page_dir, layout.out / 'following' / f'{f}.html', f)}</td>"]
                        + [num_at(summ, k, f"{src}#/{k}") for k in ("max_following_error_mm", "final_error_mm",
                                                                     "switches", "fell", "saturated")])
        body.append(table(["follow trial", "max error [mm]", "final error [mm]", "switches", "fell", "saturated"], rows))
    body.append("<h2>Recordings</h2>")
    rrds = sorted(layout.recordings.glob("*.rrd")) if layout.recordings.is_dir() else []
    if not rrds:
        body.append(missing("rerun recordings", layout.rel(layout.recordings), "has none (make recordings)"))
    else:
        body.append("<p>Open one with <code>rerun &lt;file&gt;</code>:</p><ul>"
                    + "".join(f"<li><code>rerun {esc(layout.rel(p))}</code></li>" for p in rrds) + "</ul>")
    text = page("walklib reports", "\n".join(body), page_dir=page_dir, index=out, nav_links=False)
    _write_page(out, text, written)
    return out


def _one_trial(t: str, layout: Layout, cfg: ReportConfig) -> tuple[str, Written, bool]:
    """One trial page (for a worker process): (trial, what it wrote, ok)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    written = Written()
    try:
        trial_page(t, layout, cfg, written)
        return t, written, True
    except (WalklibError, ValueError, KeyError, TypeError) as exc:
        written.warnings.append(f"trial {t}: page not written: {type(exc).__name__}: {exc}")
        return t, written, False


def write_reports(layout: Layout, cfg: ReportConfig = ReportConfig(), *, jobs: int = 1) -> Written:
    """Write every page (trials, library, follow trials, index); a page that fails is reported, not fatal.

    ``jobs`` > 1 (or -1: a process per core) writes the trial pages in parallel (joblib).
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    written = Written()
    trials = trial_ids(layout)
    follows = follow_ids(layout)
    done_trials, done_follows = [], []
    if jobs != 1 and len(trials) > 1:
        import joblib

        results = joblib.Parallel(n_jobs=jobs)(joblib.delayed(_one_trial)(t, layout, cfg) for t in trials)
    else:
        results = [_one_trial(t, layout, cfg) for t in trials]
    for t, w, ok in results:
        written.pages += w.pages
        written.images += w.images
        written.warnings += w.warnings
        if ok:
            done_trials.append(t)
    try:
        library_page(layout, cfg, written, done_trials)
    except (WalklibError, ValueError, KeyError, TypeError) as exc:
        written.warnings.append(f"library: page not written: {type(exc).__name__}: {exc}")
    for f in follows:
        try:
            follow_page(f, layout, cfg, written)
            done_follows.append(f)
        except (WalklibError, ValueError, KeyError, TypeError) as exc:
            written.warnings.append(f"follow {f}: page not written: {type(exc).__name__}: {exc}")
    index_page(done_trials, done_follows, layout, written)
    return written
