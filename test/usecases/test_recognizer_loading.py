"""The node's recognizer loading (ROS-free): what it logs, keeps, refuses and answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.recognizer_file import (
    ModelRef,
    Prompt,
    Provenance,
    Recognizer,
    save_recognizer,
)
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.usecases.recognizer_loading import (
    read_recognizers,
    recognizers_problem,
    reload_line,
)


MODEL = ModelRef("ViT-B-32", "openai")


class ModelEmbedder:
    """A text embedder for ``model_ref``: one fixed unit vector per prompt."""

    def __init__(self, model_ref: ModelRef = MODEL):
        self.model_ref = model_ref

    def embed_texts(self, prompts: list[str]) -> np.ndarray:
        rows = np.zeros((len(prompts), 4), dtype=np.float32)
        for index, text in enumerate(prompts):
            rows[index, len(text) % 4] = 1.0
        return rows


def make_recognizer(name: str, texts: list[str], weights: list[float]) -> Recognizer:
    prompts = tuple(Prompt(text, 1 if weight >= 0 else -1, weight)
                    for text, weight in zip(texts, weights))
    return Recognizer(name=name, description="", prompts=prompts, threshold=0.0,
                      model=MODEL, provenance=Provenance("OPT-2", fitted=True))


def test_a_broken_file_is_one_error_line_and_the_others_still_load(tmp_path: Path) -> None:
    save_recognizer(make_recognizer("door_open", ["a door", "a wall"], [1.0, -1.0]),
                    tmp_path / "door_open.yaml")
    (tmp_path / "broken.yaml").write_text("name: [unclosed")
    errors: list[str] = []
    warnings: list[str] = []
    load = read_recognizers([tmp_path], ModelEmbedder(), error=errors.append,
                            warning=warnings.append)
    assert [recognizer.name for recognizer in load.require()] == ["door_open"]
    assert len(load.rejected) == 1 and "broken.yaml" in load.rejected[0]
    assert errors == [f"recognizer skipped: {load.rejected[0]}"]
    assert warnings == []
    bank = RecognizerBank.build(load.recognizers, ModelEmbedder())
    assert reload_line(bank, encoded=2, rejected=load.rejected) == (
        "loaded 1 recognizer(s): door_open; 2 prompt(s), 2 newly encoded, 0 cached; "
        f"1 rejected: {load.rejected[0]}")


def test_no_valid_recognizer_names_the_paths_and_model_and_what_to_set(tmp_path: Path) -> None:
    other = ModelEmbedder(ModelRef("ViT-L-14", "openai"))
    save_recognizer(make_recognizer("door_open", ["a door"], [1.0]), tmp_path / "door.yaml")
    load = read_recognizers([tmp_path], other, error=lambda line: None,
                            warning=lambda line: None)
    assert load.recognizers == [] and len(load.rejected) == 1
    with pytest.raises(ClipStateError, match=r"no valid recognizer in .* for model ViT-L-14.*"
                       r"\(1 rejected, see above\); set the recognizers parameter"):
        load.require()
    assert recognizers_problem([tmp_path], other) == (
        "no valid recognizer: " + load.rejected[0])
    assert recognizers_problem([tmp_path], ModelEmbedder()) is None


def test_a_new_recognizers_value_a_bundle_cannot_score_is_refused_before_it_is_set(
        tmp_path: Path) -> None:
    class BundleLike(ModelEmbedder):
        prompts = ("a door", "a wall")

    save_recognizer(make_recognizer("light_on", ["a lamp"], [1.0]), tmp_path / "light.yaml")
    problem = recognizers_problem([tmp_path], BundleLike())
    assert problem is not None and problem.startswith("no valid recognizer: ")
    assert "'light_on'" in problem and "not in the encoder bundle" in problem
    save_recognizer(make_recognizer("door_open", ["a door", "a wall"], [1.0, -1.0]),
                    tmp_path / "door.yaml")
    assert recognizers_problem([tmp_path], BundleLike()) is None
