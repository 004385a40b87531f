"""Model identity by weights: a named tag and a local copy of its weights are one model.

The named tag is served from a pre-filled Hugging Face cache in ``tmp_path`` (open_clip
resolves a tag's ``hf_hub`` entry through ``huggingface_hub.hf_hub_download``, which the
embedder calls with ``local_files_only=True``); the tag itself is a fake one registered for
the tiny test architecture, since no real tag's weights can be downloaded here.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import huggingface_hub.constants
import numpy as np
import open_clip
import pytest
import torch
from open_clip import pretrained as open_clip_pretrained
from safetensors.torch import save_file

from clip_state_recognition.core import weights_fingerprint as fingerprinting
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.weights_fingerprint import weights_fingerprint
from clip_state_recognition.core.model_spec import TINY_RANDOM_CONFIG, ModelRef, ModelSpec
from clip_state_recognition.core.recognizer_file import (
    Prompt,
    Provenance,
    Recognizer,
    load_recognizer,
    load_recognizers,
    save_recognizer,
)
from clip_state_recognition.errors import RecognizerFileError

REPO = Path(__file__).resolve().parents[2]
ARCHITECTURE = "tiny-tagged"
TAG = "fake_laion"
HUB_REPO = "fake-org/tiny-tagged"


def tiny_weights(seed: int) -> dict[str, torch.Tensor]:
    config = json.loads(TINY_RANDOM_CONFIG.read_text())
    torch.manual_seed(seed)
    model = open_clip.model.CLIP(**config)
    return {key: value.detach().contiguous() for key, value in model.state_dict().items()}


@pytest.fixture()
def tagged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, torch.Tensor]:
    """Register ``tiny-tagged``/``fake_laion`` and pre-fill the hub cache with its weights."""
    config_file = tmp_path / "configs" / f"{ARCHITECTURE}.json"
    config_file.parent.mkdir()
    shutil.copy(TINY_RANDOM_CONFIG, config_file)
    open_clip.add_model_config(config_file)
    monkeypatch.setitem(open_clip_pretrained._PRETRAINED, ARCHITECTURE,
                        {TAG: {"hf_hub": f"{HUB_REPO}/", "url": "", "quick_gelu": True}})
    weights = tiny_weights(seed=11)
    hub = tmp_path / "hub"
    repo_folder = hub / f"models--{HUB_REPO.replace('/', '--')}"
    commit = "0123456789abcdef0123456789abcdef01234567"
    snapshot = repo_folder / "snapshots" / commit
    snapshot.mkdir(parents=True)
    (repo_folder / "refs").mkdir()
    (repo_folder / "refs" / "main").write_text(commit)
    save_file(weights, snapshot / "open_clip_model.safetensors")
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(hub))
    return weights


def save_pt(weights: dict[str, torch.Tensor], path: Path) -> Path:
    torch.save(weights, path)
    return path


def recognizer_for(model: ModelRef, name: str = "door_open") -> Recognizer:
    return Recognizer(name=name, description="", threshold=0.0,
                      prompts=(Prompt("an open door", 1, 1.0), Prompt("a closed door", -1, 1.0)),
                      model=model, provenance=Provenance(method="ALL", fitted=True))


def test_one_fingerprint_for_pt_safetensors_and_wrapped_checkpoints(tmp_path: Path):
    weights = tiny_weights(seed=3)
    safetensors = tmp_path / "w.safetensors"
    save_file(weights, safetensors)
    fingerprints = {
        weights_fingerprint(save_pt(weights, tmp_path / "w.pt")),
        weights_fingerprint(safetensors),
        weights_fingerprint(save_pt(dict(reversed(weights.items())), tmp_path / "rev.pt")),
        weights_fingerprint(save_pt({"state_dict": weights, "epoch": 3}, tmp_path / "s.pt")),
        weights_fingerprint(save_pt({f"module.{k}": v for k, v in weights.items()},
                                    tmp_path / "ddp.bin")),
    }
    assert len(fingerprints) == 1
    assert len(fingerprints.pop()) == 64


def test_fp16_weights_and_their_fp32_copy_are_one_model_other_weights_are_not(tmp_path):
    half = {key: value.half() if value.is_floating_point() else value
            for key, value in tiny_weights(seed=3).items()}
    full = {key: value.float() if value.is_floating_point() else value
            for key, value in half.items()}
    save_file(half, tmp_path / "half.safetensors")
    assert weights_fingerprint(tmp_path / "half.safetensors") == weights_fingerprint(
        save_pt(full, tmp_path / "full.pt"))
    other = tiny_weights(seed=4)
    assert weights_fingerprint(save_pt(other, tmp_path / "other.pt")) != weights_fingerprint(
        tmp_path / "full.pt")


def test_fingerprints_are_cached_on_disk_by_path_size_and_mtime(tmp_path: Path,
                                                                 monkeypatch):
    cache = tmp_path / "cache.json"
    monkeypatch.setenv(fingerprinting.CACHE_ENV, str(cache))
    path = save_pt(tiny_weights(seed=5), tmp_path / "w.pt")
    first = weights_fingerprint(path)
    assert first in json.loads(cache.read_text()).values()
    monkeypatch.setattr(fingerprinting, "_memory", {})
    monkeypatch.setattr(fingerprinting, "_compute",
                        lambda path: pytest.fail("the cached fingerprint was recomputed"))
    assert weights_fingerprint(path) == first
    save_pt(tiny_weights(seed=6), path)
    os.utime(path, ns=(1, 1))
    monkeypatch.undo()
    monkeypatch.setenv(fingerprinting.CACHE_ENV, str(cache))
    assert weights_fingerprint(path) != first


def test_named_tag_and_local_copies_get_one_fingerprint_and_the_same_embeddings(
        tagged, tmp_path: Path):
    from_tag = ClipEmbedder(ModelSpec(name=ARCHITECTURE, pretrained=TAG), device="cpu")
    pt = save_pt(tagged, tmp_path / "copy.pt")
    safetensors = tmp_path / "copy.safetensors"
    save_file(tagged, safetensors)
    copies = [ClipEmbedder(ModelSpec(name=ARCHITECTURE, pretrained=TAG, checkpoint=path),
                           device="cpu") for path in (pt, safetensors)]
    plain = ClipEmbedder(ModelSpec(name=ARCHITECTURE, pretrained=None, checkpoint=pt),
                         device="cpu")
    assert from_tag.model_ref.pretrained == TAG and from_tag.model_ref.weights_sha256
    fingerprints = {embedder.model_ref.weights_sha256 for embedder in [from_tag, *copies, plain]}
    assert fingerprints == {from_tag.model_ref.weights_sha256}
    frame = np.random.default_rng(0).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    for copy in copies:
        assert copy.model_ref.describe() == f"{ARCHITECTURE}/{TAG}"
        np.testing.assert_allclose(copy.embed_image(frame), from_tag.embed_image(frame),
                                   atol=1e-6)


def test_a_local_copy_of_a_tag_is_built_as_the_tag_needs(tagged, tmp_path: Path):
    copy = ClipEmbedder(ModelSpec(name=ARCHITECTURE, pretrained=TAG,
                                  checkpoint=save_pt(tagged, tmp_path / "copy.pt")),
                        device="cpu")
    activations = {type(module).__name__ for module in copy.model.modules()}
    assert "QuickGELU" in activations


def test_recognizers_made_either_way_load_on_the_other(tagged, tmp_path: Path):
    from_tag = ClipEmbedder(ModelSpec(name=ARCHITECTURE, pretrained=TAG), device="cpu")
    local = ClipEmbedder(ModelSpec(name="my-robot-copy", pretrained=None,
                                   checkpoint=save_pt(tagged, tmp_path / "copy.pt"),
                                   config=TINY_RANDOM_CONFIG), device="cpu")
    assert local.model_ref.name != from_tag.model_ref.name
    save_recognizer(recognizer_for(from_tag.model_ref), tmp_path / "tag.yaml")
    save_recognizer(recognizer_for(local.model_ref), tmp_path / "local.yaml")
    assert "weights_sha256: " + str(from_tag.model_ref.weights_sha256) in (
        tmp_path / "tag.yaml").read_text()
    assert load_recognizer(tmp_path / "tag.yaml", expected_model=local.model_ref)
    assert load_recognizer(tmp_path / "local.yaml", expected_model=from_tag.model_ref)


def test_other_weights_under_the_same_name_and_tag_are_refused(tagged, tmp_path: Path):
    impostor = ModelSpec(name=ARCHITECTURE, pretrained=TAG,
                         checkpoint=save_pt(tiny_weights(seed=12), tmp_path / "other.pt"))
    made_for_tag = ClipEmbedder(ModelSpec(name=ARCHITECTURE, pretrained=TAG), device="cpu")
    save_recognizer(recognizer_for(made_for_tag.model_ref), tmp_path / "door.yaml")
    with pytest.raises(RecognizerFileError, match="weights") as caught:
        load_recognizer(tmp_path / "door.yaml", expected_model=impostor.model_ref())
    assert f"{ARCHITECTURE}/{TAG}" in str(caught.value)


def test_files_without_a_fingerprint_keep_matching_by_name_and_tag(tmp_path: Path):
    checkpoint = save_pt(tiny_weights(seed=7), tmp_path / "vit.pt")
    offline_robot = ModelSpec(name="ViT-B-32", pretrained="openai", checkpoint=checkpoint)
    reference = offline_robot.model_ref()
    assert (reference.name, reference.pretrained) == ("ViT-B-32", "openai")
    assert reference.weights_sha256 == weights_fingerprint(checkpoint)
    # The shipped ViT-B-32/openai recognizers record no fingerprint: name and tag decide.
    recognizers, errors = load_recognizers([REPO / "recognizers" / "vit_b32"],
                                           expected_model=reference)
    assert errors == [] and len(recognizers) >= 10
    # Weights given without the tag are other weights as far as such a file can tell.
    untagged = ModelSpec(name="ViT-B-32", pretrained=None, checkpoint=checkpoint).model_ref()
    _, errors = load_recognizers([REPO / "recognizers" / "vit_b32"], expected_model=untagged)
    assert errors and all("made for model ViT-B-32/openai" in str(error) for error in errors)


def test_fixture_recognizers_from_before_the_fingerprint_still_load(tmp_path: Path):
    reference = ModelSpec.fixture().model_ref()
    assert reference.weights_sha256 and reference.checkpoint_sha256
    for path in sorted((REPO / "recognizers" / "fixture").glob("*.yaml")):
        text = path.read_text()
        assert f"weights_sha256: {reference.weights_sha256}" in text, path.name
        older = "".join(line for line in text.splitlines(keepends=True)
                        if "weights_sha256" not in line)
        (tmp_path / path.name).write_text(older)
    recognizers, errors = load_recognizers([tmp_path], expected_model=reference)
    assert errors == [] and len(recognizers) == 12
    assert all(recognizer.model.weights_sha256 is None for recognizer in recognizers)


def test_matching_rules_in_order():
    named = ModelRef("ViT-B-32", "openai", None, "a" * 64)
    local = ModelRef("my-copy", None, "c" * 64, "a" * 64)
    assert named.matches(local) and local.matches(named)
    assert not named.matches(ModelRef("ViT-B-32", "openai", None, "b" * 64))
    assert ModelRef("x", None, "c" * 64).matches(ModelRef("y", None, "c" * 64, "d" * 64))
    assert ModelRef("ViT-B-32", "openai").matches(named)
    assert not ModelRef("ViT-B-32", "openai").matches(local)
