"""Recognizer files: a small, versioned YAML schema (``doc/RECOGNIZER_FORMAT.md``).

A recognizer is a set of prompts with polarities and weights, a threshold and the CLIP model
its weights and threshold are valid for (METHOD.md section 2), plus the provenance of the
fit. Files are read with the bounded safe loader of :mod:`.safe_documents` into frozen
dataclasses (at most :data:`MAX_RECOGNIZER_BYTES`); every key is checked,
unknown keys are rejected at every level, and :func:`dump_recognizer` writes a document that
:func:`loads_recognizer` reads back to an equal recognizer (floats round-trip exactly).

Recognizers marked unfitted (``provenance.fitted: false``, e.g. those written by
``clip-state prompts``) load like any other; :attr:`Recognizer.fitted` exposes the flag so
that callers (the node, the CLI) can warn that the threshold is a placeholder.

Schema version 2 adds an optional ``gate``: a second weighted sum of prompt similarities
against its own threshold that says whether the recognizer's object is in view at all
(:class:`Gate`). Version 1 files still load; they have no gate.
"""

from __future__ import annotations

import datetime
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core import method
from clip_state_recognition.core.atomic_write import write_text_atomically
from clip_state_recognition.core.safe_documents import (
    clip_text,
    load_yaml,
    read_text,
    shorten,
)
from clip_state_recognition.errors import DocumentError, FieldInvalid, RecognizerFileError
from clip_state_recognition.core.model_spec import ModelRef

__all__ = [
    "NAME_PATTERN",
    "SCHEMA_VERSION",
    "SUPPORTED_VERSIONS",
    "ModelRef",
    "Prompt",
    "Provenance",
    "Recognizer",
    "Gate",
    "dump_recognizer",
    "name_problem",
    "load_recognizer",
    "load_recognizers",
    "loads_recognizer",
    "save_recognizer",
]

SCHEMA_VERSION = 2
"""The schema version new recognizers get (``gate`` exists from version 2 on)."""
SUPPORTED_VERSIONS: tuple[int, ...] = (1, 2)
"""The schema versions this release reads."""
NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")
"""A recognizer name is one ROS topic token: the node publishes on ``/state/<name>``."""
RECOGNIZER_SUFFIXES: tuple[str, ...] = (".yaml", ".yml")
"""File suffixes :func:`load_recognizers` picks up in a directory."""
HEADER = "# clip_state_recognition recognizer (schema: doc/RECOGNIZER_FORMAT.md)\n"
BOOLEAN_HINT = " (YAML reads unquoted yes/no/on/off/true/false as booleans: quote the text)"
MAX_RECOGNIZER_BYTES = 64 * 1024
"""The largest recognizer file read (one is about 2 KiB; parsing 64 KiB takes < 1 s)."""


# --- value checks, used by the dataclasses (each rule is checked there, once) ---------------

def _check_str(value: Any, name: str, *, allow_empty: bool = False) -> str:
    if not isinstance(value, str):
        hint = BOOLEAN_HINT if isinstance(value, bool) else ""
        raise FieldInvalid(name, f"must be a string, got {_type_name(value)}{hint}")
    if not allow_empty and not value.strip():
        raise FieldInvalid(name, "must not be empty")
    return value


def _check_optional_str(value: Any, name: str) -> str | None:
    return None if value is None else _check_str(value, name)


def _check_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise FieldInvalid(name, f"must be an integer, got {_type_name(value)}")
    return int(value)


def _check_optional_count(value: Any, name: str) -> int | None:
    if value is None:
        return None
    count = _check_int(value, name)
    if count < 0:
        raise FieldInvalid(name, f"must be >= 0, got {count}")
    return count


def _check_float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise FieldInvalid(name, f"must be a number, got {_type_name(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise FieldInvalid(name, f"must be a finite number, got {number}")
    return number


def _check_optional_float(value: Any, name: str) -> float | None:
    return None if value is None else _check_float(value, name)


def _check_optional_fraction(value: Any, name: str) -> float | None:
    number = _check_optional_float(value, name)
    if number is not None and not 0.0 <= number <= 1.0:
        raise FieldInvalid(name, f"must be a fraction in [0, 1], got {number}")
    return number


def _check_bool(value: Any, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise FieldInvalid(name, f"must be true or false, got {_type_name(value)}")
    return bool(value)


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"{type(value).__name__} {shorten(value)}"


def name_problem(value: Any) -> str | None:
    """Why ``value`` is not a valid recognizer name (one ROS topic token), or ``None``.

    A name has the form ``[a-z][a-z0-9_]*`` without repeated underscores; the node
    publishes on ``/state/<name>``.
    """
    try:
        _check_name(value, "name")
    except FieldInvalid as error:
        return error.message
    return None


def _check_name(value: Any, name: str) -> str:
    text = _check_str(value, name)
    if not NAME_PATTERN.fullmatch(text) or "__" in text:
        raise FieldInvalid(
            name, f"{shorten(text)} is not a valid recognizer name: use lower-case letters, "
            "digits and single underscores, starting with a letter (it becomes the topic "
            f"/state/<name>), e.g. '{_suggest_name(text[:60])}'")
    return text


def _suggest_name(text: str) -> str:
    cleaned = re.sub(r"_+", "_", re.sub(r"[^a-z0-9]+", "_", text.lower())).strip("_")
    if not cleaned or not cleaned[0].isalpha():
        cleaned = f"state_{cleaned}".rstrip("_")
    return cleaned


# --- the schema --------------------------------------------------------------------------

@dataclass(frozen=True)
class Prompt:
    """One prompt of a recognizer.

    Attributes:
        text: The prompt text given to CLIP's text encoder.
        polarity: +1 if the prompt describes the true state, -1 if the false state.
        weight: The weight ``w_i`` in [-1, 1] (METHOD.md section 2).
    """

    text: str
    polarity: int
    weight: float

    def __post_init__(self) -> None:
        values = _prompt_values(self.text, self.polarity, self.weight)
        for key, value in zip(("text", "polarity", "weight"), values):
            object.__setattr__(self, key, value)


def _prompt_values(text: Any, polarity: Any, weight: Any) -> tuple[str, int, float]:
    text = _check_str(text, "text")
    polarity_value = _check_int(polarity, "polarity")
    if polarity_value not in (1, -1):
        raise FieldInvalid("polarity", f"must be 1 (true state) or -1 (false state), "
                           f"got {polarity_value}")
    weight_value = _check_float(weight, "weight")
    if not -1.0 <= weight_value <= 1.0:
        raise FieldInvalid("weight", f"must lie in [-1, 1], got {weight_value}")
    return text, polarity_value, weight_value


@dataclass(frozen=True)
class Provenance:
    """How a recognizer's weights and threshold were obtained.

    Attributes:
        method: Method name (``OPT-1``, ``OPT-2``, ``OPT-3``, ``ALL``, ``ONE``, ...).
        fitness: Fitness kind used (``E1``/``E2``/``E3``), or ``None``.
        seed: Random seed of the optimiser, or ``None``.
        r_opt: Accuracy on the optimisation set, a fraction in [0, 1], or ``None``.
        r_eval: Accuracy on the evaluation set, a fraction in [0, 1], or ``None``.
        n_opt: Number of images in the optimisation set, or ``None``.
        n_eval: Number of images in the evaluation set, or ``None``.
        date: ISO 8601 date (or date-time) of the fit, or ``None``.
        fitted: Whether weights and threshold were fitted on labelled images. ``False``
            marks a placeholder (e.g. written by ``clip-state prompts``): it loads, but the
            node warns that its threshold is not fitted.
        notes: Free text, or ``None``.
        fitness_value: The best fitness reached, or ``None``.
        cv_accuracy: Cross-validated accuracy estimate on ``D_opt`` (fraction), or ``None``.
        margin: Mean signed margin ``A^t (e^t - C_thre)`` over ``D_opt``, or ``None``.
    """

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


PROVENANCE_KEYS: tuple[str, ...] = (
    "method", "fitness", "seed", "r_opt", "r_eval", "n_opt", "n_eval", "date", "fitted",
    "notes", "fitness_value", "cv_accuracy", "margin")
PROVENANCE_REQUIRED: tuple[str, ...] = ("method", "fitted")


def _provenance_values(raw: Mapping[str, Any]) -> dict[str, Any]:
    date = raw.get("date")
    if isinstance(date, (datetime.date, datetime.datetime)):
        date = date.isoformat()
    seed = raw.get("seed")
    return {
        "method": _check_str(raw.get("method"), "method"),
        "fitness": _check_optional_str(raw.get("fitness"), "fitness"),
        "seed": None if seed is None else _check_int(seed, "seed"),
        "r_opt": _check_optional_fraction(raw.get("r_opt"), "r_opt"),
        "r_eval": _check_optional_fraction(raw.get("r_eval"), "r_eval"),
        "n_opt": _check_optional_count(raw.get("n_opt"), "n_opt"),
        "n_eval": _check_optional_count(raw.get("n_eval"), "n_eval"),
        "date": _check_optional_str(date, "date"),
        "fitted": _check_bool(raw.get("fitted"), "fitted"),
        "notes": None if raw.get("notes") is None
        else _check_str(raw.get("notes"), "notes", allow_empty=True),
        "fitness_value": _check_optional_float(raw.get("fitness_value"), "fitness_value"),
        "cv_accuracy": _check_optional_fraction(raw.get("cv_accuracy"), "cv_accuracy"),
        "margin": _check_optional_float(raw.get("margin"), "margin"),
    }


@dataclass(frozen=True)
class Gate:
    """Whether a recognizer's object is in view: its *view gate* (schema version 2).

    The same method as the state (METHOD.md section 2): the object is in view when
    ``score(similarities) > threshold``, with the gate's own prompts and weights, fitted on
    in-view frames (either state) against out-of-view ones.

    Attributes:
        prompts: The gate's prompts (polarity +1: describes the object seen, -1: not).
        threshold: The gate's ``C_thre``.
        provenance: How the gate's weights and threshold were obtained.
    """

    prompts: tuple[Prompt, ...]
    threshold: float
    provenance: Provenance

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "threshold", _check_float(self.threshold, "threshold"))
            if not isinstance(self.provenance, Provenance):
                raise FieldInvalid("provenance",
                                   f"must be a Provenance, got {_type_name(self.provenance)}")
            prompts = tuple(self.prompts)
            for index, prompt in enumerate(prompts):
                if not isinstance(prompt, Prompt):
                    raise FieldInvalid(f"prompts[{index}]",
                                       f"must be a Prompt, got {_type_name(prompt)}")
            _check_prompt_list(prompts)
        except FieldInvalid as error:
            raise error.within("gate") from None
        object.__setattr__(self, "prompts", prompts)

    @classmethod
    def from_arrays(cls, *, texts: Sequence[str], polarity: ArrayLike, weights: ArrayLike,
                    threshold: float, provenance: Provenance) -> Gate:
        """Build a gate from parallel prompt texts, polarities and weights."""
        return cls(prompts=_prompts_from_arrays(texts, polarity, weights),
                   threshold=float(threshold), provenance=provenance)

    @property
    def texts(self) -> tuple[str, ...]:
        """The prompt texts, in order."""
        return tuple(prompt.text for prompt in self.prompts)

    @property
    def weights(self) -> NDArray[np.float64]:
        """The prompt weights as a float vector."""
        return np.array([prompt.weight for prompt in self.prompts], dtype=np.float64)

    @property
    def fitted(self) -> bool:
        """Whether the gate was fitted (``provenance.fitted``)."""
        return self.provenance.fitted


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
class Recognizer:
    """A binary state recognizer: prompts, weights, threshold and the model it is valid for.

    The state is true when ``score(similarities) > threshold`` (METHOD.md section 2).

    Attributes:
        name: One ROS topic token (``[a-z][a-z0-9_]*``); the node publishes
            ``/state/<name>``.
        description: What the state means, for people.
        prompts: The prompts, in file order (at least one; not all weights zero).
        threshold: ``C_thre``.
        model: The CLIP model the weights and threshold were made for.
        provenance: How they were obtained.
        version: Schema version (1 or 2; a gate needs 2).
        source: The file this recognizer was read from, or ``None``; not compared.
        gate: Its view gate (whether the object is in view), or ``None``: always in view.
    """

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
            _check_version(self.version)
            _check_name(self.name, "name")
            _check_str(self.description, "description", allow_empty=True)
            object.__setattr__(self, "threshold", _check_float(self.threshold, "threshold"))
            if not isinstance(self.model, ModelRef):
                raise FieldInvalid("model", f"must be a ModelRef, got {_type_name(self.model)}")
            if not isinstance(self.provenance, Provenance):
                raise FieldInvalid("provenance",
                                   f"must be a Provenance, got {_type_name(self.provenance)}")
            prompts = tuple(self.prompts)
            for index, prompt in enumerate(prompts):
                if not isinstance(prompt, Prompt):
                    raise FieldInvalid(f"prompts[{index}]",
                                       f"must be a Prompt, got {_type_name(prompt)}")
            _check_prompt_list(prompts)
            if self.gate is not None:
                if not isinstance(self.gate, Gate):
                    raise FieldInvalid("gate", f"must be a Gate, got {_type_name(self.gate)}")
                if self.version < 2:
                    raise FieldInvalid("gate", "a view gate needs schema version 2; write "
                                       "'version: 2'")
        except FieldInvalid as error:
            raise error.within(path=self.source) from None
        object.__setattr__(self, "prompts", prompts)

    @classmethod
    def from_arrays(
        cls,
        *,
        name: str,
        texts: Sequence[str],
        polarity: ArrayLike,
        weights: ArrayLike,
        threshold: float,
        model: ModelRef,
        provenance: Provenance,
        description: str = "",
    ) -> Recognizer:
        """Build a recognizer from parallel prompt texts, polarities and weights.

        Raises:
            RecognizerFileError: if the lengths differ or a value is invalid.
        """
        prompts = _prompts_from_arrays(texts, polarity, weights)
        return cls(name=name, description=description, prompts=prompts,
                   threshold=float(threshold), model=model, provenance=provenance)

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

    def score(self, similarities: ArrayLike) -> NDArray[np.float64] | float:
        """The score ``e`` of METHOD.md section 2 (via :func:`method.scores`).

        Args:
            similarities: Cosine similarities to this recognizer's prompts, in prompt order:
                ``(N,)`` for one image or ``(T, N)`` for T images.

        Returns:
            A float for ``(N,)`` input, a length-T vector for ``(T, N)``.

        Raises:
            OptimizationError: if the shape does not match the number of prompts.
        """
        sims = np.asarray(similarities, dtype=np.float64)
        if sims.ndim == 1:
            return float(method.scores(sims[np.newaxis, :], self.weights)[0])
        return method.scores(sims, self.weights)

    def decide(self, similarities: ArrayLike) -> NDArray[np.bool_] | bool:
        """Whether the state is true (``score > threshold``) for ``(N,)`` or ``(T, N)`` input."""
        return self.score(similarities) > self.threshold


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
            raise FieldInvalid(f"prompts[{index}].text",
                               f"{shorten(prompt.text)} repeats prompts[{seen[prompt.text]}]; "
                               "each prompt text may appear once")
        seen[prompt.text] = index


def _supported_versions() -> str:
    return ", ".join(str(version) for version in SUPPORTED_VERSIONS)


def _check_version(version: Any) -> int:
    if version is None:
        raise FieldInvalid("version", "missing schema version; this release reads version(s) "
                           + _supported_versions())
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)) \
            or version not in SUPPORTED_VERSIONS:
        raise FieldInvalid("version", f"unsupported schema version {shorten(version)}; this "
                           f"release reads version(s) {_supported_versions()}")
    return int(version)


# --- reading -----------------------------------------------------------------------------

TOP_KEYS_V1: tuple[str, ...] = (
    "version", "name", "description", "model", "threshold", "prompts", "provenance")
TOP_KEYS: tuple[str, ...] = (*TOP_KEYS_V1, "gate")
GATE_KEYS: tuple[str, ...] = ("threshold", "prompts", "provenance")
TOP_REQUIRED: tuple[str, ...] = ("version", "name", "model", "threshold", "prompts",
                                 "provenance")
MODEL_KEYS: tuple[str, ...] = ("name", "pretrained", "checkpoint_sha256", "weights_sha256")
MODEL_REQUIRED: tuple[str, ...] = ("name", "pretrained")
PROMPT_KEYS: tuple[str, ...] = ("text", "polarity", "weight")


def check_keys(raw: Any, where: str | None, allowed: Iterable[str],
               required: Iterable[str], hint: str = "") -> Mapping[str, Any]:
    """``raw`` as a mapping with only ``allowed`` keys and every ``required`` one.

    Raises:
        FieldInvalid: naming the dotted field (``hint`` is appended to an unknown-key error).
    """
    label = where or "document"
    if not isinstance(raw, Mapping):
        raise FieldInvalid(where, f"{label} must be a mapping, got {_type_name(raw)}")
    allowed = tuple(allowed)
    for key in raw:
        if key not in allowed:
            text = str(key)
            label = clip_text(text)
            dotted = f"{where}.{label}" if where else label
            raise FieldInvalid(dotted, f"unknown key '{label}'; allowed keys here: "
                               f"{', '.join(allowed)}{hint}")
    for key in required:
        if key not in raw:
            dotted = f"{where}.{key}" if where else key
            raise FieldInvalid(dotted, "missing required field")
    return raw


def _parse_document(raw: Any, source: str | None) -> Recognizer:
    """The recognizer of a YAML document: the structure (mappings, keys) is checked here,
    every value by the dataclasses it is handed to."""
    if not isinstance(raw, Mapping):
        raise FieldInvalid(None, f"the document must be a mapping of schema version "
                           f"{SCHEMA_VERSION}, got {_type_name(raw)}")
    try:
        return _build_recognizer(raw, source)
    except FieldInvalid:
        # A missing or newer schema version explains any other failure: report it instead.
        _check_version(raw.get("version"))
        raise


def _build_recognizer(raw: Mapping[str, Any], source: str | None) -> Recognizer:
    check_keys(raw, None, TOP_KEYS_V1 if raw.get("version") == 1 else TOP_KEYS, TOP_REQUIRED,
               " ('gate' needs version 2)" if "gate" in raw else "")
    model_raw = check_keys(raw["model"], "model", MODEL_KEYS, MODEL_REQUIRED)
    model = ModelRef(
        _check_str(model_raw["name"], "model.name"),
        _check_optional_str(model_raw["pretrained"], "model.pretrained"),
        _check_sha256(model_raw.get("checkpoint_sha256"), "model.checkpoint_sha256"),
        _check_sha256(model_raw.get("weights_sha256"), "model.weights_sha256"))
    prompts = _parse_prompts(raw["prompts"])
    provenance_raw = check_keys(raw["provenance"], "provenance", PROVENANCE_KEYS,
                                PROVENANCE_REQUIRED)
    description = raw.get("description", "")
    return Recognizer(name=raw["name"], description="" if description is None else description,
                      prompts=prompts, threshold=raw["threshold"], model=model,
                      provenance=Provenance(**provenance_raw), version=raw["version"],
                      source=source, gate=_parse_gate(raw.get("gate")))


def _parse_gate(raw: Any) -> Gate | None:
    if raw is None:
        return None
    gate_raw = check_keys(raw, "gate", GATE_KEYS, GATE_KEYS)
    try:
        prompts = _parse_prompts(gate_raw["prompts"])
    except FieldInvalid as error:
        raise error.within("gate") from None
    provenance_raw = check_keys(gate_raw["provenance"], "gate.provenance", PROVENANCE_KEYS,
                                PROVENANCE_REQUIRED)
    try:
        provenance = Provenance(**provenance_raw)
    except FieldInvalid as error:
        raise error.within("gate") from None
    return Gate(prompts=prompts, threshold=gate_raw["threshold"], provenance=provenance)


def _check_sha256(value: Any, name: str) -> str | None:
    if value is None:
        return None
    text = _check_str(value, name)
    if not re.fullmatch(r"[0-9a-f]{64}", text):
        raise FieldInvalid(name, "must be 64 lower-case hex digits (a SHA-256 digest)")
    return text


def _parse_prompts(raw: Any) -> tuple[Prompt, ...]:
    if not isinstance(raw, list):
        raise FieldInvalid("prompts", f"must be a list of {{text, polarity, weight}}, got "
                           f"{_type_name(raw)}")
    prompts = []
    for index, item in enumerate(raw):
        where = f"prompts[{index}]"
        entry = check_keys(item, where, PROMPT_KEYS, PROMPT_KEYS)
        try:
            prompts.append(Prompt(entry["text"], entry["polarity"], entry["weight"]))
        except FieldInvalid as error:
            raise error.within(where) from None
    return tuple(prompts)


def _check_model(recognizer: Recognizer, expected_model: ModelRef | None,
                 path: str | None) -> None:
    if expected_model is None or recognizer.model.matches(expected_model):
        return
    raise RecognizerFileError(
        f"recognizer '{recognizer.name}' was made for model {recognizer.model.identity()} "
        f"but the loaded model is {expected_model.identity()}; its weights and threshold "
        "are only valid for the model they were fitted on: re-fit it for this model with "
        "`clip-state optimize`", path=path, field="model")


def loads_recognizer(
    text: str,
    *,
    source: str | None = None,
    expected_model: ModelRef | None = None,
) -> Recognizer:
    """Parse a recognizer document.

    Args:
        text: The YAML document.
        source: The file name to report in errors (and to record as ``Recognizer.source``).
        expected_model: If given, the loaded model; a recognizer made for another model is
            rejected.

    Returns:
        The recognizer (unfitted ones included; see :attr:`Recognizer.fitted`).

    Raises:
        RecognizerFileError: if the YAML does not parse (with its line), a field is
            missing, unknown, of the wrong type or out of range, the schema version is not
            supported, or the model does not match ``expected_model``.
    """
    try:
        raw = load_yaml(text, max_chars=MAX_RECOGNIZER_BYTES)
    except DocumentError as error:
        raise RecognizerFileError(error.problem, path=source) from error
    try:
        recognizer = _parse_document(raw, source)
    except FieldInvalid as error:
        raise error.within(path=source) from None
    _check_model(recognizer, expected_model, source)
    return recognizer


def load_recognizer(path: str | Path, *, expected_model: ModelRef | None = None) -> Recognizer:
    """Read and validate one recognizer file.

    Args:
        path: The YAML file.
        expected_model: If given, the loaded model; see :func:`loads_recognizer`.

    Raises:
        RecognizerFileError: if the file is missing or unreadable, or as
            :func:`loads_recognizer`.
    """
    source = str(path)
    try:
        text = read_text(path, max_bytes=MAX_RECOGNIZER_BYTES)
    except DocumentError as error:
        raise RecognizerFileError(error.problem, path=source) from error
    except FileNotFoundError as error:
        raise RecognizerFileError("file not found; check the path", path=source) from error
    except IsADirectoryError as error:
        raise RecognizerFileError("is a directory, not a recognizer file",
                                  path=source) from error
    except UnicodeDecodeError as error:
        raise RecognizerFileError(f"not UTF-8 text ({error.reason} at byte {error.start})",
                                  path=source) from error
    except OSError as error:
        raise RecognizerFileError(f"cannot read the file: {error.strerror or error}",
                                  path=source) from error
    return loads_recognizer(text, source=source, expected_model=expected_model)


def _expand(paths: Sequence[str | Path]) -> tuple[list[Path], list[RecognizerFileError]]:
    files: list[Path] = []
    errors: list[RecognizerFileError] = []
    for entry in paths:
        path = Path(entry)
        if path.is_dir():
            found = sorted(child for child in path.iterdir()
                           if child.suffix in RECOGNIZER_SUFFIXES and child.is_file())
            if not found:
                errors.append(RecognizerFileError(
                    "directory holds no recognizer files (*.yaml, *.yml)", path=str(path)))
            files.extend(found)
        elif path.exists() or path.is_symlink():
            files.append(path)
        else:
            errors.append(RecognizerFileError("no such file or directory; check the path",
                                              path=str(path)))
    return files, errors


def load_recognizers(
    paths: Sequence[str | Path],
    *,
    expected_model: ModelRef | None = None,
) -> tuple[list[Recognizer], list[RecognizerFileError]]:
    """Load recognizer files and directories, collecting errors instead of stopping.

    A directory contributes its ``*.yaml`` and ``*.yml`` files (not sub-directories) in
    sorted order. A broken file yields one error and never hides the others. A file given
    twice (directly and through its directory) is read once. Names must be unique: a
    later file reusing a name is rejected with an error naming both files.

    Args:
        paths: Files and/or directories (a single path is accepted too).
        expected_model: If given, the loaded model; recognizers made for another model
            become errors.

    Returns:
        ``(recognizers, errors)``: the valid recognizers in load order and one
        :class:`RecognizerFileError` per rejected file or path.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    files, errors = _expand(paths)
    recognizers: list[Recognizer] = []
    by_name: dict[str, str] = {}
    seen_files: set[Path] = set()
    for path in files:
        try:
            resolved = path.resolve()
        except (OSError, RuntimeError):  # a symlink loop: load_recognizer refuses it below
            resolved = path.absolute()
        if resolved in seen_files:
            continue
        seen_files.add(resolved)
        try:
            recognizer = load_recognizer(path, expected_model=expected_model)
        except RecognizerFileError as error:
            errors.append(error)
            continue
        if recognizer.name in by_name:
            errors.append(RecognizerFileError(
                f"recognizer name '{recognizer.name}' is already used by "
                f"{by_name[recognizer.name]}; names must be unique (each is published on "
                f"/state/<name>): rename one of the two files' recognizers",
                path=str(path), field="name"))
            continue
        by_name[recognizer.name] = str(path)
        recognizers.append(recognizer)
    return recognizers, errors


# --- writing -----------------------------------------------------------------------------

class _FlowMapping(dict):
    """A mapping written on one line (``{text: ..., polarity: 1, weight: 0.5}``)."""


class _Dumper(yaml.SafeDumper):
    """Safe dumper that writes :class:`_FlowMapping` in flow style and keeps key order."""


def _represent_flow_mapping(dumper: yaml.SafeDumper, data: _FlowMapping) -> yaml.Node:
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=True)


_Dumper.add_representer(_FlowMapping, _represent_flow_mapping)


def _prompt_rows(prompts: Sequence[Prompt]) -> list[_FlowMapping]:
    return [_FlowMapping(text=prompt.text, polarity=prompt.polarity, weight=prompt.weight)
            for prompt in prompts]


def _as_document(recognizer: Recognizer) -> dict[str, Any]:
    provenance = recognizer.provenance
    document = {
        "version": recognizer.version,
        "name": recognizer.name,
        "description": recognizer.description,
        "model": {
            "name": recognizer.model.name,
            "pretrained": recognizer.model.pretrained,
            "checkpoint_sha256": recognizer.model.checkpoint_sha256,
            "weights_sha256": recognizer.model.weights_sha256,
        },
        "threshold": recognizer.threshold,
        "prompts": _prompt_rows(recognizer.prompts),
        "provenance": {key: getattr(provenance, key) for key in PROVENANCE_KEYS},
    }
    if recognizer.version >= 2:
        gate = recognizer.gate
        document["gate"] = None if gate is None else {
            "threshold": gate.threshold,
            "prompts": _prompt_rows(gate.prompts),
            "provenance": {key: getattr(gate.provenance, key) for key in PROVENANCE_KEYS},
        }
    return document


def dump_recognizer(recognizer: Recognizer) -> str:
    """The recognizer as a YAML document (its schema version: 2, or 1 as read from a v1 file).

    Keys come in a fixed order, one prompt per line; floats are written in their shortest
    exact form, so ``loads_recognizer(dump_recognizer(r)) == r``.
    """
    body = yaml.dump(_as_document(recognizer), Dumper=_Dumper, sort_keys=False,
                     allow_unicode=True, width=4096, default_flow_style=False)
    return HEADER + body


def save_recognizer(recognizer: Recognizer, path: str | Path) -> None:
    """Write a recognizer file atomically (a temporary file in the same folder, renamed).

    Raises:
        RecognizerFileError: if the file cannot be written.
    """
    target = Path(path)
    text = dump_recognizer(recognizer)
    try:
        write_text_atomically(target, text)
    except OSError as error:
        raise RecognizerFileError(f"cannot write the file: {error.strerror or error}",
                                  path=str(target)) from error
