"""Reading and writing recognizer files (``doc/RECOGNIZER_FORMAT.md``), unknown keys rejected
at every level, into the dataclasses of :mod:`.recognizer_schema`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from clip_state_recognition.core.atomic_write import write_text_atomically
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_fields import (
    check_float, check_keys, check_optional_str, check_sha256, check_str, type_name)
from clip_state_recognition.core.recognizer_schema import (
    NAME_PATTERN, PROVENANCE_KEYS, PROVENANCE_REQUIRED, SCHEMA_VERSION, SUPPORTED_VERSIONS, Gate,
    Prompt, Provenance, Recognizer, _check_name, _prompt_values, _provenance_values,
    check_version, name_problem)
from clip_state_recognition.core.safe_documents import load_yaml, read_text
from clip_state_recognition.errors import DocumentError, FieldInvalid, RecognizerFileError

# The schema's names are part of this public API: callers read a file and use what it holds.
__all__ = ["MAX_RECOGNIZER_BYTES", "NAME_PATTERN", "SCHEMA_VERSION", "SUPPORTED_VERSIONS", "Gate",
           "ModelRef", "Prompt", "Provenance", "Recognizer", "dump_recognizer",
           "load_recognizer", "load_recognizers", "loads_recognizer", "name_problem",
           "save_recognizer"]

RECOGNIZER_SUFFIXES: tuple[str, ...] = (".yaml", ".yml")
HEADER = "# clip_state_recognition recognizer (schema: doc/RECOGNIZER_FORMAT.md)\n"
MAX_RECOGNIZER_BYTES = 64 * 1024

TOP_KEYS_V1: tuple[str, ...] = (
    "version", "name", "description", "model", "threshold", "prompts", "provenance")
TOP_KEYS: tuple[str, ...] = (*TOP_KEYS_V1, "gate")
GATE_KEYS: tuple[str, ...] = ("threshold", "prompts", "provenance")
TOP_REQUIRED: tuple[str, ...] = ("version", "name", "model", "threshold", "prompts", "provenance")
MODEL_KEYS: tuple[str, ...] = ("name", "pretrained", "checkpoint_sha256", "weights_sha256")
MODEL_REQUIRED: tuple[str, ...] = ("name", "pretrained")
PROMPT_KEYS: tuple[str, ...] = ("text", "polarity", "weight")


def _parse_document(raw: object, source: str | None) -> Recognizer:
    """The recognizer of a YAML document; values are checked as its dataclasses check them."""
    if not isinstance(raw, Mapping):
        raise FieldInvalid(None, f"the document must be a mapping of schema version "
                           f"{SCHEMA_VERSION}, got {type_name(raw)}")
    try:
        return _build_recognizer(raw, source)
    except FieldInvalid:
        # A missing or newer schema version explains any other failure: report it instead.
        check_version(raw.get("version"))
        raise


def _build_recognizer(raw: Mapping[str, object], source: str | None) -> Recognizer:
    check_keys(raw, None, TOP_KEYS_V1 if raw.get("version") == 1 else TOP_KEYS, TOP_REQUIRED,
               " ('gate' needs version 2)" if "gate" in raw else "")
    model_raw = check_keys(raw["model"], "model", MODEL_KEYS, MODEL_REQUIRED)
    model = ModelRef(
        check_str(model_raw["name"], "model.name"),
        check_optional_str(model_raw["pretrained"], "model.pretrained"),
        check_sha256(model_raw.get("checkpoint_sha256"), "model.checkpoint_sha256"),
        check_sha256(model_raw.get("weights_sha256"), "model.weights_sha256"))
    prompts = _parse_prompts(raw["prompts"])
    provenance = _parse_provenance(raw["provenance"], "provenance")
    gate = _parse_gate(raw.get("gate"))
    # Recognizer's own checks, in its order, so that the values passed are typed.
    version = check_version(raw["version"])
    name = _check_name(raw["name"], "name")
    description = raw.get("description", "")
    description = check_str("" if description is None else description, "description",
                            allow_empty=True)
    threshold = check_float(raw["threshold"], "threshold")
    return Recognizer(name=name, description=description, prompts=prompts,
                      threshold=threshold, model=model, provenance=provenance,
                      version=version, source=source, gate=gate)


def _parse_provenance(raw: object, where: str) -> Provenance:
    checked = check_keys(raw, where, PROVENANCE_KEYS, PROVENANCE_REQUIRED)
    try:
        return Provenance(**_provenance_values(checked))
    except FieldInvalid as error:
        raise error.within(where) from None


def _parse_gate(raw: object) -> Gate | None:
    if raw is None:
        return None
    gate_raw = check_keys(raw, "gate", GATE_KEYS, GATE_KEYS)
    try:
        prompts = _parse_prompts(gate_raw["prompts"])
    except FieldInvalid as error:
        raise error.within("gate") from None
    provenance = _parse_provenance(gate_raw["provenance"], "gate.provenance")
    threshold = check_float(gate_raw["threshold"], "gate.threshold")
    return Gate(prompts=prompts, threshold=threshold, provenance=provenance)


def _parse_prompts(raw: object) -> tuple[Prompt, ...]:
    if not isinstance(raw, list):
        raise FieldInvalid("prompts", f"must be a list of {{text, polarity, weight}}, got "
                           f"{type_name(raw)}")
    prompts = []
    for index, item in enumerate(raw):
        where = f"prompts[{index}]"
        entry = check_keys(item, where, PROMPT_KEYS, PROMPT_KEYS)
        try:
            prompts.append(Prompt(*_prompt_values(*(entry[key] for key in PROMPT_KEYS))))
        except FieldInvalid as error:
            raise error.within(where) from None
    return tuple(prompts)


def loads_recognizer(text: str, *, source: str | None = None,
                     expected_model: ModelRef | None = None) -> Recognizer:
    """Parse a recognizer document from file ``source`` (else :class:`RecognizerFileError`)."""
    try:
        raw = load_yaml(text, max_chars=MAX_RECOGNIZER_BYTES)
    except DocumentError as error:
        raise RecognizerFileError(error.problem, path=source) from error
    try:
        recognizer = _parse_document(raw, source)
    except FieldInvalid as error:
        raise error.within(path=source) from None
    if expected_model is not None and not recognizer.model.matches(expected_model):
        raise RecognizerFileError(
            f"recognizer '{recognizer.name}' was made for model {recognizer.model.identity()} "
            f"but the loaded model is {expected_model.identity()}; its weights and threshold "
            "are only valid for the model they were fitted on: re-fit it for this model with "
            "`clip-state optimize`", path=source, field="model")
    return recognizer


def load_recognizer(path: str | Path, *, expected_model: ModelRef | None = None) -> Recognizer:
    """Read and validate one recognizer file (a missing or unreadable one is an error too)."""
    source = str(path)
    try:
        text = read_text(path, max_bytes=MAX_RECOGNIZER_BYTES)
    except DocumentError as error:
        raise RecognizerFileError(error.problem, path=source) from error
    except FileNotFoundError as error:
        raise RecognizerFileError("file not found; check the path", path=source) from error
    except IsADirectoryError as error:
        raise RecognizerFileError("is a directory, not a recognizer file", path=source) from error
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


def recognizer_files(paths: Sequence[str | Path]) -> list[Path]:
    """The recognizer files ``paths`` name, folders expanded; missing ones left out."""
    return _expand(paths)[0]


def load_recognizers(paths: Sequence[str | Path], *, expected_model: ModelRef | None = None
                     ) -> tuple[list[Recognizer], list[RecognizerFileError]]:
    """The valid recognizers of files and directories (or one path), and one error per rejected
    path (a directory's files in sorted order; a file given twice read once; a name reused)."""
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


class _FlowMapping(dict):
    """A mapping written on one line (``{text: ..., polarity: 1, weight: 0.5}``)."""


class _Dumper(yaml.SafeDumper):
    """Safe dumper that writes :class:`_FlowMapping` in flow style."""


_Dumper.add_representer(_FlowMapping, lambda dumper, data: dumper.represent_mapping(
    "tag:yaml.org,2002:map", data.items(), flow_style=True))


def _fields(value: object, keys: Sequence[str]) -> dict[str, object]:
    return {key: getattr(value, key) for key in keys}


def _prompt_rows(prompts: Sequence[Prompt]) -> list[_FlowMapping]:
    return [_FlowMapping(_fields(prompt, PROMPT_KEYS)) for prompt in prompts]


def _as_document(recognizer: Recognizer) -> dict[str, object]:
    document: dict[str, object] = {
        "version": recognizer.version,
        "name": recognizer.name,
        "description": recognizer.description,
        "model": _fields(recognizer.model, MODEL_KEYS),
        "threshold": recognizer.threshold,
        "prompts": _prompt_rows(recognizer.prompts),
        "provenance": _fields(recognizer.provenance, PROVENANCE_KEYS),
    }
    if recognizer.version >= 2:
        gate = recognizer.gate
        document["gate"] = None if gate is None else {
            "threshold": gate.threshold, "prompts": _prompt_rows(gate.prompts),
            "provenance": _fields(gate.provenance, PROVENANCE_KEYS)}
    return document


def dump_recognizer(recognizer: Recognizer) -> str:
    """The recognizer as a YAML document that :func:`loads_recognizer` reads back to ``==`` it."""
    body = yaml.dump(_as_document(recognizer), Dumper=_Dumper, sort_keys=False,
                     allow_unicode=True, width=4096, default_flow_style=False)
    return HEADER + body


def save_recognizer(recognizer: Recognizer, path: str | Path) -> None:
    """Write a recognizer file atomically (:class:`RecognizerFileError` if it cannot be)."""
    target = Path(path)
    try:
        write_text_atomically(target, dump_recognizer(recognizer))
    except OSError as error:
        raise RecognizerFileError(f"cannot write the file: {error.strerror or error}",
                                  path=str(target)) from error
