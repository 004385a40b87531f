"""Which CLIP model to load, and how a recognizer file names the model it was made for.

No torch here: recognizer files and the CLI can name and compare models without loading one.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

DEFAULT_MODEL_NAME = "ViT-B-32"
DEFAULT_PRETRAINED = "openai"
FIXTURE_DIR = Path(__file__).resolve().parents[1] / "models" / "fixture_clip"
"""The shipped fixture model (an open_clip ``local-dir`` folder); not a real CLIP."""
TINY_RANDOM_CONFIG = Path(__file__).resolve().parents[1] / "model_configs" / "tiny-random.json"
"""A tiny open_clip config (embed_dim 32, 32 px input) for plumbing tests; random init."""
LOCAL_DIR_WEIGHT_NAMES = ("open_clip_model.safetensors", "open_clip_pytorch_model.bin")
NO_PRETRAINED = ("none", "")
"""Pretrained tags that ask for random init."""


@dataclass(frozen=True)
class ModelRef:
    """The model a recognizer's weights and threshold are valid for.

    Attributes:
        name: open_clip model name (``ViT-B-32``) or the name of a local model config.
        pretrained: open_clip pretrained tag (``openai``): the weights are that tag's, whether
            open_clip fetched them or they were given as a local copy; ``None`` for other
            local weights.
        checkpoint_sha256: SHA-256 of the local weights file's bytes, or ``None``. Kept for
            files written before ``weights_sha256`` existed.
        weights_sha256: Fingerprint of the weights themselves (the state dict's tensors,
            whatever file format held them;
            :mod:`~clip_state_recognition.core.weights_fingerprint`),
            or ``None`` when unknown (random init, files written before it existed).
    """

    name: str
    pretrained: str | None = None
    checkpoint_sha256: str | None = None
    weights_sha256: str | None = None

    def matches(self, other: ModelRef) -> bool:
        """Whether recognizers made for ``self`` are valid on ``other``.

        The first rule both sides can answer decides:

        1. both carry ``weights_sha256``: the weights are the model's identity, so a named tag
           and a local copy of its weights (``.pt`` or ``.safetensors``) match, and the name
           is only a label;
        2. both carry ``checkpoint_sha256`` (older files): the weights files are
           byte-identical;
        3. otherwise the name and the pretrained tag must agree.
        """
        if self.weights_sha256 and other.weights_sha256:
            return self.weights_sha256 == other.weights_sha256
        if self.checkpoint_sha256 and other.checkpoint_sha256:
            return self.checkpoint_sha256 == other.checkpoint_sha256
        return self.name == other.name and self.pretrained == other.pretrained

    def describe(self) -> str:
        """A short human-readable form, e.g. ``ViT-B-32/openai``."""
        if self.pretrained:
            return f"{self.name}/{self.pretrained}"
        if self.weights_sha256:
            return f"{self.name}@weights:{self.weights_sha256[:12]}"
        if self.checkpoint_sha256:
            return f"{self.name}@sha256:{self.checkpoint_sha256[:12]}"
        return f"{self.name} (random init)"

    def identity(self) -> str:
        """:meth:`describe` plus the weights fingerprint, when known (for mismatch messages)."""
        if self.weights_sha256 and "@weights:" not in self.describe():
            return f"{self.describe()} (weights {self.weights_sha256[:12]})"
        return self.describe()


@lru_cache(maxsize=16)
def file_sha256(path: Path) -> str:
    """SHA-256 hex digest of a file (cached per path)."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class ModelSpec:
    """How to obtain a CLIP model: an open_clip name and pretrained tag (the default), a local
    ``checkpoint``, or a local ``config`` (where each form's weights come from:
    :mod:`~clip_state_recognition.core.model_loading`).

    Attributes:
        name: open_clip model name; ignored when ``config`` is given.
        pretrained: open_clip pretrained tag, or ``None`` for no download.
        checkpoint: Path of a local weights file, or ``None``.
        config: Path of a model-config JSON or a ``local-dir`` folder, or ``None``.
    """

    name: str = DEFAULT_MODEL_NAME
    pretrained: str | None = DEFAULT_PRETRAINED
    checkpoint: Path | None = None
    config: Path | None = None

    @classmethod
    def from_options(cls, *, name: str | None = None, pretrained: str | None = None,
                     checkpoint: str | Path | None = None,
                     config: str | Path | None = None) -> ModelSpec:
        """The spec that the model options name (``clip-state --model ...``, node ``model_*``).

        Args:
            name: open_clip model name; ``None`` or ``""`` for ``ViT-B-32``.
            pretrained: open_clip pretrained tag; ``None`` for ``openai`` (for none with a
                local checkpoint), ``"none"`` or ``""`` for random init. With a checkpoint, a
                tag names a local copy of that tag's weights; ignored with a model config.
            checkpoint: Local weights file; ``None`` or ``""`` for none; ``~`` is expanded.
            config: Local model-config JSON or ``local-dir`` folder; ``None`` or ``""`` for
                none; ``~`` is expanded.
        """
        checkpoint_path = _optional_path(checkpoint)
        config_path = _optional_path(config)
        tag: str | None
        if config_path is not None or (
                pretrained is not None and pretrained.strip().lower() in NO_PRETRAINED):
            tag = None
        elif pretrained is None:
            tag = None if checkpoint_path is not None else DEFAULT_PRETRAINED
        else:
            tag = pretrained.strip()
        return cls(name=(name or "").strip() or DEFAULT_MODEL_NAME, pretrained=tag,
                   checkpoint=checkpoint_path, config=config_path)

    @classmethod
    def fixture(cls) -> ModelSpec:
        """The fixture model shipped with the package (trained on rendered scenes)."""
        return cls(name="fixture-clip", pretrained=None, config=FIXTURE_DIR)

    @classmethod
    def tiny_random(cls) -> ModelSpec:
        """The tiny randomly initialised test model (same weights in every process)."""
        return cls(pretrained=None, config=TINY_RANDOM_CONFIG)

    def weights_path(self) -> Path | None:
        """The local weights file this spec loads, if any."""
        if self.checkpoint is not None:
            return Path(self.checkpoint)
        if self.config is not None and Path(self.config).is_dir():
            for candidate in LOCAL_DIR_WEIGHT_NAMES:
                if (Path(self.config) / candidate).is_file():
                    return Path(self.config) / candidate
        return None

    def display_name(self) -> str:
        """The model's name as recognizer files record it."""
        if self.config is not None:
            return self.name if self.name != DEFAULT_MODEL_NAME else Path(self.config).stem
        return self.name

    def local_copy_of_tag(self) -> bool:
        """Whether ``checkpoint`` is a local copy of the named ``pretrained`` tag's weights.

        A checkpoint given together with an open_clip name and tag (and no ``config``) holds
        that tag's weights: it is built as the tag needs (e.g. QuickGELU for ``openai``) and
        recorded under the tag's name.
        """
        return self.checkpoint is not None and self.config is None and bool(self.pretrained)

    def model_ref(self) -> ModelRef:
        """The :class:`ModelRef` recognizers made with this model record.

        Local weights are fingerprinted (:func:`~clip_state_recognition.core.weights_fingerprint.
        weights_fingerprint`, cached); for a named tag the embedder adds the fingerprint of
        the file open_clip resolved (:attr:`ClipEmbedder.model_ref`).
        """
        weights = self.weights_path()
        if weights is not None and weights.is_file():
            from clip_state_recognition.core.weights_fingerprint import weights_fingerprint

            tag = self.pretrained if self.local_copy_of_tag() else None
            name = self.name if tag else self.display_name()
            return ModelRef(name, tag, file_sha256(weights.resolve()),
                            weights_fingerprint(weights))
        if self.config is not None or self.checkpoint is not None:
            return ModelRef(self.display_name(), None, None)
        return ModelRef(self.name, self.pretrained, None)


def _optional_path(value: str | Path | None) -> Path | None:
    """``value`` as an expanded path, or ``None`` for ``None`` and blank strings."""
    if value is None or not str(value).strip():
        return None
    return Path(str(value).strip()).expanduser()
