"""Checks of one value read from a document: each returns the value as its type or raises
:class:`~clip_state_recognition.errors.FieldInvalid` naming the field, in one short line."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping

import numpy as np

from clip_state_recognition.core.safe_documents import clip_text, shorten
from clip_state_recognition.errors import FieldInvalid

BOOLEAN_HINT = " (YAML reads unquoted yes/no/on/off/true/false as booleans: quote the text)"
"""Appended to a type error on a boolean where text was expected."""


def check_str(value: object, name: str, *, allow_empty: bool = False) -> str:
    if not isinstance(value, str):
        hint = BOOLEAN_HINT if isinstance(value, bool) else ""
        raise FieldInvalid(name, f"must be a string, got {type_name(value)}{hint}")
    if not allow_empty and not value.strip():
        raise FieldInvalid(name, "must not be empty")
    return value


def check_optional_str(value: object, name: str) -> str | None:
    return None if value is None else check_str(value, name)


def check_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise FieldInvalid(name, f"must be an integer, got {type_name(value)}")
    return int(value)


def check_optional_count(value: object, name: str) -> int | None:
    if value is None:
        return None
    count = check_int(value, name)
    if count < 0:
        raise FieldInvalid(name, f"must be >= 0, got {count}")
    return count


def check_float(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise FieldInvalid(name, f"must be a number, got {type_name(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise FieldInvalid(name, f"must be a finite number, got {number}")
    return number


def check_optional_float(value: object, name: str) -> float | None:
    return None if value is None else check_float(value, name)


def check_optional_fraction(value: object, name: str) -> float | None:
    number = check_optional_float(value, name)
    if number is not None and not 0.0 <= number <= 1.0:
        raise FieldInvalid(name, f"must be a fraction in [0, 1], got {number}")
    return number


def check_bool(value: object, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise FieldInvalid(name, f"must be true or false, got {type_name(value)}")
    return bool(value)


def type_name(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"{type(value).__name__} {shorten(value)}"


def check_sha256(value: object, name: str) -> str | None:
    if value is None:
        return None
    text = check_str(value, name)
    if not re.fullmatch(r"[0-9a-f]{64}", text):
        raise FieldInvalid(name, "must be 64 lower-case hex digits (a SHA-256 digest)")
    return text


def check_keys(raw: object, where: str | None, allowed: Iterable[str],
               required: Iterable[str], hint: str = "") -> Mapping[str, object]:
    """``raw`` as a mapping with only ``allowed`` keys and every ``required`` one."""
    label = where or "document"
    if not isinstance(raw, Mapping):
        raise FieldInvalid(where, f"{label} must be a mapping, got {type_name(raw)}")
    allowed = tuple(allowed)
    for key in raw:
        if key not in allowed:
            label = clip_text(str(key))
            dotted = f"{where}.{label}" if where else label
            raise FieldInvalid(dotted, f"unknown key '{label}'; allowed keys here: "
                               f"{', '.join(allowed)}{hint}")
    for key in required:
        if key not in raw:
            dotted = f"{where}.{key}" if where else key
            raise FieldInvalid(dotted, "missing required field")
    return raw
