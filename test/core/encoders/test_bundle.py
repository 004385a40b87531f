"""The torch-free encoder bundle: ``clip-state export --bundle``, then the demo bag decided in
a process where torch and open_clip cannot be imported, against torch fp32's decisions."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from clip_state_recognition.bags.bag_files import list_image_topics
from clip_state_recognition.fixture.demo_patrol import DEMO_BAG
from clip_state_recognition.fixture.encoder_frames import (FIXTURE_RECOGNIZERS, demo_bag_frames,
                                                         fixture_recognizers)
from clip_state_recognition.cli.main import main
from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.encoders.exported import BundleEmbedder
from clip_state_recognition.core.model_spec import FIXTURE_DIR, ModelRef, ModelSpec
from clip_state_recognition.errors import ModelLoadError
from clip_state_recognition.usecases.decision_agreement import compare_decisions

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[3]

TORCH_FREE_SCRIPT = textwrap.dedent("""
    import sys

    class NoTorch:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "open_clip", "torchvision"):
                raise ImportError(f"{name} is blocked in this test")
            return None

    sys.meta_path.insert(0, NoTorch())
    import numpy as np
    from clip_state_recognition.bags.bag_files import iter_image_messages
    from clip_state_recognition.core.bank import RecognizerBank
    from clip_state_recognition.core.encoders.exported import BundleEmbedder
    from clip_state_recognition.core.image_decode import decode_image_message
    from clip_state_recognition.core.recognizer_file import load_recognizers

    bundle_dir, backend, recognizers_dir, bag, out = sys.argv[1:6]
    embedder = BundleEmbedder(bundle_dir, backend=backend, precision="fp32", threads=1)
    recognizers, errors = load_recognizers([recognizers_dir],
                                           expected_model=embedder.model_ref)
    assert not errors, errors
    bank = RecognizerBank.build(recognizers, embedder)
    frames = [decode_image_message(message) for _, _, message in iter_image_messages(bag)]
    embeddings = embedder.embed_images(frames)
    assert "torch" not in sys.modules and "open_clip" not in sys.modules
    np.savez(out, embeddings=embeddings, names=np.asarray(bank.names))
""")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("bundle")
    code = main(["export", "--model-config", str(FIXTURE_DIR), "--bundle", str(root / "b"),
                 "--recognizers", str(FIXTURE_RECOGNIZERS), "--cache-dir", str(root / "c"),
                 "--threads", "1"])
    assert code == 0
    return root / "b"


def test_bundle_holds_the_tower_the_prompts_and_the_identity(bundle: Path):
    manifest = json.loads((bundle / "bundle.json").read_text())
    assert manifest["identity"].startswith("weights:")
    assert manifest["model_ref"]["checkpoint_sha256"] == \
        ModelSpec.fixture().model_ref().checkpoint_sha256
    assert manifest["model_ref"]["weights_sha256"] == \
        ModelSpec.fixture().model_ref().weights_sha256
    assert sorted(manifest["recognizers"]) == sorted(r.name for r in fixture_recognizers())
    assert manifest["parity_min_cosine"]["onnxruntime fp32"] >= 0.9999
    assert manifest["parity_min_cosine"]["onnxruntime int8"] >= 0.995
    assert (bundle / "image_fp32.onnx").is_file() and (bundle / "image_int8.onnx").is_file()


def test_bundle_accepts_recognizers_made_for_the_same_weights_under_another_name(bundle: Path):
    embedder = BundleEmbedder(bundle, backend="onnxruntime", precision="fp32", threads=1)
    weights = ModelSpec.fixture().model_ref().weights_sha256
    assert weights is not None and embedder.model_ref.weights_sha256 == weights
    named_tag = ModelRef("ViT-B-32", "openai", weights_sha256=weights)
    assert named_tag.matches(embedder.model_ref)
    assert not ModelRef("ViT-B-32", "openai", weights_sha256="ab" * 32).matches(
        embedder.model_ref)


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_bundle_without_torch_decides_the_demo_bag_like_torch(bundle: Path, tmp_path: Path,
                                                              backend: str):
    out = tmp_path / "decisions.npz"
    result = subprocess.run(
        [sys.executable, "-c", TORCH_FREE_SCRIPT, str(bundle), backend,
         str(FIXTURE_RECOGNIZERS), str(DEMO_BAG), str(out)],
        capture_output=True, text=True, timeout=300, cwd=REPO,
        env={"PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert result.returncode == 0, result.stderr[-2000:]
    stored = np.load(out)
    reference = ClipEmbedder(ModelSpec.fixture(), device="cpu", threads=1)
    bank = RecognizerBank.build(fixture_recognizers(), reference)
    assert tuple(stored["names"]) == bank.names
    frames = demo_bag_frames()
    agreement = compare_decisions(bank, reference.embed_images(frames.images),
                                  stored["embeddings"], frames.labels)
    assert agreement.frames == len(frames.images) == bag_image_count(DEMO_BAG)
    assert agreement.fraction >= 0.99, agreement.differences[:5]


def test_a_prompt_missing_from_the_bundle_says_to_re_export(bundle: Path):
    embedder = BundleEmbedder(bundle, threads=1)
    assert embedder.embed_texts([embedder.prompts[0]]).shape == (1, embedder.embedding_dim)
    with pytest.raises(ModelLoadError, match="not in it.*re-export the bundle"):
        embedder.embed_texts(["a prompt no recognizer has"])
    with pytest.raises(ModelLoadError, match="no readable bundle.json"):
        BundleEmbedder(bundle.parent / "missing")


def bag_image_count(bag: Path) -> int:
    """How many image messages the bag's (single) image topic holds."""
    (topic,) = list_image_topics(bag)
    return topic.count
