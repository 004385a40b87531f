"""The recognizer schema (``doc/RECOGNIZER_FORMAT.md``): frozen dataclasses that check values."""

from __future__ import annotations

import datetime
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_fields import (
    check_bool, check_float, check_int, check_optional_count, check_optional_float,
    check_optional_fraction, check_optional_str, check_str, type_name)
from clip_state_recognition.core.safe_documents import shorten
from clip_state_recognition.errors import FieldInvalid, RecognizerFileError

SCHEMA_VERSION = 2
"""The schema version new recognizers get (``gate`` exists from version 2 on)."""
SUPPORTED_VERSIONS: tuple[int, ...] = (1, 2)
NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")
"""A recognizer name is one ROS topic token: the node publishes on ``/state/<name>``."""


def name_problem(value: object) -> str | None:
    """Why ``value`` is not a recognizer name (``[a-z][a-z0-9_]*``, no ``__``), or ``None``."""
    try:
        _check_name(value, "name")
    except FieldInvalid as error:
        return error.message
    return None


def _check_name(value: object, name: str) -> str:
    text = check_str(value, name)
    if not NAME_PATTERN.fullmatch(text) or "__" in text:
        raise FieldInvalid(
            name, f"{shorten(text)} is not a valid recognizer name: use lower-case letters, "
            "digits and single underscores, starting with a letter (it becomes the topic "
            f"/state/<name>), e.g. '{slug(text[:60])}'")
    return text


def slug(text: str) -> str:
    """``text`` as a recognizer-name token: lower case, runs of other characters -> ``_``."""
    cleaned = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    if not cleaned or not cleaned[0].isalpha():
        cleaned = f"state_{cleaned}".rstrip("_")
    return cleaned


@dataclass(frozen=True)
class Prompt:
    """One prompt: ``polarity`` +1 describes the true state, -1 the false; ``weight`` ``w_i``."""

    text: str
    polarity: int
    weight: float

    def __post_init__(self) -> None:
        values = _prompt_values(self.text, self.polarity, self.weight)
        for key, value in zip(("text", "polarity", "weight"), values):
            object.__setattr__(self, key, value)


def _prompt_values(text: object, polarity: object, weight: object) -> tuple[str, int, float]:
    text = check_str(text, "text")
    polarity_value = check_int(polarity, "polarity")
    if polarity_value not in (1, -1):
        raise FieldInvalid("polarity", f"must be 1 (true state) or -1 (false state), "
                           f"got {polarity_value}")
    weight_value = check_float(weight, "weight")
    if not -1.0 <= weight_value <= 1.0:
        raise FieldInvalid("weight", f"must lie in [-1, 1], got {weight_value}")
    return text, polarity_value, weight_value


@dataclass(frozen=True)
class Provenance:
    """How a recognizer's weights and threshold were obtained (``fitted: False``: placeholder)."""

    method: str
    fitness: str | None = None
    seed: int | None = None
    r_opt: float | None = None
    r_eval: float | None = None
    n_opt: int | None = None
    n_eval: int | None = None
    date: str | None = None
    fitted: bool = False
    notes: str | None = None
    fitness_value: float | None = None
    cv_accuracy: float | None = None
    margin: float | None = None

    def __post_init__(self) -> None:
        try:
            values = _provenance_values(self.__dict__)
        except FieldInvalid as error:
            raise error.within("provenance") from None
        for key, value in values.items():
            object.__setattr__(self, key, value)


PROVENANCE_KEYS: tuple[str, ...] = tuple(item.name for item in fields(Provenance))
PROVENANCE_REQUIRED: tuple[str, ...] = ("method", "fitted")


class ProvenanceFields(TypedDict):
    """The checked fields of a :class:`Provenance`, by name."""

    method: str
    fitness: str | None
    seed: int | None
    r_opt: float | None
    r_eval: float | None
    n_opt: int | None
    n_eval: int | None
    date: str | None
    fitted: bool
    notes: str | None
    fitness_value: float | None
    cv_accuracy: float | None
    margin: float | None


def _provenance_values(raw: Mapping[str, object]) -> ProvenanceFields:
    date = raw.get("date")
    if isinstance(date, (datetime.date, datetime.datetime)):
        date = date.isoformat()
    return {
        "method": check_str(raw.get("method"), "method"),
        "fitness": check_optional_str(raw.get("fitness"), "fitness"),
        "seed": None if raw.get("seed") is None else check_int(raw.get("seed"), "seed"),
        "r_opt": check_optional_fraction(raw.get("r_opt"), "r_opt"),
        "r_eval": check_optional_fraction(raw.get("r_eval"), "r_eval"),
        "n_opt": check_optional_count(raw.get("n_opt"), "n_opt"),
        "n_eval": check_optional_count(raw.get("n_eval"), "n_eval"),
        "date": check_optional_str(date, "date"),
        "fitted": check_bool(raw.get("fitted"), "fitted"),
        "notes": None if raw.get("notes") is None
        else check_str(raw.get("notes"), "notes", allow_empty=True),
        "fitness_value": check_optional_float(raw.get("fitness_value"), "fitness_value"),
        "cv_accuracy": check_optional_fraction(raw.get("cv_accuracy"), "cv_accuracy"),
        "margin": check_optional_float(raw.get("margin"), "margin"),
    }


class _WeightedPrompts:
    """What a recognizer and its view gate share: prompts, a threshold and their provenance."""

    prompts: tuple[Prompt, ...]
    threshold: float
    provenance: Provenance

    def _check_weighted_prompts(self) -> None:
        """Check the threshold, provenance and prompts; store them as float and tuple."""
        object.__setattr__(self, "threshold", check_float(self.threshold, "threshold"))
        if not isinstance(self.provenance, Provenance):
            raise FieldInvalid("provenance",
                               f"must be a Provenance, got {type_name(self.provenance)}")
        prompts = tuple(self.prompts)
        for index, prompt in enumerate(prompts):
            if not isinstance(prompt, Prompt):
                raise FieldInvalid(f"prompts[{index}]",
                                   f"must be a Prompt, got {type_name(prompt)}")
        _check_prompt_list(prompts)
        object.__setattr__(self, "prompts", prompts)

    @property
    def texts(self) -> tuple[str, ...]:
        """The prompt texts, in order."""
        return tuple(prompt.text for prompt in self.prompts)

    @property
    def polarity(self) -> NDArray[np.int64]:
        """The prompt polarities (+1/-1) as an int vector."""
        return np.array([prompt.polarity for prompt in self.prompts], dtype=np.int64)

    @property
    def weights(self) -> NDArray[np.float64]:
        """The prompt weights as a float vector."""
        return np.array([prompt.weight for prompt in self.prompts], dtype=np.float64)

    @property
    def fitted(self) -> bool:
        """Whether weights and threshold were fitted (``provenance.fitted``)."""
        return self.provenance.fitted


@dataclass(frozen=True)
class Gate(_WeightedPrompts):
    """A recognizer's *view gate* (schema version 2): its object is in view when the gate's
    own ``e > threshold`` (polarity +1: a prompt describes the object seen)."""

    prompts: tuple[Prompt, ...]
    threshold: float
    provenance: Provenance

    def __post_init__(self) -> None:
        try:
            self._check_weighted_prompts()
        except FieldInvalid as error:
            raise error.within("gate") from None

    @classmethod
    def from_arrays(cls, *, texts: Sequence[str], polarity: ArrayLike, weights: ArrayLike,
                    threshold: float, provenance: Provenance) -> Gate:
        """Build a gate from parallel prompt texts, polarities and weights."""
        return cls(prompts=_prompts_from_arrays(texts, polarity, weights),
                   threshold=float(threshold), provenance=provenance)


def _prompts_from_arrays(texts: Sequence[str], polarity: ArrayLike, weights: ArrayLike
                         ) -> tuple[Prompt, ...]:
    polarity_values = np.asarray(polarity).ravel().tolist()
    weight_values = np.asarray(weights, dtype=np.float64).ravel().tolist()
    if not len(texts) == len(polarity_values) == len(weight_values):
        raise RecognizerFileError(
            f"{len(texts)} prompt texts, {len(polarity_values)} polarities and "
            f"{len(weight_values)} weights: give one of each per prompt", field="prompts")
    return tuple(
        Prompt(text, int(sign) if float(sign) in (1.0, -1.0) else sign, weight)
        for text, sign, weight in zip(texts, polarity_values, weight_values))


@dataclass(frozen=True)
class Recognizer(_WeightedPrompts):
    """A binary state recognizer published on ``/state/<name>``: true when ``e > threshold``."""

    name: str
    description: str
    prompts: tuple[Prompt, ...]
    threshold: float
    model: ModelRef
    provenance: Provenance
    version: int = SCHEMA_VERSION
    source: str | None = field(default=None, compare=False)
    gate: Gate | None = None

    def __post_init__(self) -> None:
        try:
            check_version(self.version)
            _check_name(self.name, "name")
            check_str(self.description, "description", allow_empty=True)
            if not isinstance(self.model, ModelRef):
                raise FieldInvalid("model", f"must be a ModelRef, got {type_name(self.model)}")
            self._check_weighted_prompts()
            if self.gate is not None:
                if not isinstance(self.gate, Gate):
                    raise FieldInvalid("gate", f"must be a Gate, got {type_name(self.gate)}")
                if self.version < 2:
                    raise FieldInvalid("gate", "a view gate needs schema version 2; write "
                                       "'version: 2'")
        except FieldInvalid as error:
            raise error.within(path=self.source) from None

    @classmethod
    def from_arrays(cls, *, name: str, texts: Sequence[str], polarity: ArrayLike,
                    weights: ArrayLike, threshold: float, model: ModelRef,
                    provenance: Provenance, description: str = "") -> Recognizer:
        """Build a recognizer from parallel prompt texts, polarities and weights."""
        prompts = _prompts_from_arrays(texts, polarity, weights)
        return cls(name=name, description=description, prompts=prompts,
                   threshold=float(threshold), model=model, provenance=provenance)


def _check_prompt_list(prompts: Sequence[Prompt]) -> None:
    if not prompts:
        raise FieldInvalid("prompts", "must hold at least one prompt")
    if not any(prompt.weight != 0.0 for prompt in prompts):
        raise FieldInvalid("prompts", "all weights are zero: the recognizer is undefined; give at "
                           "least one prompt a non-zero weight (or re-fit with `clip-state "
                           "optimize`)")
    seen: dict[str, int] = {}
    for index, prompt in enumerate(prompts):
        if prompt.text in seen:
            raise FieldInvalid(f"prompts[{index}].text", f"{shorten(prompt.text)} repeats "
                               f"prompts[{seen[prompt.text]}]; each prompt text may appear once")
        seen[prompt.text] = index


def check_version(version: object) -> int:
    supported = ", ".join(map(str, SUPPORTED_VERSIONS))
    if version is None:
        raise FieldInvalid("version", "missing schema version; this release reads version(s) "
                           + supported)
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)) \
            or version not in SUPPORTED_VERSIONS:
        raise FieldInvalid("version", f"unsupported schema version {shorten(version)}; this "
                           f"release reads version(s) {supported}")
    return int(version)
