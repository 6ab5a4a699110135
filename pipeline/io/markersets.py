"""Marker sets: source labels or PhaseSpace LED ids -> canonical lower-body names and body segments.

A marker set is a TOML file in ``configs/markers/``::

    name = "plugin_gait"                 # must equal the file stem
    description = "Vicon Plug-in Gait lower body"
    label_kind = "name"                  # "name" (C3D/TRC labels) or "led_id" (PhaseSpace LED ids)
    up_axis = "+z"                       # optional: the source's usual vertical axis (a hint, see ingest)
    drop = ['^CentreOfMass']             # optional: regexes of source labels to leave out (model outputs)

    [markers]
    asis_l = { labels = ["LASI"], segment = "pelvis" }
    lthi   = { labels = ["LTHI"], segment = "thigh_l" }   # a non-canonical marker with its segment

Labels match case-insensitively after stripping a Vicon ``Subject:`` prefix and surrounding blanks.
Keys are output marker names: canonical names (docs/contracts.md) or other sanitised names. Source
labels the set does not list keep their sanitised source names (``R.TH1`` -> ``r_th1``).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.errors import ConfigError, InputError

MARKERS_DIR = Path(__file__).resolve().parents[2] / "configs" / "markers"

CANONICAL_MARKERS: tuple[str, ...] = (
    "asis_l", "asis_r", "psis_l", "psis_r", "sacrum", "hip_l", "hip_r", "thigh_l", "thigh_r",
    "knee_lat_l", "knee_lat_r", "knee_med_l", "knee_med_r", "shank_l", "shank_r",
    "ankle_lat_l", "ankle_lat_r", "ankle_med_l", "ankle_med_r", "heel_l", "heel_r", "toe_l", "toe_r",
    "meta5_l", "meta5_r",
)
#: markers on the pelvis itself (the walking direction and the "pelvis height" use these)
PELVIS_MARKERS: tuple[str, ...] = ("asis_l", "asis_r", "psis_l", "psis_r", "sacrum")
SEGMENTS: tuple[str, ...] = (
    "pelvis", "thigh_l", "thigh_r", "shank_l", "shank_r", "foot_l", "foot_r", "trunk", "head",
    "arm_l", "arm_r", "virtual",
)
LABEL_KINDS = ("name", "led_id")
UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
_NAME_RE = re.compile(r"^[a-z0-9_]+$")


@dataclass(frozen=True)
class MarkerEntry:
    """One output marker of a set: its name, the source labels that give it, its body segment."""

    name: str
    labels: tuple[str, ...]
    segment: str | None


@dataclass(frozen=True)
class MarkerSet:
    """A parsed marker set (see the module docstring for the file format)."""

    name: str
    path: Path
    label_kind: str
    entries: tuple[MarkerEntry, ...]
    description: str = ""
    up_axis: str | None = None
    drop: tuple[str, ...] = ()
    _lookup: dict[str, str] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for e in self.entries:
            for lab in e.labels:
                self._lookup[normalise_label(lab)] = e.name

    def target(self, label: str) -> str | None:
        """Output name of a source label, or None when the set does not list it."""
        return self._lookup.get(normalise_label(label))

    def is_dropped(self, label: str) -> bool:
        return any(re.search(p, label.strip()) for p in self.drop)

    @property
    def segments(self) -> dict[str, str]:
        return {e.name: e.segment for e in self.entries if e.segment}


def normalise_label(label: str) -> str:
    """Label as compared with a set's labels: blanks stripped, Vicon ``Subject:`` prefix removed, case-folded."""
    lab = str(label).strip()
    if ":" in lab:
        lab = lab.rsplit(":", 1)[1]
    return lab.strip().casefold()


def sanitise(label: str) -> str:
    """A source label as an output marker name: lower case, runs of other characters -> ``_`` (``R.TH1`` -> ``r_th1``)."""
    lab = str(label).strip()
    if ":" in lab:
        lab = lab.rsplit(":", 1)[1]
    out = re.sub(r"[^a-z0-9]+", "_", lab.lower()).strip("_")
    return out or "marker"


def _err(path: Path, key: str, reason: str) -> ConfigError:
    return ConfigError(path, key, reason)


def parse_marker_set(path: str | Path) -> MarkerSet:
    """Read and validate one marker-set TOML file; problems raise ConfigError naming the key."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise _err(p, "<file>", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise _err(p, "<file>", f"not valid TOML: {exc}") from None
    known = {"name", "description", "label_kind", "up_axis", "drop", "markers"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise _err(p, unknown[0], "unknown key")
    name = data.get("name", p.stem)
    if name != p.stem:
        raise _err(p, "name", f"must equal the file name {p.stem!r}, found {name!r}")
    kind = data.get("label_kind", "name")
    if kind not in LABEL_KINDS:
        raise _err(p, "label_kind", f"must be one of {', '.join(LABEL_KINDS)}; found {kind!r}")
    up = data.get("up_axis")
    if up is not None and up not in UP_AXES:
        raise _err(p, "up_axis", f"must be one of {', '.join(UP_AXES)}; found {up!r}")
    drop = data.get("drop", [])
    if not isinstance(drop, list) or not all(isinstance(d, str) for d in drop):
        raise _err(p, "drop", "expected a list of regular expressions")
    for d in drop:
        try:
            re.compile(d)
        except re.error as exc:
            raise _err(p, "drop", f"{d!r} is not a regular expression: {exc}") from None
    markers = data.get("markers")
    if not isinstance(markers, dict) or not markers:
        raise _err(p, "markers", "expected a non-empty table of markers")
    entries = []
    seen: dict[str, str] = {}
    for mname, spec in markers.items():
        key = f"markers.{mname}"
        if not _NAME_RE.match(mname):
            raise _err(p, key, "marker names are lower case letters, digits and '_'")
        if not isinstance(spec, dict) or set(spec) - {"labels", "segment"}:
            raise _err(p, key, "expected { labels = [...], segment = \"...\" }")
        labels = spec.get("labels")
        if isinstance(labels, (str, int)):
            labels = [labels]
        if not isinstance(labels, list) or not labels:
            raise _err(p, f"{key}.labels", "expected a non-empty list of source labels")
        labels = [str(lab) for lab in labels]
        if kind == "led_id" and not all(re.fullmatch(r"\d+", lab) for lab in labels):
            raise _err(p, f"{key}.labels", "LED ids are non-negative integers")
        seg = spec.get("segment")
        if seg is not None and seg not in SEGMENTS:
            raise _err(p, f"{key}.segment", f"must be one of {', '.join(SEGMENTS)}; found {seg!r}")
        for lab in labels:
            norm = normalise_label(lab)
            if norm in seen and seen[norm] != mname:
                raise _err(p, f"{key}.labels", f"label {lab!r} is already used by {seen[norm]!r}")
            seen[norm] = mname
        entries.append(MarkerEntry(mname, tuple(labels), seg))
    return MarkerSet(name=name, path=p, label_kind=kind, entries=tuple(entries),
                     description=str(data.get("description", "")), up_axis=up, drop=tuple(drop))


def available_sets(folder: str | Path | None = None) -> list[str]:
    """Names of the marker sets shipped in ``folder`` (default configs/markers), sorted."""
    d = Path(folder) if folder is not None else MARKERS_DIR
    return sorted(p.stem for p in d.glob("*.toml"))


def load_marker_set(name: str, folder: str | Path | None = None, *, source: str | Path = "<input>") -> MarkerSet:
    """The marker set ``name`` (a set name in ``folder`` or a path to a TOML file).

    Raises:
        InputError: no such set (names the known ones), against ``source``.
    """
    d = Path(folder) if folder is not None else MARKERS_DIR
    cand = Path(name)
    if cand.suffix == ".toml" and cand.is_file():
        return parse_marker_set(cand)
    p = d / f"{name}.toml"
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name) or not p.is_file():
        known = ", ".join(available_sets(d)) or "none"
        raise InputError(source, f"unknown marker set {name!r} (known: {known})")
    return parse_marker_set(p)


def load_all(folder: str | Path | None = None) -> list[MarkerSet]:
    """Every marker set in ``folder``, sorted by name."""
    d = Path(folder) if folder is not None else MARKERS_DIR
    return [parse_marker_set(d / f"{n}.toml") for n in available_sets(d)]


@dataclass(frozen=True)
class Detection:
    """Result of marker-set detection: the set (or None), its coverage, and the coverage of every set."""

    marker_set: MarkerSet | None
    n_canonical: int
    scores: dict[str, int]


def coverage(mset: MarkerSet, labels: Iterable[str]) -> int:
    """How many canonical names ``mset`` gives for these source labels."""
    names = {mset.target(lab) for lab in labels}
    return len(names & set(CANONICAL_MARKERS))


def detect_marker_set(
    labels: Sequence[str],
    label_kind: str,
    sets: Sequence[MarkerSet],
    *,
    min_canonical: int,
    min_led_fraction: float,
) -> Detection:
    """Pick the set that names the most canonical markers among ``labels``.

    Only sets of the same ``label_kind`` compete. A name set needs at least ``min_canonical`` canonical
    names; an LED-id set must also list at least ``min_led_fraction`` of the file's LED ids (LED ids are
    plain integers, so any layout "covers" small ids: the file's ids must look like the set's layout).
    Ties go to the set whose name sorts first.
    """
    scores: dict[str, int] = {}
    best: MarkerSet | None = None
    best_score = 0
    for s in sorted(sets, key=lambda s: s.name):
        if s.label_kind != label_kind:
            continue
        score = coverage(s, labels)
        scores[s.name] = score
        if label_kind == "led_id" and labels:
            listed = sum(1 for lab in labels if s.target(lab) is not None)
            if listed / len(labels) < min_led_fraction:
                continue
        if score >= min_canonical and score > best_score:
            best, best_score = s, score
    return Detection(best, best_score, scores)


def output_names(
    labels: Sequence[str], mset: MarkerSet | None, *, label_kind: str
) -> tuple[list[str | None], list[str]]:
    """Output name per source label (None = dropped) and notes about renamed duplicates.

    Labels the set lists get the set's name; others their sanitised name (LED ids unknown to the set
    become ``led_<id>``). Names that collide get ``_2``, ``_3``... in source order.
    """
    out: list[str | None] = []
    notes: list[str] = []
    used: set[str] = set()
    for lab in labels:
        if mset is not None and mset.is_dropped(lab):
            out.append(None)
            continue
        name = mset.target(lab) if mset is not None else None
        if name is None:
            name = f"led_{int(lab)}" if label_kind == "led_id" else sanitise(lab)
        if name in used:
            k = 2
            while f"{name}_{k}" in used:
                k += 1
            notes.append(f"label {lab!r} gives the name {name!r} twice: kept as {name}_{k}")
            name = f"{name}_{k}"
        used.add(name)
        out.append(name)
    return out, notes


def _natural_key(name: str) -> list[object]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def order_markers(names: Iterable[str]) -> list[str]:
    """Canonical markers first in contract order, then the others sorted (numbers numerically)."""
    names = list(names)
    canon = [c for c in CANONICAL_MARKERS if c in names]
    rest = sorted((n for n in names if n not in CANONICAL_MARKERS), key=_natural_key)
    return canon + rest
