"""Model identity: which recognizer files are valid for which loaded model."""

from __future__ import annotations

from pathlib import Path

from clip_state_recognition.core.model_spec import FIXTURE_DIR, ModelRef, ModelSpec


def test_fixture_folder_matches_however_it_is_named() -> None:
    by_shortcut = ModelSpec.fixture().model_ref()
    by_folder = ModelSpec(pretrained=None, config=FIXTURE_DIR).model_ref()
    assert by_shortcut.checkpoint_sha256 and by_shortcut.matches(by_folder)


def test_other_weights_of_the_same_name_do_not_match() -> None:
    made_for = ModelRef("fixture-clip", None, "a" * 64)
    assert not made_for.matches(ModelRef("fixture-clip", None, "b" * 64))


def test_named_models_compare_name_and_tag() -> None:
    vit = ModelRef("ViT-B-32", "openai")
    assert vit.matches(ModelRef("ViT-B-32", "openai"))
    assert not vit.matches(ModelRef("ViT-B-32", "laion2b_s34b_b79k"))
    assert not vit.matches(ModelRef("ViT-B-16", "openai"))


def test_model_options_name_the_same_spec_for_the_cli_and_the_node(tmp_path):
    weights = tmp_path / "weights.bin"
    assert ModelSpec.from_options() == ModelSpec()
    assert ModelSpec.from_options(name="", pretrained="openai") == ModelSpec()
    assert ModelSpec.from_options(name="RN50", pretrained="yfcc15m") == ModelSpec(
        name="RN50", pretrained="yfcc15m")
    for random_init in ("none", "None", "", " "):
        assert ModelSpec.from_options(pretrained=random_init).pretrained is None
    local_copy = ModelSpec.from_options(pretrained="openai", checkpoint=str(weights), config="")
    assert local_copy == ModelSpec(pretrained="openai", checkpoint=weights)
    other_weights = ModelSpec.from_options(checkpoint=str(weights))
    assert other_weights == ModelSpec(pretrained=None, checkpoint=weights)
    assert ModelSpec.from_options(pretrained="none", checkpoint=str(weights)).pretrained is None
    home = ModelSpec.from_options(config="~/models/mine.json")
    assert home.config == Path("~/models/mine.json").expanduser() and home.pretrained is None
