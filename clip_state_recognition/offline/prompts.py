"""The prompt-set generator of METHOD.md section 3, and prompt-spec files.

:func:`generate` writes, per polarity, the base phrase and one variation along each axis:
articles, state expressions, wordings and modifiers. Prompt-spec files (YAML,
``doc/RECOGNIZER_FORMAT.md``) hold such a spec or an explicit ``prompts`` list.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.recognizer_fields import BOOLEAN_HINT, check_keys
from clip_state_recognition.core.recognizer_file import (MAX_RECOGNIZER_BYTES, loads_recognizer,
                                                         name_problem)
from clip_state_recognition.core.safe_documents import load_yaml, read_text, shorten
from clip_state_recognition.errors import DocumentError, FieldInvalid, RecognizerFileError

SPEC_VERSION = 1
"""The prompt-spec schema version this release reads and writes."""
STATE_SLOT = "{state}"
SUBJECT_SLOT = "{subject}"
DEFAULT_TEMPLATE = f"{STATE_SLOT} {SUBJECT_SLOT}"
INDEFINITE_ARTICLES = ("a", "an")
RECOGNIZER_ONLY_KEYS = ("model", "threshold", "provenance")
"""Top-level keys that mark a YAML document as a recognizer file, not a prompt spec."""
SHIPPED_RECOGNIZER_NAMES: dict[str, str] = {"room_door_open": "door_open"}
"""Prompt spec -> name of the shipped recognizer made from it, where the two differ."""


def shipped_recognizer_name(spec_name: str) -> str:
    """The name (hence ``/state/<name>`` topic) of the shipped recognizer made from a spec."""
    return SHIPPED_RECOGNIZER_NAMES.get(spec_name, spec_name)


# Words whose first letter misleads the a/an choice (sound, not spelling, decides).
_AN_DESPITE_CONSONANT = ("hour", "honest", "honor", "honour", "heir")
_A_DESPITE_VOWEL = ("uni", "use", "usu", "uti", "eu", "ewe", "one", "once", "ouija")


def indefinite_article(phrase: str) -> str:
    """``"a"`` or ``"an"`` for ``phrase``, by the sound of its first word ("a unit", "an hour")."""
    word = phrase.strip().lower()
    if word.startswith(_AN_DESPITE_CONSONANT):
        return "an"
    if word.startswith(_A_DESPITE_VOWEL):
        return "a"
    return "an" if word[:1] in "aeiou" and word[:1] else "a"


def _clean(text: str) -> str:
    return " ".join(text.split())


@dataclass(frozen=True)
class PromptSpec:
    """The phrases a prompt set is generated from (METHOD.md section 3).

    Attributes:
        articles: Article variations (i); ``"a"``/``"an"`` mean the right indefinite
            article, ``""`` the bare phrase.
        state_expressions: ``(true, false)`` pairs (ii), e.g. ``(("opening", "closing"),)``.
        wordings: Subject wordings (iii), e.g. ``("entrance", "gate")``.
        modifiers: Phrases appended to the base (iv), e.g. ``("of the room",)``.
        template: Where state and subject go (once each), e.g. ``"{subject} that is {state}"``.
        indefinite: Whether the base phrase starts with "a"/"an" (false for mass nouns).
    """

    subject: str
    true_state: str
    false_state: str
    articles: tuple[str, ...] = ()
    state_expressions: tuple[tuple[str, str], ...] = ()
    wordings: tuple[str, ...] = ()
    modifiers: tuple[str, ...] = ()
    template: str = DEFAULT_TEMPLATE
    indefinite: bool = True

    def __post_init__(self) -> None:
        for key, value in _spec_values(self.__dict__).items():
            object.__setattr__(self, key, value)

    def phrase(self, state: str, subject: str) -> str:
        """The template filled with ``state`` and ``subject`` (no article, no modifier)."""
        return _clean(self.template.replace(STATE_SLOT, state).replace(SUBJECT_SLOT, subject))


def _words(value: Any, name: str, *, allow_empty: bool = False) -> str:
    if not isinstance(value, str):
        hint = BOOLEAN_HINT if isinstance(value, bool) else ""
        raise FieldInvalid(name, f"must be a string, got {_describe(value)}{hint}")
    text = _clean(value)
    if not text and not allow_empty:
        raise FieldInvalid(name, "must not be empty")
    return text


def _word_list(value: Any, name: str, *, allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise FieldInvalid(name, f"must be a list of strings, got {_describe(value)}")
    return tuple(_words(item, f"{name}[{index}]", allow_empty=allow_empty)
                 for index, item in enumerate(value))


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, Mapping):
        return "a mapping"
    return f"{type(value).__name__} {shorten(value)}"


def _spec_values(raw: Mapping[str, Any]) -> dict[str, Any]:
    template = _words(raw.get("template", DEFAULT_TEMPLATE), "template")
    for slot in (STATE_SLOT, SUBJECT_SLOT):
        if template.count(slot) != 1:
            raise FieldInvalid("template", f"must contain {slot} exactly once, got "
                               f"{shorten(template)}")
    rest = template.replace(STATE_SLOT, "").replace(SUBJECT_SLOT, "")
    if "{" in rest or "}" in rest:
        raise FieldInvalid("template", f"only {STATE_SLOT} and {SUBJECT_SLOT} may appear in "
                           f"braces, got {shorten(template)}")
    expressions = raw.get("state_expressions", ())
    if isinstance(expressions, str) or not isinstance(expressions, Sequence):
        raise FieldInvalid("state_expressions", "must be a list of [true, false] pairs, got "
                           f"{_describe(expressions)}")
    pairs = []
    for index, pair in enumerate(expressions):
        where = f"state_expressions[{index}]"
        if isinstance(pair, str) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise FieldInvalid(where, "must be a [true-state, false-state] pair, e.g. "
                               f"[opening, closing], got {_describe(pair)}")
        pairs.append((_words(pair[0], f"{where}[0]"), _words(pair[1], f"{where}[1]")))
    indefinite = raw.get("indefinite", True)
    if not isinstance(indefinite, bool):
        raise FieldInvalid("indefinite", f"must be true or false, got {_describe(indefinite)}")
    true_state = _words(raw.get("true_state"), "true_state")
    false_state = _words(raw.get("false_state"), "false_state")
    if true_state == false_state:
        raise FieldInvalid("false_state", f"equals true_state {shorten(true_state)}")
    return {"subject": _words(raw.get("subject"), "subject"), "true_state": true_state,
            "false_state": false_state,
            "articles": _word_list(raw.get("articles", ()), "articles", allow_empty=True),
            "state_expressions": tuple(pairs),
            "wordings": _word_list(raw.get("wordings", ()), "wordings"),
            "modifiers": _word_list(raw.get("modifiers", ()), "modifiers"),
            "template": template, "indefinite": indefinite}


def _with_article(article: str, phrase: str) -> str:
    if article.lower() in INDEFINITE_ARTICLES:
        return f"{indefinite_article(phrase)} {phrase}"
    return f"{article} {phrase}" if article else phrase


def _variations(spec: PromptSpec, polarity: int) -> list[str]:
    state = spec.true_state if polarity == 1 else spec.false_state
    base_article = "a" if spec.indefinite else ""
    base = spec.phrase(state, spec.subject)
    texts = [_with_article(base_article, base)]
    texts += [_with_article(article, base) for article in spec.articles]
    texts += [_with_article(base_article, spec.phrase(pair[0] if polarity == 1 else pair[1],
                                                      spec.subject))
              for pair in spec.state_expressions]
    texts += [_with_article(base_article, spec.phrase(state, wording))
              for wording in spec.wordings]
    texts += [_with_article(base_article, f"{base} {modifier}") for modifier in spec.modifiers]
    return texts


def subject_prompts(spec: PromptSpec) -> list[str]:
    """Prompts that name the spec's object whatever its state (a view gate's candidates)."""
    subject = _with_article("a", spec.subject)
    texts = [subject, f"a photo of {subject}"]
    texts += [_with_article("a", wording) for wording in spec.wordings]
    texts += [f"{subject} {modifier}" for modifier in spec.modifiers]
    return list(dict.fromkeys(texts))


def generate(spec: PromptSpec) -> list[tuple[str, int]]:
    """``(text, polarity)`` pairs of ``spec``: true-state (+1) first, repeats dropped.

    Raises:
        FieldInvalid: if one text would describe both states.
    """
    prompts: dict[str, int] = {}
    for polarity in (1, -1):
        for text in _variations(spec, polarity):
            if prompts.get(text, polarity) != polarity:
                raise FieldInvalid("state_expressions", f"the prompt {shorten(text)} is "
                                   "generated for both states; make the state words and "
                                   "expressions differ")
            prompts.setdefault(text, polarity)
    return list(prompts.items())


@dataclass(frozen=True)
class PromptFile:
    """A prompt-spec file: a name, a description and its ``(text, polarity)`` prompts.

    ``spec`` is ``None`` for a listed set; ``source`` (the file read) is not compared.
    """

    name: str
    description: str
    prompts: tuple[tuple[str, int], ...]
    spec: PromptSpec | None = None
    source: str | None = field(default=None, compare=False)

    @property
    def texts(self) -> list[str]:
        """The prompt texts, in order."""
        return [text for text, _ in self.prompts]

    @property
    def polarity(self) -> NDArray[np.int64]:
        """The polarities (+1/-1) as an int vector."""
        return np.array([sign for _, sign in self.prompts], dtype=np.int64)


SPEC_KEYS = ("version", "name", "description", "subject", "true_state", "false_state",
             "articles", "state_expressions", "wordings", "modifiers", "template",
             "indefinite")
SPEC_REQUIRED = ("version", "subject", "true_state", "false_state")
LIST_KEYS = ("version", "name", "description", "prompts")
LIST_PROMPT_KEYS = ("text", "polarity")


def _listed_prompts(raw: Any) -> tuple[tuple[str, int], ...]:
    if not isinstance(raw, list) or not raw:
        raise FieldInvalid("prompts", "must be a non-empty list of {text, polarity}")
    prompts: dict[str, int] = {}
    for index, item in enumerate(raw):
        where = f"prompts[{index}]"
        if not isinstance(item, Mapping):
            raise FieldInvalid(where, "must be a mapping {text, polarity}, got "
                               f"{_describe(item)}")
        check_keys(item, where, LIST_PROMPT_KEYS, LIST_PROMPT_KEYS)
        text = _words(item["text"], f"{where}.text")
        polarity = item["polarity"]
        if isinstance(polarity, bool) or polarity not in (1, -1):
            raise FieldInvalid(f"{where}.polarity", "must be 1 (true state) or -1 (false state), "
                               f"got {_describe(polarity)}")
        if text in prompts:
            raise FieldInvalid(f"{where}.text", f"{shorten(text)} is listed twice")
        prompts[text] = int(polarity)
    if set(prompts.values()) != {1, -1}:
        raise FieldInvalid("prompts", "needs prompts of both polarities (1 and -1)")
    return tuple(prompts.items())


def _parse_spec_document(raw: Any, default_name: str | None) -> PromptFile:
    if not isinstance(raw, Mapping):
        raise FieldInvalid(None, f"a prompt spec must be a mapping, got {_describe(raw)}")
    version = raw.get("version")
    if "version" not in raw:
        raise FieldInvalid("version", f"missing schema version; this release reads version "
                           f"{SPEC_VERSION}")
    if isinstance(version, bool) or version != SPEC_VERSION:
        raise FieldInvalid("version", f"unsupported schema version {shorten(version)}; this "
                           f"release reads version {SPEC_VERSION}")
    if "prompts" in raw:
        check_keys(raw, None, LIST_KEYS, ("version", "prompts"),
                   " (a file lists prompts or gives a spec, not both)")
        spec = None
        prompts = _listed_prompts(raw["prompts"])
    else:
        check_keys(raw, None, SPEC_KEYS, SPEC_REQUIRED)
        spec_raw = {key: value for key, value in raw.items() if key in PromptSpec.__annotations__}
        spec = PromptSpec(**spec_raw)
        prompts = tuple(generate(spec))
    name = raw.get("name", default_name)
    if name is None:
        raise FieldInvalid("name", "missing required field (no file name to default to)")
    if (problem := name_problem(name)) is not None:
        raise FieldInvalid("name", problem)
    description = raw.get("description", "")
    description = "" if description is None else _words(description, "description",
                                                         allow_empty=True)
    return PromptFile(name=name, description=description, prompts=prompts, spec=spec)


def loads_prompt_spec(text: str, *, source: str | None = None,
                      default_name: str | None = None) -> PromptFile:
    """Parse a prompt-spec document (``default_name``: used when it has no ``name``)."""
    raw = _load(text, source)
    try:
        parsed = _parse_spec_document(raw, default_name)
    except FieldInvalid as error:
        raise error.within(path=source) from None
    return replace(parsed, source=source)


def _load(text: str, source: str | None) -> Any:
    try:
        return load_yaml(text, max_chars=MAX_RECOGNIZER_BYTES)
    except DocumentError as error:
        raise RecognizerFileError(error.problem, path=source) from error


def _read(path: str | Path) -> str:
    try:
        return read_text(path, max_bytes=MAX_RECOGNIZER_BYTES)
    except DocumentError as error:
        raise RecognizerFileError(error.problem, path=str(path)) from error
    except FileNotFoundError as error:
        raise RecognizerFileError("file not found; check the path", path=str(path)) from error
    except UnicodeDecodeError as error:
        raise RecognizerFileError(f"not UTF-8 text ({error.reason} at byte {error.start})",
                                  path=str(path)) from error
    except OSError as error:
        raise RecognizerFileError(f"cannot read the file: {error.strerror or error}",
                                  path=str(path)) from error


def _default_name(path: str | Path) -> str | None:
    stem = Path(path).stem
    return stem if name_problem(stem) is None else None


def load_prompt_spec(path: str | Path) -> PromptFile:
    """Read a prompt-spec file; its ``name`` defaults to the file name without suffix."""
    return loads_prompt_spec(_read(path), source=str(path), default_name=_default_name(path))


def prompts_from_file(path: str | Path) -> tuple[str, list[str], NDArray[np.int64]]:
    """``(name, texts, polarity)`` of a prompt-spec file or of a recognizer file.

    A document with a key of :data:`RECOGNIZER_ONLY_KEYS` is read as a recognizer file.
    """
    text = _read(path)
    raw = _load(text, str(path))
    if isinstance(raw, Mapping) and any(key in raw for key in RECOGNIZER_ONLY_KEYS):
        recognizer = loads_recognizer(text, source=str(path))
        return recognizer.name, list(recognizer.texts), recognizer.polarity
    prompt_file = loads_prompt_spec(text, source=str(path), default_name=_default_name(path))
    return prompt_file.name, prompt_file.texts, prompt_file.polarity


def prompts_by_state(files: Sequence[Path], states: Sequence[str]
                     ) -> dict[str, tuple[list[str], list[int]]]:
    """Each file's prompts, keyed by its name or shipped name if in ``states``, else its stem."""
    found: dict[str, tuple[list[str], list[int]]] = {}
    for file in files:
        name, texts, polarity = prompts_from_file(file)
        state = next((candidate for candidate in (name, shipped_recognizer_name(name))
                      if candidate in states), file.stem)
        found[state] = (list(texts), [int(value) for value in polarity])
    return found

