"""ClipEmbedder: loading every model form, embedding shapes, the text cache, load errors."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import open_clip
import pytest
import torch
from safetensors.torch import save_file

from clip_state_recognition.core import model_loading
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.errors import ImageDecodeError, ModelLoadError
from clip_state_recognition.core.model_spec import TINY_RANDOM_CONFIG, ModelSpec, file_sha256

torch.set_num_threads(1)

PROMPTS = ["an open door", "a closed door", "the open door of the room"]


def frames(count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    sizes = [(48, 64), (40, 40), (120, 90), (33, 31)]
    return [rng.integers(0, 256, (*sizes[index % len(sizes)], 3), dtype=np.uint8)
            for index in range(count)]


@pytest.fixture(scope="module")
def tiny() -> ClipEmbedder:
    return ClipEmbedder(ModelSpec.tiny_random(), device="cpu")


def tiny_model_with_other_weights(seed: int) -> torch.nn.Module:
    """The tiny architecture with weights unlike the seeded random init."""
    config = json.loads(TINY_RANDOM_CONFIG.read_text())
    torch.manual_seed(seed)
    return open_clip.model.CLIP(**config).eval()


def save_local_dir(model: torch.nn.Module, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    config = json.loads(TINY_RANDOM_CONFIG.read_text())
    (folder / "open_clip_config.json").write_text(json.dumps({"model_cfg": config,
                                                              "preprocess_cfg": {}}))
    save_file({key: value.contiguous() for key, value in model.state_dict().items()},
              folder / "open_clip_model.safetensors")
    return folder


def test_tiny_config_gives_normalised_float32_embeddings(tiny: ClipEmbedder):
    images = tiny.embed_images(frames(5))
    texts = tiny.embed_texts(PROMPTS)
    assert images.shape == (5, tiny.embedding_dim) == (5, 32)
    assert texts.shape == (3, 32)
    assert images.dtype == texts.dtype == np.float32
    assert np.allclose(np.linalg.norm(images, axis=1), 1.0, atol=1e-5)
    assert np.allclose(np.linalg.norm(texts, axis=1), 1.0, atol=1e-5)
    assert tiny.image_size == (32, 32)
    assert tiny.device == "cpu"
    assert tiny.logit_scale == pytest.approx(1 / 0.07, rel=1e-5)


def test_model_ref_names_the_config(tiny: ClipEmbedder):
    assert tiny.model_ref == ModelSpec.tiny_random().model_ref()
    assert tiny.model_ref.name == "tiny-random"
    assert tiny.model_ref.pretrained is None


def test_batch_equals_single_frames(tiny: ClipEmbedder):
    images = frames(4, seed=3)
    batch = tiny.embed_images(images)
    singles = np.stack([tiny.embed_image(image) for image in images])
    assert np.allclose(batch, singles, atol=1e-5)
    assert not np.allclose(batch[0], batch[1], atol=1e-3)


def test_empty_inputs_give_empty_matrices(tiny: ClipEmbedder):
    assert tiny.embed_images([]).shape == (0, 32)
    assert tiny.embed_texts([]).shape == (0, 32)


def test_text_cache_encodes_only_new_prompts(monkeypatch: pytest.MonkeyPatch):
    embedder = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    batches: list[int] = []
    encode_text = embedder.model.encode_text

    def counting_encode_text(tokens, *args, **kwargs):
        batches.append(int(tokens.shape[0]))
        return encode_text(tokens, *args, **kwargs)

    monkeypatch.setattr(embedder.model, "encode_text", counting_encode_text)
    first = embedder.embed_texts(PROMPTS + [PROMPTS[0]])
    assert batches == [3]
    again = embedder.embed_texts(list(reversed(PROMPTS)))
    assert batches == [3]
    assert np.array_equal(again, first[[2, 1, 0]])
    assert np.array_equal(first[0], first[3])
    embedder.embed_texts(["a closed door", "a half-open door"])
    assert batches == [3, 1]
    assert embedder.prompts_encoded == 4


def test_random_init_is_identical_across_instances_and_processes(tiny: ClipEmbedder,
                                                                 tmp_path: Path):
    other = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    images = frames(3)
    assert np.array_equal(tiny.embed_images(images), other.embed_images(images))
    assert np.array_equal(tiny.embed_texts(PROMPTS), other.embed_texts(PROMPTS))
    out = tmp_path / "texts.npy"
    script = ("import sys, numpy, torch; torch.set_num_threads(1); "
              "from clip_state_recognition.core.embedding import ClipEmbedder; "
              "from clip_state_recognition.core.model_spec import ModelSpec; "
              "numpy.save(sys.argv[1], ClipEmbedder(ModelSpec.tiny_random(), device='cpu')"
              f".embed_texts({PROMPTS!r}))")
    subprocess.run([sys.executable, "-c", script, str(out)], check=True,
                   cwd=Path(__file__).resolve().parents[2])
    assert np.allclose(np.load(out), tiny.embed_texts(PROMPTS), atol=1e-6)


def test_loading_leaves_the_callers_rng_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    assert torch.equal(torch.rand(3), expected)


def test_local_dir_folder_loads_its_weights(tiny: ClipEmbedder, tmp_path: Path):
    model = tiny_model_with_other_weights(seed=5)
    folder = save_local_dir(model, tmp_path / "my_clip")
    spec = ModelSpec(name="my-clip", pretrained=None, config=folder)
    loaded = ClipEmbedder(spec, device="cpu")
    tokens = open_clip.get_tokenizer("ViT-B-32", context_length=16)(PROMPTS)
    with torch.inference_mode():
        expected = torch.nn.functional.normalize(model.encode_text(tokens), dim=-1).numpy()
    assert np.allclose(loaded.embed_texts(PROMPTS), expected, atol=1e-5)
    assert not np.allclose(loaded.embed_texts(PROMPTS), tiny.embed_texts(PROMPTS), atol=1e-3)
    assert loaded.model_ref.name == "my-clip"
    assert loaded.model_ref.checkpoint_sha256 == file_sha256(
        (folder / "open_clip_model.safetensors").resolve())


def test_config_json_with_checkpoint_loads_the_checkpoint(tmp_path: Path):
    model = tiny_model_with_other_weights(seed=6)
    checkpoint = tmp_path / "weights.pt"
    torch.save(model.state_dict(), checkpoint)
    spec = ModelSpec(pretrained=None, config=TINY_RANDOM_CONFIG, checkpoint=checkpoint)
    loaded = ClipEmbedder(spec, device="cpu")
    image = frames(1)[0]
    reference = ClipEmbedder(ModelSpec(pretrained=None, config=save_local_dir(
        model, tmp_path / "same")), device="cpu")
    assert np.allclose(loaded.embed_image(image), reference.embed_image(image), atol=1e-5)
    assert loaded.model_ref.checkpoint_sha256 is not None


def test_missing_checkpoint_file_names_the_path(tmp_path: Path):
    missing = tmp_path / "nowhere.safetensors"
    with pytest.raises(ModelLoadError, match="nowhere.safetensors") as caught:
        ClipEmbedder(ModelSpec(pretrained=None, config=TINY_RANDOM_CONFIG, checkpoint=missing),
                     device="cpu")
    assert "\n" not in str(caught.value)
    assert "--checkpoint" in str(caught.value)


def test_checkpoint_for_another_architecture_is_refused(tmp_path: Path):
    checkpoint = tmp_path / "tiny.pt"
    torch.save(tiny_model_with_other_weights(seed=1).state_dict(), checkpoint)
    config = json.loads(TINY_RANDOM_CONFIG.read_text())
    config["embed_dim"] = 16
    wider = tmp_path / "wider.json"
    wider.write_text(json.dumps(config))
    with pytest.raises(ModelLoadError, match=r"tiny\.pt does not fit") as caught:
        ClipEmbedder(ModelSpec(pretrained=None, config=wider, checkpoint=checkpoint),
                     device="cpu")
    assert "\n" not in str(caught.value)


def test_local_dir_without_weights_says_so(tmp_path: Path):
    (tmp_path / "open_clip_config.json").write_text(json.dumps(
        {"model_cfg": json.loads(TINY_RANDOM_CONFIG.read_text())}))
    with pytest.raises(ModelLoadError, match="no weights file"):
        ClipEmbedder(ModelSpec(pretrained=None, config=tmp_path), device="cpu")


def test_broken_config_json_names_the_file(tmp_path: Path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"embed_dim": 32,')
    with pytest.raises(ModelLoadError, match="broken.json: not valid JSON"):
        ClipEmbedder(ModelSpec(pretrained=None, config=broken), device="cpu")
    not_clip = tmp_path / "not_clip.json"
    not_clip.write_text('{"embed_dim": 32}')
    with pytest.raises(ModelLoadError, match="not_clip.json: needs 'embed_dim', 'vision_cfg'"):
        ClipEmbedder(ModelSpec(pretrained=None, config=not_clip), device="cpu")


def test_unknown_model_name_is_named_with_suggestions():
    with pytest.raises(ModelLoadError, match=r"'ViT-B-33' is not an open_clip architecture.*"
                                             r"ViT-B-32"):
        ClipEmbedder(ModelSpec(name="ViT-B-33", pretrained=None), device="cpu")


def test_unknown_pretrained_tag_lists_the_known_ones():
    with pytest.raises(ModelLoadError, match=r"ViT-B-32: unknown pretrained tag 'nope'.*openai"):
        ClipEmbedder(ModelSpec(pretrained="nope"), device="cpu")


def _no_download(*args, **kwargs):
    raise AssertionError("a download was attempted")


def test_pretrained_weights_without_network_fail_at_once(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(model_loading, "_hub_cached_file", lambda repo_and_file: None)
    monkeypatch.setattr(model_loading.open_clip_pretrained, "download_pretrained", _no_download)

    def unreachable(*args, **kwargs):
        raise OSError("Name or service not known")

    for name in ("HF_HUB_OFFLINE", "HTTPS_PROXY", "https_proxy", "ALL_PROXY", "all_proxy"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(socket, "create_connection", unreachable)
    with pytest.raises(ModelLoadError) as caught:
        ClipEmbedder(ModelSpec(), device="cpu")
    message = str(caught.value)
    assert "ViT-B-32/openai" in message and "network is unreachable" in message
    assert "--checkpoint PATH" in message and "model_checkpoint" in message
    assert "\n" not in message


def test_hf_hub_offline_skips_the_network(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(model_loading, "_hub_cached_file", lambda repo_and_file: None)
    monkeypatch.setattr(model_loading.open_clip_pretrained, "download_pretrained", _no_download)
    monkeypatch.setattr(socket, "create_connection", _no_download)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(ModelLoadError, match="ViT-B-32/openai: weights are not in the local"):
        ClipEmbedder(ModelSpec(), device="cpu")


def test_fp16_on_cpu_is_refused_and_bf16_runs():
    with pytest.raises(ModelLoadError, match="'fp16' needs a CUDA device"):
        ClipEmbedder(ModelSpec.tiny_random(), device="cpu", precision="fp16")
    with pytest.raises(ModelLoadError, match="precision 'fp64' is not one of"):
        ClipEmbedder(ModelSpec.tiny_random(), device="cpu", precision="fp64")
    full = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    half = ClipEmbedder(ModelSpec.tiny_random(), device="cpu", precision="bf16")
    images = frames(2)
    low = half.embed_images(images)
    assert low.dtype == np.float32
    assert np.allclose(np.linalg.norm(low, axis=1), 1.0, atol=1e-5)
    assert np.all(np.sum(low * full.embed_images(images), axis=1) > 0.98)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_cuda_is_refused():
    with pytest.raises(ModelLoadError, match="device 'cuda' requested but torch sees no CUDA"):
        ClipEmbedder(ModelSpec.tiny_random(), device="cuda")


def test_auto_device_picks_what_is_available():
    embedder = ClipEmbedder(ModelSpec.tiny_random())
    assert embedder.device == ("cuda" if torch.cuda.is_available() else "cpu")


def test_non_rgb_frames_are_refused(tiny: ClipEmbedder):
    with pytest.raises(ImageDecodeError, match="image 1"):
        tiny.embed_images([frames(1)[0], np.zeros((10, 10), np.uint8)])


def test_quickgelu_tags_get_the_activation_they_were_trained_with(
        monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(model_loading, "_pretrained_weights",
                        lambda name, tag: ("cached-weights", {"quick_gelu": True}))
    monkeypatch.setattr(model_loading, "_load_checkpoint", lambda model, path, label: None)
    embedder = ClipEmbedder(ModelSpec(name="ViT-B-32", pretrained="openai"), device="cpu")
    activations = {type(module).__name__ for module in embedder.model.modules()}
    assert "QuickGELU" in activations and "GELU" not in activations
    assert embedder.model_ref.describe() == "ViT-B-32/openai"
