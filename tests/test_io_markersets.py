"""Marker sets: every shipped set parses; detection picks the right set; names are sanitised."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.errors import ConfigError, InputError
from pipeline.io.markersets import (
    CANONICAL_MARKERS,
    available_sets,
    detect_marker_set,
    load_all,
    load_marker_set,
    order_markers,
    output_names,
    parse_marker_set,
    sanitise,
)

EXPECTED = {
    "btkdata/Gait.trc": "motion_analysis",
    "btkdata/PiG_Motion-FlatFoot-Full.c3d": "plugin_gait",
    "nimblephysics/camargo_levelground_ccw_fast_01_01.trc": "camargo",
    "nimblephysics/opencap_subject4_walking1.trc": "opencap",
    "nimblephysics/opencap_subject4_walkingTS1.trc": "opencap",
    "opensim-core/dataWithBlanksForMissingMarkers.trc": "opensim_gait",
    "opensim-core/markers_walk.trc": "opensim_rajagopal",
    "opensim-core/walking2.c3d": "opensim_gait",
    "btkdata/phasespace_sample.c3d": None,
}


def test_shipped_sets_parse() -> None:
    """Every configs/markers/*.toml parses, maps only to valid names, and the required sets exist."""
    names = available_sets()
    for required in ("phasespace_gorobot", "plugin_gait", "opensim_gait", "opensim_rajagopal", "camargo",
                     "opencap", "motion_analysis"):
        assert required in names
    for s in load_all():
        assert s.entries


def test_gorobot_led_ids() -> None:
    """The synth's LED layout: ids 0..20 in the documented order, each with a segment."""
    s = load_marker_set("phasespace_gorobot")
    order = ["asis_l", "asis_r", "psis_l", "psis_r", "sacrum", "hip_l", "hip_r", "thigh_l", "thigh_r",
             "knee_lat_l", "knee_lat_r", "shank_l", "shank_r", "ankle_lat_l", "ankle_lat_r", "heel_l", "heel_r",
             "toe_l", "toe_r", "meta5_l", "meta5_r"]
    assert [s.target(str(i)) for i in range(21)] == order
    assert s.label_kind == "led_id" and s.up_axis == "+y"
    assert set(s.segments) == set(order)


@pytest.mark.parametrize(("rel", "expected"), sorted(EXPECTED.items()))
def test_detection_on_real_labels(shared_data: Path, rel: str, expected: str | None) -> None:
    """Detection picks the set naming the most canonical markers (none for unlabelled points)."""
    from pipeline.commands.ingest import read_capture

    raw = read_capture(shared_data / rel)
    det = detect_marker_set(raw.labels, raw.label_kind, load_all(), min_canonical=4, min_led_fraction=0.9)
    assert (det.marker_set.name if det.marker_set else None) == expected, det.scores


def test_led_detection_needs_the_layout() -> None:
    """LED ids 0..20 detect the gorobot set; a 43-LED MHAD layout does not (ids outside the set)."""
    sets = load_all()
    det = detect_marker_set([str(i) for i in range(21)], "led_id", sets, min_canonical=4, min_led_fraction=0.9)
    assert det.marker_set is not None and det.marker_set.name == "phasespace_gorobot"
    det = detect_marker_set([str(i) for i in range(43)], "led_id", sets, min_canonical=4, min_led_fraction=0.9)
    assert det.marker_set is None


def test_case_insensitive_and_subject_prefix() -> None:
    """Labels match case-insensitively and without a Vicon 'Subject:' prefix."""
    s = load_marker_set("plugin_gait")
    assert s.target("lasi") == "asis_l" and s.target("Bob:LASI ") == "asis_l"
    o = load_marker_set("opencap")
    assert o.target("R.ASIS") == "asis_r" and o.target("l_KNEE") == "knee_lat_l"


def test_names_sanitised_unique_and_ordered() -> None:
    """Unlisted labels are sanitised, collisions get _2, LED ids become led_<id>; canonical names first."""
    s = load_marker_set("opensim_rajagopal")
    names, notes = output_names(["R.ASIS", "C7", "c7", "Weird Name!"], s, label_kind="name")
    assert names == ["asis_r", "c7", "c7_2", "weird_name"] and notes
    names, _ = output_names(["3", "25"], None, label_kind="led_id")
    assert names == ["led_3", "led_25"]
    assert sanitise("R.Knee.Medial") == "r_knee_medial"
    assert order_markers(["zeta", "heel_l", "point_10", "asis_l", "point_2"]) == [
        "asis_l", "heel_l", "point_2", "point_10", "zeta"]
    assert list(CANONICAL_MARKERS)[:2] == ["asis_l", "asis_r"]


def test_plugin_gait_drops_bones() -> None:
    """Plug-in Gait bone outputs (LFEO...) and the centre of mass are dropped, markers kept."""
    s = load_marker_set("plugin_gait")
    assert s.is_dropped("LFEO") and s.is_dropped("PELP") and s.is_dropped("CentreOfMassFloor")
    assert not s.is_dropped("LASI") and not s.is_dropped("LTOE")


def test_unknown_set_and_bad_files(tmp_path: Path) -> None:
    """An unknown set name is an InputError listing the known ones; a malformed set a ConfigError."""
    with pytest.raises(InputError, match="known: .*plugin_gait"):
        load_marker_set("nosuchset")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[markers]\nasis_l = { labels = ["A"], segment = "wing" }\n')
    with pytest.raises(ConfigError, match="segment"):
        parse_marker_set(bad)
    dup = tmp_path / "dup.toml"
    dup.write_text('name = "dup"\n[markers]\nasis_l = { labels = ["A"] }\nasis_r = { labels = ["a"] }\n')
    with pytest.raises(ConfigError, match="already used"):
        parse_marker_set(dup)
