"""Recognizer files: round trip, every rejection naming file and field, directory loading."""

from __future__ import annotations

import dataclasses

import re
from pathlib import Path

import numpy as np
import pytest

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.errors import RecognizerFileError
from clip_state_recognition.core.recognizer_file import (
    ModelRef,
    Prompt,
    Provenance,
    Recognizer,
    dump_recognizer,
    load_recognizer,
    load_recognizers,
    loads_recognizer,
    save_recognizer,
)

VIT = ModelRef("ViT-B-32", "openai")
FIXTURE = ModelRef("fixture-clip", None, "ab" * 32)

GOOD = """\
version: 1
name: room_door_open
description: The door of the room is open.
model: {name: ViT-B-32, pretrained: openai, checkpoint_sha256: null}
threshold: 0.0125
prompts:
  - {text: an open door, polarity: 1, weight: 0.75}
  - {text: a closed door, polarity: -1, weight: -1.0}
  - {text: the open gate, polarity: 1, weight: 0.0}
provenance:
  method: OPT-2
  fitness: E2
  seed: 7
  r_opt: 1.0
  r_eval: 0.9
  n_opt: 20
  n_eval: 20
  date: 2025-05-01
  fitted: true
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def rejection(tmp_path: Path, text: str, **kwargs: object) -> RecognizerFileError:
    path = write(tmp_path, "broken.yaml", text)
    with pytest.raises(RecognizerFileError) as caught:
        load_recognizer(path, **kwargs)
    assert caught.value.path == str(path)
    assert str(path) in str(caught.value)
    return caught.value


def test_good_file_loads_with_arrays_and_score() -> None:
    recognizer = loads_recognizer(GOOD, source="door.yaml")
    assert recognizer.name == "room_door_open"
    assert recognizer.texts == ("an open door", "a closed door", "the open gate")
    np.testing.assert_array_equal(recognizer.polarity, [1, -1, 1])
    np.testing.assert_array_equal(recognizer.weights, [0.75, -1.0, 0.0])
    assert recognizer.provenance.date == "2025-05-01"
    assert recognizer.fitted and recognizer.source == "door.yaml"
    # Similarities as embeddings against unit-axis prompts: the bank's score is e itself.
    bank = RecognizerBank([recognizer], np.eye(3), prompt_texts=recognizer.texts)
    scores = bank.evaluate_batch([[0.3, 0.2, 0.9], [0.1, 0.3, 0.0]])[:, 0]
    assert scores[0] == pytest.approx((0.75 * 0.3 - 0.2) / 1.75)
    assert (scores > recognizer.threshold).tolist() == [True, False]


def test_dump_round_trips_exactly_and_is_readable(tmp_path: Path) -> None:
    awkward = Recognizer(
        name="light_on", description="Lamp: 'on' (yes)\nsecond line",
        prompts=(Prompt("on", 1, 0.1 + 0.2), Prompt("a lamp that is off", -1, -1 / 3),
                 Prompt("null", 1, 1e-17), Prompt("2025-01-01", -1, -0.0)),
        threshold=-0.030000000000000002, model=FIXTURE,
        provenance=Provenance("OPT-3", "E3", 123, 0.95, 0.85, 20, 20, "2025-05-01T10:00:00",
                              True, notes="seeded", fitness_value=21.5, cv_accuracy=0.9,
                              margin=0.004))
    text = dump_recognizer(awkward)
    assert loads_recognizer(text) == awkward
    assert "- {text: a lamp that is off, polarity: -1, weight: -0.3333333333333333}" in text
    path = tmp_path / "light_on.yaml"
    save_recognizer(awkward, path)
    assert load_recognizer(path) == awkward
    assert [p.name for p in tmp_path.iterdir()] == ["light_on.yaml"]
    assert dump_recognizer(loads_recognizer(GOOD)) == dump_recognizer(
        loads_recognizer(dump_recognizer(loads_recognizer(GOOD))))


def test_save_replaces_atomically_and_reports_unwritable_folder(tmp_path: Path) -> None:
    path = write(tmp_path, "door.yaml", "old")
    save_recognizer(loads_recognizer(GOOD), path)
    assert load_recognizer(path).name == "room_door_open"
    with pytest.raises(RecognizerFileError, match="cannot write") as caught:
        save_recognizer(loads_recognizer(GOOD), tmp_path / "missing" / "x.yaml")
    assert "missing" in str(caught.value)


@pytest.mark.parametrize(("old", "new", "field", "message"), [
    ("name: room_door_open\n", "name: room_door_open\ncolour: red\n", "colour", "unknown key"),
    ("checkpoint_sha256: null}", "checkpoint_sha256: null, size: 3}", "model.size",
     "unknown key"),
    ("weight: 0.75}", "weight: 0.75, note: x}", "prompts[0].note", "unknown key"),
    ("  fitted: true\n", "  fitted: true\n  colour: red\n", "provenance.colour", "unknown key"),
    ("threshold: 0.0125\n", "", "threshold", "missing required field"),
    ("name: room_door_open\n", "", "name", "missing required field"),
    ("  - {text: an open door, polarity: 1, weight: 0.75}",
     "  - {text: an open door, polarity: 1}", "prompts[0].weight", "missing required field"),
    ("  method: OPT-2\n", "", "provenance.method", "missing required field"),
    ("  fitted: true\n", "", "provenance.fitted", "missing required field"),
    ("pretrained: openai, ", "", "model.pretrained", "missing required field"),
    ("threshold: 0.0125", "threshold: high", "threshold", "must be a number"),
    ("threshold: 0.0125", "threshold: true", "threshold", "must be a number"),
    ("threshold: 0.0125", "threshold: .nan", "threshold", "finite"),
    ("threshold: 0.0125", "threshold: .inf", "threshold", "finite"),
    ("weight: 0.75}", "weight: .nan}", "prompts[0].weight", "finite"),
    ("weight: 0.75}", "weight: -.inf}", "prompts[0].weight", "finite"),
    ("weight: 0.75}", "weight: 1.5}", "prompts[0].weight", r"\[-1, 1\]"),
    ("weight: -1.0}", "weight: '-1.0'}", "prompts[1].weight", "must be a number"),
    ("polarity: -1,", "polarity: 0,", "prompts[1].polarity", "1 .* or -1"),
    ("polarity: -1,", "polarity: -1.0,", "prompts[1].polarity", "must be an integer"),
    ("text: an open door,", "text: '',", "prompts[0].text", "must not be empty"),
    ("text: an open door,", "text: 5,", "prompts[0].text", "must be a string"),
    ("text: the open gate,", "text: an open door,", "prompts[2].text", "repeats prompts"),
    ("name: room_door_open", "name: Room-Door", "name", "valid recognizer name.*room_door"),
    ("name: room_door_open", "name: door__open", "name", "valid recognizer name"),
    ("name: room_door_open", "name: 3doors", "name", "valid recognizer name"),
    ("  seed: 7", "  seed: seven", "provenance.seed", "must be an integer"),
    ("  r_opt: 1.0", "  r_opt: 100", "provenance.r_opt", r"fraction in \[0, 1\]"),
    ("  fitted: true", "  fitted: 1", "provenance.fitted", "true or false"),
    ("  n_eval: 20", "  n_eval: -2", "provenance.n_eval", ">= 0"),
    ("model: {name: ViT-B-32,", "model: {name: [ViT],", "model.name", "must be a string"),
    ("checkpoint_sha256: null}", "checkpoint_sha256: abc}", "model.checkpoint_sha256",
     "SHA-256"),
    ("model: {name: ViT-B-32, pretrained: openai, checkpoint_sha256: null}",
     "model: ViT-B-32", "model", "must be a mapping"),
])
def test_invalid_field_names_file_and_field(tmp_path: Path, old: str, new: str, field: str,
                                            message: str) -> None:
    assert old in GOOD
    error = rejection(tmp_path, GOOD.replace(old, new, 1))
    assert error.field == field
    assert f"field '{field}'" in str(error)
    assert re.search(message, str(error)), str(error)


def test_empty_and_all_zero_prompt_lists_are_rejected(tmp_path: Path) -> None:
    head, _, tail = GOOD.partition("prompts:\n")
    _, _, provenance = tail.partition("provenance:\n")
    error = rejection(tmp_path, f"{head}prompts: []\nprovenance:\n{provenance}")
    assert error.field == "prompts" and "at least one prompt" in str(error)
    zero = GOOD.replace("weight: 0.75", "weight: 0.0").replace("weight: -1.0", "weight: 0")
    error = rejection(tmp_path, zero)
    assert error.field == "prompts" and "all weights are zero" in str(error)


@pytest.mark.parametrize(("old", "new", "message"), [
    ("version: 1", "version: 3", "unsupported schema version 3; this release reads version"),
    ("version: 1", "version: '1'", "unsupported schema version '1'"),
    ("version: 1\n", "", "missing schema version; this release reads version"),
])
def test_schema_version_gate_says_which_versions_are_supported(tmp_path: Path, old: str,
                                                               new: str, message: str) -> None:
    error = rejection(tmp_path, GOOD.replace(old, new))
    assert error.field == "version"
    assert message in str(error) and str(error).endswith("(s) 1, 2")


def test_a_newer_schema_version_explains_unknown_keys_and_bad_values(tmp_path: Path) -> None:
    newer = (GOOD.replace("version: 1", "version: 3").replace("weight: 0.75}", "weight: 5}")
             + "calibration: {kind: platt}\n")
    error = rejection(tmp_path, newer)
    assert error.field == "version" and "this release reads version(s) 1, 2" in str(error)


def test_model_mismatch_names_both_models_and_the_fix(tmp_path: Path) -> None:
    error = rejection(tmp_path, GOOD, expected_model=FIXTURE)
    assert error.field == "model"
    text = str(error)
    assert "made for model ViT-B-32/openai" in text
    assert "loaded model is fixture-clip@sha256:abababababab" in text
    assert "re-fit" in text and "clip-state optimize" in text
    path = write(tmp_path, "ok.yaml", GOOD)
    assert load_recognizer(path, expected_model=VIT).name == "room_door_open"


def test_unparseable_yaml_gives_the_line(tmp_path: Path) -> None:
    error = rejection(tmp_path, GOOD.replace("  - {text: a closed door,",
                                             "  - {text: [a closed door,"))
    assert "not valid YAML at line 8" in str(error)
    error = rejection(tmp_path, "- just\n- a list\n")
    assert "must be a mapping" in str(error)


def test_missing_directory_and_undecodable_files(tmp_path: Path) -> None:
    with pytest.raises(RecognizerFileError, match="nope.yaml: file not found"):
        load_recognizer(tmp_path / "nope.yaml")
    with pytest.raises(RecognizerFileError, match="is a directory"):
        load_recognizer(tmp_path)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(RecognizerFileError, match="binary.yaml: not UTF-8"):
        load_recognizer(binary)


def test_unreadable_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path, "secret.yaml", GOOD)

    def refuse(file: Path, *args: object, **kwargs: object) -> str:
        raise PermissionError(13, "Permission denied", str(file))

    # The bounded reader every file reader uses (core/safe_documents.read_text).
    monkeypatch.setattr("clip_state_recognition.core.recognizer_file.read_text", refuse)
    with pytest.raises(RecognizerFileError,
                       match="secret.yaml: cannot read the file: Permission denied"):
        load_recognizer(path)


def test_unfitted_recognizers_load_and_say_so(tmp_path: Path) -> None:
    path = write(tmp_path, "draft.yaml", GOOD.replace("fitted: true", "fitted: false"))
    recognizer = load_recognizer(path)
    assert recognizer.fitted is False


def test_load_recognizers_reports_broken_and_duplicate_files_but_keeps_the_rest(
        tmp_path: Path) -> None:
    folder = tmp_path / "recognizers"
    folder.mkdir()
    write(folder, "a_door.yaml", GOOD)
    write(folder, "b_broken.yaml", GOOD.replace("weight: 0.75", "weight: 7"))
    write(folder, "c_light.yml", GOOD.replace("room_door_open", "light_on"))
    write(folder, "d_again.yaml", GOOD)
    write(folder, "notes.txt", "not a recognizer")
    (folder / "sub").mkdir()
    write(folder / "sub", "ignored.yaml", "::: not yaml")
    extra = write(tmp_path, "display_on.yaml", GOOD.replace("room_door_open", "display_on"))
    recognizers, errors = load_recognizers(
        [folder, extra, folder / "a_door.yaml", tmp_path / "gone"])
    assert [r.name for r in recognizers] == ["room_door_open", "light_on", "display_on"]
    assert [Path(e.path).name for e in errors] == ["gone", "b_broken.yaml", "d_again.yaml"]
    assert errors[1].field == "prompts[0].weight"
    duplicate = str(errors[2])
    assert "a_door.yaml" in duplicate and "d_again.yaml" in duplicate
    assert errors[2].field == "name"


def test_load_recognizers_rejects_other_models_per_file(tmp_path: Path) -> None:
    write(tmp_path, "vit.yaml", GOOD)
    write(tmp_path, "fixture.yaml", GOOD.replace("room_door_open", "fixture_door").replace(
        "{name: ViT-B-32, pretrained: openai, checkpoint_sha256: null}",
        f"{{name: fixture-clip, pretrained: null, checkpoint_sha256: {'ab' * 32}}}"))
    recognizers, errors = load_recognizers([tmp_path], expected_model=FIXTURE)
    assert [r.name for r in recognizers] == ["fixture_door"]
    assert len(errors) == 1 and errors[0].field == "model"
    assert "vit.yaml" in str(errors[0])


def test_dataclasses_validate_when_built_in_code() -> None:
    with pytest.raises(RecognizerFileError, match="'weight'.*\\[-1, 1\\]"):
        Prompt("x", 1, 2.0)
    with pytest.raises(RecognizerFileError, match="'polarity'"):
        Prompt("x", 2, 0.5)
    with pytest.raises(RecognizerFileError, match="'prompts'.*all weights are zero"):
        Recognizer("a", "", (Prompt("x", 1, 0.0),), 0.0, VIT, Provenance("ALL"))
    built = Recognizer.from_arrays(
        name="door_open", texts=["x", "y"], polarity=np.array([1.0, -1.0]),
        weights=np.array([np.float32(0.5), -1.0]), threshold=np.float64(0.25), model=VIT,
        provenance=Provenance("OPT-1", "E1", seed=np.int64(3), fitted=True))
    assert type(built.threshold) is float and type(built.prompts[0].weight) is float
    assert loads_recognizer(dump_recognizer(built)) == built
    with pytest.raises(RecognizerFileError, match="2 prompt texts, 1 polarities"):
        Recognizer.from_arrays(name="a", texts=["x", "y"], polarity=[1], weights=[1.0],
                               threshold=0.0, model=VIT, provenance=Provenance("ALL"))


GATE = """\
gate:
  threshold: 0.01
  prompts:
    - {text: a door, polarity: 1, weight: 1.0}
    - {text: a wall, polarity: -1, weight: -0.5}
  provenance: {method: FISHER, fitted: true, r_eval: 0.95}
"""


def test_a_version_1_file_still_loads_and_has_no_gate(tmp_path: Path) -> None:
    recognizer = load_recognizer(write(tmp_path, "door.yaml", GOOD))
    assert recognizer.version == 1 and recognizer.gate is None
    assert loads_recognizer(dump_recognizer(recognizer)) == recognizer
    assert "\ngate:" not in dump_recognizer(recognizer)


def test_a_version_2_file_carries_its_gate_and_round_trips(tmp_path: Path) -> None:
    text = GOOD.replace("version: 1", "version: 2") + GATE
    recognizer = load_recognizer(write(tmp_path, "door.yaml", text))
    assert recognizer.gate is not None
    assert recognizer.gate.texts == ("a door", "a wall")
    assert recognizer.gate.threshold == 0.01 and recognizer.gate.fitted
    assert recognizer.gate.provenance.r_eval == 0.95
    assert loads_recognizer(dump_recognizer(recognizer)) == recognizer
    ungated = dataclasses.replace(recognizer, gate=None)
    assert "gate: null" in dump_recognizer(ungated)
    assert loads_recognizer(dump_recognizer(ungated)).gate is None


def test_a_gate_in_a_version_1_file_is_refused_with_the_version_to_write(tmp_path: Path
                                                                          ) -> None:
    error = rejection(tmp_path, GOOD + GATE)
    assert error.field == "gate" and "needs version 2" in str(error)


def test_a_broken_gate_names_the_gate_field(tmp_path: Path) -> None:
    text = GOOD.replace("version: 1", "version: 2") + GATE.replace("weight: -0.5", "weight: 2")
    error = rejection(tmp_path, text)
    assert error.field == "gate.prompts[1].weight"
    missing = GOOD.replace("version: 1", "version: 2") + GATE.replace("  threshold: 0.01\n", "")
    assert rejection(tmp_path, missing).field == "gate.threshold"
