"""A bank of recognizers scored together, and the states it publishes (METHOD.md section 1).

A frame is in view when its gate margin is ``> 0`` (no gate: always); in-view frames feed the
state's :class:`StateFilter`, other frames hold the last in-view state (``None`` before any).
With hysteresis ``h`` a false state turns true only when ``margin > h``, a true one false only
when ``margin <= -h``; a change is published after ``n`` consecutive votes. ``h = 0, n = 1``
(the defaults) is the paper's per-frame ``margin > 0``; the first frame is never held.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.embedders import TextEmbedder, image_text_similarities
from clip_state_recognition.core.recognizer_file import Prompt, Recognizer
from clip_state_recognition.errors import ClipStateError, RecognizerFileError


@dataclass(frozen=True)
class StateResult:
    """One recognizer's decision on one frame: ``state`` is ``margin = score - threshold > 0``."""

    name: str
    state: bool
    score: float
    threshold: float
    margin: float


class RecognizerBank:
    """Recognizers with their prompt embeddings stacked for one product per (unit) embedding."""

    def __init__(self, recognizers: Sequence[Recognizer],
                 prompt_embeddings: Mapping[str, ArrayLike] | ArrayLike, *,
                 prompt_texts: Sequence[str] | None = None):
        """Stack the recognizers (names unique) and the finite ``(D,)`` embeddings of all their
        prompts, by prompt text or as a ``(K, D)`` matrix whose rows are ``prompt_texts``."""
        self._recognizers = tuple(recognizers)
        lookup = _embedding_lookup(prompt_embeddings, prompt_texts)
        self._names = tuple(recognizer.name for recognizer in self._recognizers)
        for index, recognizer in enumerate(self._recognizers):
            if recognizer.name in self._names[:index]:
                raise RecognizerFileError(
                    f"two recognizers are named '{recognizer.name}'; names must be unique",
                    path=recognizer.source, field="name")
        column: dict[str, int] = {}
        gated = [(index, recognizer.gate) for index, recognizer in enumerate(self._recognizers)
                 if recognizer.gate is not None]
        for recognizer in self._recognizers:
            for prompt in _all_prompts(recognizer):
                if prompt.text not in lookup:
                    raise RecognizerFileError(
                        f"no embedding for prompt '{prompt.text}' of recognizer "
                        f"'{recognizer.name}'; embed every prompt of the bank (use "
                        "RecognizerBank.build with an embedder)",
                        path=recognizer.source, field="prompts")
                column.setdefault(prompt.text, len(column))
        self._prompt_texts = tuple(column)
        self._prompt_matrix = _stack(self._prompt_texts, lookup)
        rows = [(recognizer.texts, recognizer.weights) for recognizer in self._recognizers]
        rows += [(gate.texts, gate.weights) for _, gate in gated]
        self._weight_matrix = np.zeros((len(rows), len(column)), dtype=np.float64)
        for row, (texts, weights) in enumerate(rows):
            indices = [column[text] for text in texts]
            self._weight_matrix[row, indices] = weights / np.abs(weights).sum()
        self._thresholds = np.array([r.threshold for r in self._recognizers], dtype=np.float64)
        self._gate_columns = np.array([index for index, _ in gated], dtype=np.int64)
        self._gate_thresholds = np.array([gate.threshold for _, gate in gated], dtype=np.float64)

    @classmethod
    def build(cls, recognizers: Sequence[Recognizer], embedder: TextEmbedder) -> RecognizerBank:
        """Embed every unique prompt once with ``embedder`` and stack the recognizers."""
        unique = list(dict.fromkeys(
            prompt.text for recognizer in recognizers for prompt in _all_prompts(recognizer)))
        if not unique:
            return cls(recognizers, {})
        embeddings = np.asarray(embedder.embed_texts(unique))
        if embeddings.ndim != 2 or embeddings.shape[0] != len(unique):
            raise ClipStateError(f"the text embedder returned shape {embeddings.shape} for "
                                 f"{len(unique)} prompts; expected (N, D)")
        return cls(recognizers, embeddings, prompt_texts=unique)

    @property
    def names(self) -> tuple[str, ...]:
        """The recognizer names, in score order."""
        return self._names

    @property
    def recognizers(self) -> tuple[Recognizer, ...]:
        """The recognizers, in score order."""
        return self._recognizers

    @property
    def prompt_texts(self) -> tuple[str, ...]:
        """The unique prompts, in column order of :meth:`similarities`."""
        return self._prompt_texts

    @property
    def gated(self) -> tuple[bool, ...]:
        """Per recognizer (in :attr:`names` order), whether it has a view gate."""
        return tuple(recognizer.gate is not None for recognizer in self._recognizers)

    @property
    def thresholds(self) -> NDArray[np.float64]:
        """The ``R`` thresholds (read-only)."""
        view = self._thresholds.view()
        view.flags.writeable = False
        return view

    @property
    def embedding_dim(self) -> int | None:
        """``D``, or ``None`` for a bank with no prompts."""
        return None if self._prompt_matrix.shape[0] == 0 else self._prompt_matrix.shape[1]

    def __len__(self) -> int:
        return len(self._recognizers)

    def similarities(self, embeddings: ArrayLike) -> NDArray[np.float64]:
        """Cosine similarities ``(B, U)`` of image embeddings ``(B, D)`` to the prompts."""
        batch = self._check_batch(embeddings)
        return image_text_similarities(batch, self._prompt_matrix)

    def evaluate_batch(self, embeddings: ArrayLike) -> NDArray[np.float64]:
        """The ``(B, R)`` scores of ``(B, D)`` image embeddings."""
        return self.evaluate_gated(embeddings)[0]

    def evaluate_gated(self, embeddings: ArrayLike
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The ``(B, R)`` scores and gate margins (NaN: no gate) of ``(B, D)`` embeddings."""
        products = self.similarities(embeddings) @ self._weight_matrix.T
        count = len(self._recognizers)
        gate_margins = np.full((products.shape[0], count), np.nan, dtype=np.float64)
        gate_margins[:, self._gate_columns] = products[:, count:] - self._gate_thresholds
        return products[:, :count], gate_margins

    def _check_batch(self, embeddings: ArrayLike) -> NDArray[np.float64]:
        batch = np.asarray(embeddings, dtype=np.float64)
        if batch.ndim != 2:
            raise ClipStateError(
                f"image embeddings must be a (B, D) matrix, got shape {batch.shape}")
        dim = self.embedding_dim
        if dim is not None and batch.shape[1] != dim:
            raise ClipStateError(
                f"image embeddings have dimension {batch.shape[1]} but the prompts were "
                f"embedded with dimension {dim}: image and text must come from the same model")
        if dim is None:
            return np.zeros((batch.shape[0], 0), dtype=np.float64)
        return batch


def _all_prompts(recognizer: Recognizer) -> tuple[Prompt, ...]:
    return recognizer.prompts + (recognizer.gate.prompts if recognizer.gate is not None else ())


def _embedding_lookup(prompt_embeddings: Mapping[str, ArrayLike] | ArrayLike,
                      prompt_texts: Sequence[str] | None) -> Mapping[str, ArrayLike]:
    if isinstance(prompt_embeddings, Mapping):
        if prompt_texts is not None:
            raise ClipStateError("prompt_texts is only used with an embedding matrix")
        return prompt_embeddings
    matrix = np.asarray(prompt_embeddings)
    if prompt_texts is None:
        raise ClipStateError("an embedding matrix needs prompt_texts naming its rows")
    if matrix.ndim != 2 or matrix.shape[0] != len(prompt_texts):
        raise ClipStateError(f"embedding matrix of shape {matrix.shape} does not match "
                             f"{len(prompt_texts)} prompt texts; expected (len(prompt_texts), D)")
    return {text: matrix[index] for index, text in enumerate(prompt_texts)}


def _stack(texts: Sequence[str], lookup: Mapping[str, ArrayLike]) -> NDArray[np.float64]:
    if not texts:
        return np.zeros((0, 0), dtype=np.float64)
    rows = [np.asarray(lookup[text], dtype=np.float64) for text in texts]
    dim = rows[0].shape
    for text, row in zip(texts, rows):
        if row.ndim != 1 or row.shape != dim or row.size == 0:
            raise ClipStateError(f"embedding of prompt '{text}' has shape {row.shape}; every "
                                 f"prompt embedding must be a vector of the same dimension {dim}")
        if not np.all(np.isfinite(row)):
            raise ClipStateError(f"embedding of prompt '{text}' contains NaN or infinity")
    return np.stack(rows)


def in_view_of(gate_margin: float) -> bool:
    """Whether a gate margin says the object is in view (NaN: no gate, always in view)."""
    return math.isnan(gate_margin) or gate_margin > 0


@dataclass(frozen=True)
class ViewState:
    """One recognizer's view on one frame (``None``: no gate; never in view)."""

    in_view: bool
    gate_margin: float | None
    last_in_view_s: float | None

    @property
    def gated(self) -> bool:
        """Whether the recognizer has a view gate."""
        return self.gate_margin is not None

    def age_s(self, now_s: float) -> float | None:
        """Seconds since the last in-view decision (``0`` on an in-view frame), or ``None``."""
        if self.last_in_view_s is None:
            return None
        return max(0.0, now_s - self.last_in_view_s)

    @classmethod
    def of(cls, gate_margin: float, *, last_in_view_s: float | None) -> ViewState:
        """The view for a gate margin (NaN: no gate) and the last in-view time."""
        return cls(in_view=in_view_of(gate_margin),
                   gate_margin=None if math.isnan(gate_margin) else float(gate_margin),
                   last_in_view_s=last_in_view_s)


@dataclass(frozen=True)
class StabilityConfig:
    """How a recognizer's state is stabilised (``hysteresis`` 0, ``consecutive_frames`` 1: off)."""

    hysteresis: float = 0.0
    consecutive_frames: int = 1

    def __post_init__(self) -> None:
        if not math.isfinite(self.hysteresis) or self.hysteresis < 0:
            raise ValueError(f"hysteresis must be a finite number >= 0, got {self.hysteresis}")
        if isinstance(self.consecutive_frames, bool) or self.consecutive_frames < 1:
            raise ValueError("consecutive_frames must be an integer >= 1, got "
                             f"{self.consecutive_frames}")

    @property
    def is_paper_behaviour(self) -> bool:
        """Whether this filter passes every per-frame decision through unchanged."""
        return self.hysteresis == 0.0 and self.consecutive_frames == 1


class StateFilter:
    """The stabilised state of one recognizer (``None`` before the first in-view frame)."""

    def __init__(self, config: StabilityConfig | None = None):
        self.config = config or StabilityConfig()
        self.state: bool | None = None
        self.last_in_view_s: float | None = None
        self._votes_for_change = 0

    def reconfigure(self, config: StabilityConfig) -> None:
        """Use ``config`` from the next frame on; the published state is kept."""
        self.config = config
        self._votes_for_change = 0

    def vote(self, margin: float) -> bool:
        """What one frame with ``margin`` says the state should be, given the current state."""
        if self.state is None:
            return bool(margin > 0)
        if math.isnan(margin):
            return self.state
        if self.state:
            return not margin <= -self.config.hysteresis
        return bool(margin > self.config.hysteresis)

    def update_in_view(self, margin: float, *, in_view: bool, time_s: float) -> bool | None:
        """Feed one frame when in view; else return the held state (``None``: never in view)."""
        if not in_view:
            return self.state
        self.last_in_view_s = time_s
        return self.update(margin)

    def update(self, margin: float) -> bool:
        """Feed one frame's margin ``e - C_thre``; returns the state to publish."""
        wanted = self.vote(margin)
        if self.state is None:
            self.state = wanted
        elif wanted == self.state:
            self._votes_for_change = 0
        else:
            self._votes_for_change += 1
            if self._votes_for_change >= self.config.consecutive_frames:
                self.state = wanted
                self._votes_for_change = 0
        return self.state


class StateFilterBank:
    """One :class:`StateFilter` per recognizer name, surviving reloads of the recognizers."""

    def __init__(self, default: StabilityConfig | None = None):
        self.default = default or StabilityConfig()
        self._overrides: dict[str, StabilityConfig] = {}
        self._filters: dict[str, StateFilter] = {}

    def config_for(self, name: str) -> StabilityConfig:
        """The configuration recognizer ``name`` uses (its override, else the default)."""
        return self._overrides.get(name, self.default)

    def configure(self, default: StabilityConfig,
                  overrides: Mapping[str, StabilityConfig] | None = None) -> None:
        """Set the default and the per-recognizer overrides; published states are kept."""
        self.default = default
        self._overrides = dict(overrides or {})
        for name, state_filter in self._filters.items():
            state_filter.reconfigure(self.config_for(name))

    def keep_only(self, names: Iterable[str]) -> None:
        """Forget the filters of recognizers no longer loaded (after a reload)."""
        wanted = set(names)
        self._filters = {name: kept for name, kept in self._filters.items() if name in wanted}

    def update_in_view(self, name: str, margin: float, *, gate_margin: float, time_s: float
                       ) -> tuple[bool | None, ViewState]:
        """The state to publish and the view of one frame through gate (NaN: none) and filter."""
        state_filter = self._filter(name)
        state = state_filter.update_in_view(margin, in_view=in_view_of(gate_margin), time_s=time_s)
        return state, ViewState.of(gate_margin, last_in_view_s=state_filter.last_in_view_s)

    def _filter(self, name: str) -> StateFilter:
        state_filter = self._filters.get(name)
        if state_filter is None:
            state_filter = self._filters[name] = StateFilter(self.config_for(name))
        return state_filter


INHERIT_HYSTERESIS = -1.0
"""A recognizer's own ``hysteresis`` below 0: use the default (the node's parameter value)."""
INHERIT_FRAMES = 0
"""A recognizer's own ``consecutive_frames`` below 1: use the default."""


def own_config(default: StabilityConfig, *, hysteresis: float = INHERIT_HYSTERESIS,
               consecutive_frames: int = INHERIT_FRAMES) -> StabilityConfig:
    """One recognizer's filter: a hysteresis below 0 or a frame count below 1 inherits
    ``default``'s (the node's ``stability.<name>.*`` parameters, ``evaluate --bag``)."""
    frames = default.consecutive_frames if consecutive_frames < 1 else consecutive_frames
    return StabilityConfig(hysteresis=default.hysteresis if hysteresis < 0 else hysteresis,
                           consecutive_frames=frames)
