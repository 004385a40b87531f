"""Offline bag evaluation: per-frame decisions and per-state accuracy against labels."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer

import clip_state_recognition
from clip_state_recognition.bags import bag_files as bags
from clip_state_recognition.usecases.bag_evaluation import (
    evaluate_bag,
    format_accuracy_table,
    score_decisions,
)
from clip_state_recognition.core.bank import RecognizerBank, StabilityConfig
from clip_state_recognition.cli import evaluate
from clip_state_recognition.bags.labels import parse_labels
from clip_state_recognition.core.model_spec import ModelRef, ModelSpec
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.core.recognizer_file import (
    Prompt,
    Provenance,
    Recognizer,
    save_recognizer,
)

ORIGIN = 1_700_000_000_000_000_000
SECOND = 1_000_000_000
TINY_CONFIG = Path(clip_state_recognition.__file__).parent / "model_configs" / "tiny-random.json"
COLOURS = {"red": (1.0, 0.0, 0.0), "blue": (0.0, 0.0, 1.0), "green": (0.0, 1.0, 0.0)}


class MeanColourEmbedder:
    """Embeds a frame as its normalised mean colour, a text as its colour's axis."""

    def embed_images(self, images):
        rows = np.array([image.reshape(-1, 3).mean(axis=0) for image in images]) + 1e-6
        return (rows / np.linalg.norm(rows, axis=1, keepdims=True)).astype(np.float32)

    def embed_texts(self, prompts):
        return np.array([COLOURS[text] for text in prompts], dtype=np.float32)


def _recognizer(name: str, true_text: str, false_text: str) -> Recognizer:
    return Recognizer(
        name=name, description="", threshold=0.0, model=ModelRef("mean-colour"),
        prompts=(Prompt(true_text, 1, 1.0), Prompt(false_text, -1, -1.0)),
        provenance=Provenance(method="ALL", fitted=True))


def _colour_frames(sequence):
    for index, colour in enumerate(sequence):
        image = np.zeros((24, 32, 3), np.uint8)
        image[..., "rgb".index(colour[0])] = 200
        yield ORIGIN + index * SECOND, image, "cam"


@pytest.fixture()
def colour_bag(tmp_path):
    bag = tmp_path / "bag"
    # Frames 0-5: red, red, blue, blue, red, green.
    bags.write_image_bag(bag, _colour_frames(["r", "r", "b", "b", "r", "g"]), topic="/cam",
                         encoding="jpeg", compressed=True)
    return bag


def test_evaluation_counts_right_and_wrong_frames_per_state(colour_bag):
    truth = parse_labels({
        "version": 1, "origin_ns": ORIGIN,
        "states": {
            # Truly red at 0-2 s and 4-5 s; the green frame at 5 s is out of view.
            "is_red": {"in_view": [[0, 5]], "holds": [[0, 2], [4, 5]]},
            # Deliberately wrong truth at 3 s: blue is labelled false there.
            "is_blue": {"holds": [[2, 3]]},
            "is_round": {"holds": []},
        }})
    embedder = MeanColourEmbedder()
    bank = RecognizerBank.build([_recognizer("is_red", "red", "blue"),
                                 _recognizer("is_blue", "blue", "red"),
                                 _recognizer("is_green", "green", "red")], embedder)
    result = evaluate_bag(colour_bag, truth, bank, embedder, batch_size=4)
    assert result.names == ("is_red", "is_blue", "is_green")
    assert result.thresholds == (0.0, 0.0, 0.0)
    assert [frame.states[0] for frame in result.frames] == [True, True, False, False, True,
                                                            False]
    assert [frame.stamp_ns for frame in result.frames] == [ORIGIN + i * SECOND
                                                           for i in range(6)]
    red = result.per_state["is_red"]
    assert (red.frames, red.correct, red.out_of_view, red.accuracy) == (5, 5, 1, 1.0)
    blue = result.per_state["is_blue"]
    assert (blue.frames, blue.correct, blue.false_positives) == (6, 5, 1)
    assert blue.accuracy == pytest.approx(5 / 6)
    assert result.unrecognized == ("is_round",)
    assert result.unlabelled == ("is_green",)
    table = format_accuracy_table(result.per_state)
    assert "is_blue" in table and "83.3%" in table and "100.0%" in table


def test_score_decisions_scores_published_states_the_same_way():
    truth = parse_labels({"version": 1, "origin_ns": ORIGIN,
                          "states": {"door_open": {"in_view": [[0, 10]], "holds": [[5, 10]]}}})
    decisions = [(ORIGIN + 1 * SECOND, {"door_open": False}),
                 (ORIGIN + 6 * SECOND, {"door_open": False}),
                 (ORIGIN + 7 * SECOND, {"door_open": True}),
                 (ORIGIN + 12 * SECOND, {"door_open": True})]
    accuracy = score_decisions(decisions, truth)["door_open"]
    assert (accuracy.true_negatives, accuracy.false_negatives, accuracy.true_positives,
            accuracy.out_of_view) == (1, 1, 1, 1)
    assert accuracy.accuracy == pytest.approx(2 / 3)


def test_undecodable_frames_are_skipped_and_reported(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _colour_frames(["r", "b"]), topic="/cam", encoding="png",
                         compressed=True)
    store = bags.typestore()
    broken = tmp_path / "broken"
    message = next(bags.iter_image_messages(bag))[2]
    message.data = message.data[: len(message.data) // 2]
    with Writer(broken, version=9) as writer:
        connection = writer.add_connection("/cam", bags.COMPRESSED_MSGTYPE, typestore=store)
        writer.write(connection, ORIGIN, store.serialize_cdr(message, bags.COMPRESSED_MSGTYPE))
    embedder = MeanColourEmbedder()
    bank = RecognizerBank.build([_recognizer("is_red", "red", "blue")], embedder)
    truth = parse_labels({"version": 1, "states": {"is_red": {"holds": []}}})
    result = evaluate_bag(broken, truth, bank, embedder)
    assert result.frames == ()
    assert len(result.skipped) == 1 and "truncated" in result.skipped[0].reason


def test_cli_bag_mode_prints_per_state_accuracy_and_writes_json(colour_bag, tmp_path, capsys):
    spec = ModelSpec(config=TINY_CONFIG)
    recognizer = replace(_recognizer("is_red", "a red room", "a blue room"),
                         model=spec.model_ref())
    folder = tmp_path / "recognizers"
    folder.mkdir()
    save_recognizer(recognizer, folder / "is_red.yaml")
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps({"version": 1, "origin_ns": ORIGIN,
                                  "states": {"is_red": {"holds": [[0, 2], [4, 5]]}}}))
    parser = argparse.ArgumentParser()
    evaluate.register(parser.add_subparsers())
    out = tmp_path / "result.json"
    args = parser.parse_args(["evaluate", "--bag", str(colour_bag), "--labels", str(labels),
                              "--recognizers", str(folder), "--model-config",
                              str(TINY_CONFIG), "--device", "cpu",
                              "--json", str(out)])
    assert evaluate.run(args) == 0
    printed = capsys.readouterr().out
    assert "6 frames, 1 recognizers" in printed and "is_red" in printed
    document = json.loads(out.read_text())
    assert document["per_state"]["is_red"]["frames"] == 6
    assert len(document["frames"]) == 6
    assert 0.0 <= document["per_state"]["is_red"]["accuracy"] <= 100.0


def test_stability_options_hold_states_as_the_node_would(colour_bag, tmp_path, capsys):
    truth = parse_labels({"version": 1, "origin_ns": ORIGIN,
                          "states": {"is_red": {"holds": [[0, 2], [4, 5]]}}})
    embedder = MeanColourEmbedder()
    bank = RecognizerBank.build([_recognizer("is_red", "red", "blue")], embedder)
    held = evaluate_bag(colour_bag, truth, bank, embedder, batch_size=4,
                        stability=StabilityConfig(consecutive_frames=2))
    # Raw red, red, blue, blue, red, green: the first blue frame and the lone red frame
    # are one vote short of a change.
    assert [frame.raw_states[0] for frame in held.frames] == [True, True, False, False,
                                                              True, False]
    assert [frame.states[0] for frame in held.frames] == [True, True, True, False, False,
                                                          False]
    assert held.per_state["is_red"].correct == 4

    spec = ModelSpec(config=TINY_CONFIG)
    folder = tmp_path / "recognizers"
    folder.mkdir()
    save_recognizer(replace(_recognizer("is_red", "a red room", "a blue room"),
                            model=spec.model_ref()), folder / "is_red.yaml")
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps(truth.to_document()))
    parser = argparse.ArgumentParser()
    evaluate.register(parser.add_subparsers())
    out = tmp_path / "result.json"
    common = ["evaluate", "--bag", str(colour_bag), "--labels", str(labels), "--recognizers",
              str(folder), "--model-config", str(TINY_CONFIG), "--device", "cpu"]
    args = parser.parse_args([*common, "--hysteresis", "0.02", "--consecutive-frames", "3",
                              "--json", str(out)])
    assert evaluate.run(args) == 0
    assert "hysteresis 0.02, 3 consecutive frames" in capsys.readouterr().out
    document = json.loads(out.read_text())
    assert (document["hysteresis"], document["consecutive_frames"]) == (0.02, 3)
    # A recognizer's own setting wins, as stability.<name>.* does on the node.
    args = parser.parse_args([*common, "--consecutive-frames", "3", "--stability",
                              "is_red:-1:1", "--json", str(out)])
    assert evaluate.run(args) == 0
    frames = json.loads(out.read_text())["frames"]
    assert [frame["states"] for frame in frames] == [frame["raw_states"] for frame in frames]
    with pytest.raises(ClipStateError, match="expected NAME:HYSTERESIS:FRAMES"):
        evaluate.run(parser.parse_args([*common, "--stability", "is_red:3"]))
    with pytest.raises(ClipStateError, match="--consecutive-frames must be between 1"):
        evaluate.run(parser.parse_args([*common, "--consecutive-frames", "0"]))


def test_wrong_intervals_are_runs_of_wrong_in_view_frames_broken_by_view_and_truth():
    from clip_state_recognition.bags.labels import parse_labels
    from clip_state_recognition.usecases.bag_evaluation import (format_wrong_intervals,
                                                                wrong_intervals)

    truth = parse_labels({"version": 1, "origin_ns": 0, "states": {"door": {
        "in_view": [[0.0, 3.0], [4.0, 6.0]], "holds": [[1.0, 3.0]]}}})
    second = 1_000_000_000
    decided = {0.0: True, 0.5: True,    # wrong (false there)
               1.0: True, 1.5: False,   # right, then wrong (holds)
               2.0: False, 2.5: True,   # wrong, right
               3.5: False,              # out of view: never wrong
               4.0: True, 4.5: True, 5.5: False}  # wrong, wrong, right
    runs = wrong_intervals(((int(t * second), state) for t, state in decided.items()), truth,
                           "door")
    assert [(run.start_s, run.end_s, run.frames, run.truth) for run in runs] == [
        (0.0, 0.5, 2, False), (1.5, 2.0, 2, True), (4.0, 4.5, 2, False)]
    text = format_wrong_intervals({"door": runs})
    assert "0.00-0.50 s (2, not), 1.50-2.00 s (2, holds), 4.00-4.50 s (2, not)" in text
