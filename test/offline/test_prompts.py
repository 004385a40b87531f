"""The prompt generator (METHOD.md section 3), prompt-spec files and `clip-state prompts`."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
import pytest
from prompts_support import dump_prompt_spec

from clip_state_recognition.cli import prompts as prompts_command
from clip_state_recognition.core.recognizer_file import (
    ModelRef,
    dump_recognizer,
    load_recognizer,
    load_recognizers,
    loads_recognizer,
)
from clip_state_recognition.errors import RecognizerFileError
from clip_state_recognition.offline.prompts import (
    PromptSpec,
    generate,
    indefinite_article,
    load_prompt_spec,
    loads_prompt_spec,
    prompts_from_file,
    shipped_recognizer_name,
)

REPO = Path(__file__).resolve().parents[2]
SPECS = REPO / "recognizers" / "prompt_specs"
VIT_B32 = REPO / "recognizers" / "vit_b32"
PAPER_TASKS = ("room_door_open", "elevator_door_open", "cabinet_door_open",
               "refrigerator_door_open", "microwave_door_open", "transparent_door_open",
               "light_on", "display_on", "handbag_open", "water_running", "kitchen_clean")
DOOR = PromptSpec("door", "open", "closed", articles=("a", "the", "this", "that"),
                  state_expressions=(("opening", "closing"),), wordings=("entrance", "gate"),
                  modifiers=("of the room", "of the house"))


def run_command(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    prompts_command.register(parser.add_subparsers())
    return prompts_command.run(parser.parse_args(["prompts", *argv]))


def test_door_prompts_follow_the_four_axes_from_the_base() -> None:
    assert generate(DOOR) == [
        ("an open door", 1), ("the open door", 1), ("this open door", 1),
        ("that open door", 1), ("an opening door", 1), ("an open entrance", 1),
        ("an open gate", 1), ("an open door of the room", 1), ("an open door of the house", 1),
        ("a closed door", -1), ("the closed door", -1), ("this closed door", -1),
        ("that closed door", -1), ("a closing door", -1), ("a closed entrance", -1),
        ("a closed gate", -1), ("a closed door of the room", -1),
        ("a closed door of the house", -1)]


def test_templates_for_states_after_the_subject_and_mass_nouns() -> None:
    light = PromptSpec("light", "on", "off", template="{subject} that is {state}",
                       wordings=("lamp",), modifiers=("in the room",))
    assert generate(light) == [
        ("a light that is on", 1), ("a lamp that is on", 1),
        ("a light that is on in the room", 1), ("a light that is off", -1),
        ("a lamp that is off", -1), ("a light that is off in the room", -1)]
    water = PromptSpec("water", "running", "still", indefinite=False, articles=("the",))
    assert generate(water) == [("running water", 1), ("the running water", 1),
                               ("still water", -1), ("the still water", -1)]


@pytest.mark.parametrize(("phrase", "article"), [
    ("open door", "an"), ("closed door", "a"), ("elevator door", "an"), ("unit", "a"),
    ("umbrella", "an"), ("hour-long queue", "an"), ("European kitchen", "a"),
    ("one-way door", "a"), ("ideal gate", "an"), ("used bag", "a"), ("honest face", "an"),
])
def test_indefinite_article_follows_the_sound(phrase: str, article: str) -> None:
    assert indefinite_article(phrase) == article


def test_repeats_are_dropped_and_contradictions_rejected() -> None:
    spec = PromptSpec("door", "open", "closed", articles=("a", "an", "the", "the"),
                      wordings=("door",))
    texts = [text for text, _ in generate(spec)]
    assert texts == ["an open door", "the open door", "a closed door", "the closed door"]
    with pytest.raises(RecognizerFileError, match="'an ajar door' is generated for both"):
        generate(PromptSpec("door", "open", "closed",
                            state_expressions=(("ajar", "shut"), ("wide", "ajar"))))


def test_every_paper_task_spec_generates_balanced_distinct_prompts() -> None:
    assert sorted(path.stem for path in SPECS.glob("*.yaml")) == sorted(PAPER_TASKS)
    for task in PAPER_TASKS:
        prompt_file = load_prompt_spec(SPECS / f"{task}.yaml")
        spec = prompt_file.spec
        assert prompt_file.name == task and spec is not None
        texts = prompt_file.texts
        assert len(set(texts)) == len(texts)
        assert (prompt_file.polarity == 1).sum() == (prompt_file.polarity == -1).sum()
        for axis in (spec.articles, spec.state_expressions, spec.wordings, spec.modifiers):
            assert axis, f"{task}: an axis of variation is empty"
        true_texts = [t for t, p in prompt_file.prompts if p == 1]
        false_texts = [t for t, p in prompt_file.prompts if p == -1]
        assert all(spec.true_state in t or any(e[0] in t for e in spec.state_expressions)
                   for t in true_texts), task
        assert all(f" {spec.true_state} " not in f" {t} " for t in false_texts), task
        for text in texts:
            first, rest = text.split(" ", 1)
            if first in ("a", "an"):
                assert first == indefinite_article(rest), text


def test_shipped_vit_b32_recognizers_load_unfitted_and_match_their_specs() -> None:
    recognizers, errors = load_recognizers([VIT_B32],
                                           expected_model=ModelRef("ViT-B-32", "openai"))
    assert errors == []
    # The room door publishes /state/door_open (the design card's topic); the specs keep
    # the paper's task names.
    assert sorted(r.name for r in recognizers) == sorted(
        "door_open" if task == "room_door_open" else task for task in PAPER_TASKS)
    spec_of = {shipped_recognizer_name(task): task for task in PAPER_TASKS}
    for recognizer in recognizers:
        prompt_file = load_prompt_spec(SPECS / f"{spec_of[recognizer.name]}.yaml")
        assert list(recognizer.texts) == prompt_file.texts
        np.testing.assert_array_equal(recognizer.polarity, prompt_file.polarity)
        np.testing.assert_array_equal(recognizer.weights, prompt_file.polarity)
        assert not recognizer.fitted and recognizer.provenance.method == "ALL"
        assert recognizer.description == prompt_file.description


def test_spec_file_rejections_name_file_and_field(tmp_path: Path) -> None:
    cases = {
        "colour: red\n": ("colour", "unknown key"),
        "wordings: entrance\n": ("wordings", "list of strings"),
        "state_expressions: [[opening]]\n": ("state_expressions[0]", "pair"),
        "template: '{subject} is open'\n": ("template", "{state} exactly once"),
        "name: Door-Open\n": ("name", "valid recognizer name"),
        "version: 3\n": ("version", "unsupported schema version 3"),
        "prompts: [{text: an open door, polarity: 1}]\n": ("subject", "unknown key"),
    }
    base = "version: 1\nsubject: door\ntrue_state: open\nfalse_state: closed\n"
    for extra, (field, message) in cases.items():
        key = extra.split(":", 1)[0]
        text = "\n".join(line for line in base.splitlines() if not line.startswith(key))
        path = tmp_path / "spec.yaml"
        path.write_text(f"{text}\n{extra}")
        with pytest.raises(RecognizerFileError) as caught:
            load_prompt_spec(path)
        assert caught.value.field == field, extra
        assert str(path) in str(caught.value) and message in str(caught.value), extra
    path = tmp_path / "lamp.yaml"
    path.write_text("version: 1\nsubject: lamp\ntrue_state: on\nfalse_state: off\n")
    with pytest.raises(RecognizerFileError, match="true_state.*quote the text"):
        load_prompt_spec(path)
    path.write_text("version: 1\nsubject: [lamp\n")
    with pytest.raises(RecognizerFileError, match="lamp.yaml: not valid YAML at line 3"):
        load_prompt_spec(path)
    with pytest.raises(RecognizerFileError, match="gone.yaml: file not found"):
        load_prompt_spec(tmp_path / "gone.yaml")


def test_explicit_prompt_lists_and_spec_round_trip(tmp_path: Path) -> None:
    listed = loads_prompt_spec(
        "version: 1\nname: door_open\nprompts:\n  - {text: open door, polarity: 1}\n"
        "  - {text: closed door, polarity: -1}\n", source="list.yaml")
    assert listed.prompts == (("open door", 1), ("closed door", -1))
    assert loads_prompt_spec(dump_prompt_spec(listed)) == listed
    with pytest.raises(RecognizerFileError, match="'prompts'.*both polarities"):
        loads_prompt_spec("version: 1\nname: a\nprompts: [{text: x, polarity: 1}]\n")
    with pytest.raises(RecognizerFileError, match="'prompts\\[0\\].polarity'"):
        loads_prompt_spec("version: 1\nname: a\nprompts: [{text: x, polarity: 2}]\n")
    spec_file = load_prompt_spec(SPECS / "light_on.yaml")
    assert loads_prompt_spec(dump_prompt_spec(spec_file)) == spec_file


def test_prompts_from_file_reads_specs_and_recognizers(tmp_path: Path) -> None:
    name, texts, polarity = prompts_from_file(SPECS / "handbag_open.yaml")
    assert name == "handbag_open" and texts[0] == "an open handbag"
    assert polarity.dtype == np.int64 and polarity[0] == 1 and polarity[-1] == -1
    recognizer = load_recognizer(VIT_B32 / "handbag_open.yaml")
    assert prompts_from_file(VIT_B32 / "handbag_open.yaml")[1] == list(recognizer.texts)
    unnamed = tmp_path / "sink_full.yml"
    unnamed.write_text("version: 1\nsubject: sink\ntrue_state: full\nfalse_state: empty\n")
    assert prompts_from_file(unnamed)[0] == "sink_full"
    broken = tmp_path / "broken.yaml"
    broken.write_text(dump_recognizer(recognizer).replace("threshold: 0.0", "threshold: x"))
    with pytest.raises(RecognizerFileError, match="broken.yaml: field 'threshold'"):
        prompts_from_file(broken)


def test_prompts_command_prints_and_writes_an_unfitted_recognizer(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "door.yaml"
    assert run_command(str(SPECS / "room_door_open.yaml"), "--out", str(out),
                       "--name", "front_door_open", "--model", "ViT-L-14",
                       "--pretrained", "laion2b_s32b_b82k") == 0
    printed = capsys.readouterr().out
    assert "+1  an open door\n" in printed and "-1  a closed door of the house\n" in printed
    assert "unfitted" in printed
    recognizer = load_recognizer(out, expected_model=ModelRef("ViT-L-14", "laion2b_s32b_b82k"))
    assert recognizer.name == "front_door_open" and recognizer.fitted is False
    assert recognizer.threshold == 0.0 and "placeholder" in recognizer.provenance.notes
    fitted = dump_recognizer(recognizer).replace("fitted: false", "fitted: true")
    out.write_text(fitted)
    with pytest.raises(RecognizerFileError, match="holds a fitted recognizer.*--force"):
        run_command(str(SPECS / "room_door_open.yaml"), "--out", str(out))
    assert load_recognizer(out).fitted
    assert run_command(str(SPECS / "room_door_open.yaml"), "--out", str(out), "--force") == 0
    assert load_recognizer(out).model == ModelRef("ViT-B-32", "openai")
    with pytest.raises(RecognizerFileError, match="'--name'"):
        run_command(str(SPECS / "room_door_open.yaml"), "--name", "Front Door")


def test_the_format_documentation_examples_are_valid() -> None:
    doc = (REPO / "doc" / "RECOGNIZER_FORMAT.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```yaml\n(.*?)```", doc, re.S)
    recognizer = loads_recognizer(blocks[0], source="RECOGNIZER_FORMAT.md")
    assert recognizer.name == "door_open" and recognizer.fitted
    assert recognizer.model.weights_sha256 is not None
    # blocks[1] is the gate section's excerpt ("... as above ..."), not a whole file.
    blocks = [block for block in blocks if "# ... model, threshold" not in block]
    spec_file = loads_prompt_spec(blocks[1], source="RECOGNIZER_FORMAT.md")
    assert spec_file == load_prompt_spec(SPECS / "room_door_open.yaml")
    listing = re.search(r"10 prompts per state:\n\n```\n(.*?)```", doc, re.S).group(1)
    shown = [(text.strip(), int(sign)) for line in listing.splitlines()
             for sign, text in re.findall(r"([+-]1)  (.+?)(?=\s{2,}[+-]1|$)", line)]
    assert sorted(shown) == sorted(spec_file.prompts)
    assert loads_prompt_spec(blocks[2], source="RECOGNIZER_FORMAT.md").name == "door_open"
