"""Which CLIP model to load, and how a recognizer file names the model it was made for
(no torch: models are named and compared without loading one)."""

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


@dataclass(frozen=True)
class ModelRef:
    """The model a recognizer's weights and threshold are valid for."""

    name: str
    pretrained: str | None = None
    checkpoint_sha256: str | None = None
    weights_sha256: str | None = None

    def matches(self, other: ModelRef) -> bool:
        """Whether recognizers made for ``self`` are valid on ``other``: by ``weights_sha256``
        when both carry one, else by ``checkpoint_sha256``, else by name and tag."""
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
    """How to obtain a CLIP model: an open_clip ``name`` and ``pretrained`` tag, a local weights
    ``checkpoint``, or a model-config JSON or ``local-dir`` ``config`` (:mod:`.model_loading`)."""

    name: str = DEFAULT_MODEL_NAME
    pretrained: str | None = DEFAULT_PRETRAINED
    checkpoint: Path | None = None
    config: Path | None = None

    @classmethod
    def from_options(cls, *, name: str | None = None, pretrained: str | None = None,
                     checkpoint: str | Path | None = None, config: str | Path | None = None
                     ) -> ModelSpec:
        """The spec the model options name (blank: not given); ``pretrained``: ``None`` for
        ``openai`` (none with a checkpoint), ``"none"`` for random init; with a checkpoint,
        the tag it copies."""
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
        """The fixture model shipped with the package."""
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
        """Whether ``checkpoint`` is a local copy of the named ``pretrained`` tag's weights."""
        return self.checkpoint is not None and self.config is None and bool(self.pretrained)

    def model_ref(self) -> ModelRef:
        """The :class:`ModelRef` recognizers made with this model record (local weights hashed)."""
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
    if value is None or not str(value).strip():
        return None
    return Path(str(value).strip()).expanduser()
