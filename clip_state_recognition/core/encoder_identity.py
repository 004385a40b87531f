"""What every image encoder knows about its model, and the read-only properties it gives.

:class:`EncoderIdentity` is one frozen record of the weights, embedding size, temperature and
preprocessing an encoder runs. ``ClipEmbedder`` builds it when it loads the model,
``BundleEmbedder`` reads it from ``bundle.json`` and ``TritonEncoder`` from the server's model
configuration (the server announces it, :mod:`~clip_state_recognition.serving.triton_protocol`).
:class:`IdentifiedEncoder` gives all three the same properties from it.

Not to be confused with :func:`~clip_state_recognition.core.encoders.identity.model_identity`,
the string exports are cached under.
"""

from __future__ import annotations

from dataclasses import dataclass

from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.preprocess import PreprocessConfig


@dataclass(frozen=True)
class EncoderIdentity:
    """What a caller must know about an encoder's model before it sends a frame.

    Attributes:
        model_ref: The weights (name, pretrained tag, checkpoint SHA-256).
        embedding_dim: Length ``D`` of every embedding.
        logit_scale: CLIP's temperature ``exp(logit_scale)``.
        preprocess: How to resize, crop and normalise frames for the model.
        device: Where the encoder runs (``cpu``, ``cuda``, or a Triton instance kind: ``gpu``).
    """

    model_ref: ModelRef
    embedding_dim: int
    logit_scale: float
    preprocess: PreprocessConfig
    device: str = "unknown"


class IdentifiedEncoder:
    """The properties an encoder answers from its :class:`EncoderIdentity` (``_identity``)."""

    _identity: EncoderIdentity

    @property
    def model_ref(self) -> ModelRef:
        """The weights the embeddings come from: what recognizers made with them record
        (recognizers made for other weights are refused)."""
        return self._identity.model_ref

    @property
    def logit_scale(self) -> float:
        """CLIP's softmax temperature, ``exp(logit_scale)`` (100 for OpenAI's models)."""
        return self._identity.logit_scale

    @property
    def embedding_dim(self) -> int:
        """Length ``D`` of every embedding."""
        return self._identity.embedding_dim

    @property
    def image_size(self) -> tuple[int, int]:
        """The model's input ``(height, width)``."""
        return self._identity.preprocess.size

    @property
    def preprocess_config(self) -> PreprocessConfig:
        """How frames are resized, cropped and normalised for the model (``TritonEncoder``
        resizes and crops here; the server normalises)."""
        return self._identity.preprocess
