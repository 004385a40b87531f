"""Ground-truth sidecar files: labels at a bag time, and errors that name the field."""

from __future__ import annotations

import json

import pytest

from clip_state_recognition.errors import DatasetError
from clip_state_recognition.bags.labels import load_labels, parse_labels, save_labels

ORIGIN = 1_700_000_000_000_000_000
YAML_TEXT = f"""
version: 1
origin_ns: {ORIGIN}
bag: demo
states:
  door_open:
    description: the room door is open
    in_view: [[0.0, 10.0], [30.0, 40.0]]
    holds: [[5.0, 10.0], [30.0, 40.0]]
  light_on:
    holds: [[12.0, 20.0]]
"""


def _ns(seconds: float) -> int:
    return ORIGIN + int(round(seconds * 1e9))


def test_labels_follow_half_open_intervals_and_view(tmp_path):
    path = tmp_path / "labels.yaml"
    path.write_text(YAML_TEXT)
    truth = load_labels(path)
    assert truth.names == ["door_open", "light_on"]
    assert truth.label("door_open", _ns(4.999)) == -1
    assert truth.label("door_open", _ns(5.0)) == 1
    assert truth.label("door_open", _ns(10.0)) is None  # the door is out of view
    assert truth.label("door_open", _ns(35.0)) == 1
    assert truth.label("light_on", _ns(0.0)) == -1  # no in_view: always judged
    assert truth.label("light_on", _ns(12.0)) == 1
    assert truth.label("light_on", _ns(20.0)) == -1
    assert {name: truth.label(name, _ns(15.0)) for name in truth.names} == {"door_open": None,
                                                                          "light_on": 1}


def test_yaml_and_json_round_trip(tmp_path):
    source = tmp_path / "labels.yaml"
    source.write_text(YAML_TEXT)
    truth = load_labels(source)
    for name in ("copy.yaml", "copy.json"):
        save_labels(truth, tmp_path / name)
        again = load_labels(tmp_path / name)
        assert again.states == truth.states
        assert again.origin_ns == ORIGIN
    assert json.loads((tmp_path / "copy.json").read_text())["states"]["light_on"] == {
        "holds": [[12.0, 20.0]]}


def test_laps_round_trip_and_tell_which_lap_a_frame_is_in(tmp_path):
    source = tmp_path / "labels.yaml"
    laps_line = "laps: [[0.0, 25.0], [25.0, 50.0]]\n"
    source.write_text(YAML_TEXT.replace("bag: demo\n", "bag: demo\n" + laps_line))
    truth = load_labels(source)
    assert [(lap.start, lap.end) for lap in truth.laps] == [(0.0, 25.0), (25.0, 50.0)]
    assert truth.lap_at(_ns(24.9)) == 0
    assert truth.lap_at(_ns(25.0)) == 1
    assert truth.lap_at(_ns(50.0)) is None  # after the last lap
    save_labels(truth, tmp_path / "copy.json")
    assert load_labels(tmp_path / "copy.json").laps == truth.laps
    assert load_labels(tmp_path / "copy.json").states == truth.states
    no_laps = tmp_path / "plain.yaml"
    no_laps.write_text(YAML_TEXT)
    assert load_labels(no_laps).laps == () and load_labels(no_laps).lap_at(_ns(1.0)) is None
    save_labels(load_labels(no_laps), tmp_path / "plain_copy.yaml")
    assert "laps" not in (tmp_path / "plain_copy.yaml").read_text()


def _document(**state):
    return {"version": 1, "states": {"door_open": {"holds": [[1.0, 2.0]], **state}}}


@pytest.mark.parametrize(("document", "message"), [
    ({"version": 2, "states": {}}, "field 'version': expected 1"),
    ({"version": 1, "states": {}}, "field 'states': expected a non-empty mapping"),
    ({"version": 1, "states": {"a": {"holds": []}}, "extra": 1}, "field 'extra': unknown key"),
    ({"version": 1, "states": {"a": {}}}, r"field 'states.a.holds': missing"),
    (_document(holds=[[2.0, 1.0]]), r"states.door_open.holds\[0\]': needs finite start < end"),
    (_document(holds=[[0.0, 2.0], [1.0, 3.0]]), "overlap; merge them"),
    (_document(holds=[[0.0, "x"]]), r"holds\[0\]': expected \[start, end\]"),
    (_document(in_view=[[0.0, 1.5]]), r"holds\[0\]': \[1.0, 2.0\) is not inside"),
    (_document(colour="red"), "states.door_open.colour': unknown key"),
    ({"version": 1, "origin_ns": -5, "states": {"a": {"holds": []}}}, "origin_ns"),
    ({"version": 1, "laps": [[0.0, 10.0], [5.0, 20.0]], "states": {"a": {"holds": []}}},
     "field 'laps': intervals .* overlap"),
    ({"version": 1, "laps": [[3.0]], "states": {"a": {"holds": []}}},
     r"field 'laps\[0\]': expected \[start, end\]"),
])
def test_invalid_documents_name_the_field(document, message):
    with pytest.raises(DatasetError, match=message):
        parse_labels(document, source="labels.yaml")


def test_bare_true_key_is_rejected_with_a_hint(tmp_path):
    path = tmp_path / "labels.yaml"
    path.write_text("version: 1\nstates:\n  door_open:\n    true: [[0, 1]]\n")
    with pytest.raises(DatasetError, match="YAML reads a bare 'true' key as a boolean"):
        load_labels(path)


def test_missing_and_unparsable_files_are_clear(tmp_path):
    with pytest.raises(DatasetError, match="cannot be read"):
        load_labels(tmp_path / "absent.yaml")
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(DatasetError, match="broken.json.: not valid JSON at line 1, column 2"):
        load_labels(broken)


def test_saving_replaces_the_file_whole_and_leaves_no_temporary(tmp_path):
    source = tmp_path / "labels.yaml"
    source.write_text(YAML_TEXT)
    truth = load_labels(source)
    target = tmp_path / "saved.yaml"
    target.write_text("an earlier, longer file " * 100)
    save_labels(truth, target)
    assert load_labels(target).states == truth.states
    assert sorted(path.name for path in tmp_path.iterdir()) == ["labels.yaml", "saved.yaml"]
    with pytest.raises(DatasetError, match="cannot be written"):
        save_labels(truth, tmp_path / "missing" / "labels.yaml")
