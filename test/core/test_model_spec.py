"""Model identity: which recognizer files are valid for which loaded model."""

from __future__ import annotations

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
