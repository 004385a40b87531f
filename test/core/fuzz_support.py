"""What the file readers' property-based tests share: hostile documents and the one check.

A reader given any bytes may only answer with a valid object or with the package's own
error, whose message is one line of at most :data:`MESSAGE_LIMIT` characters besides the
file name, within :data:`TIME_LIMIT_S`. Documents are generated from the reader's own format
(a good document with values replaced, keys dropped or added) and then mutated as text
(hostile YAML snippets spliced in, slices cut out).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

import yaml
from hypothesis import strategies as st

MESSAGE_LIMIT = 400
"""The longest refusal, not counting the file's name."""
TIME_LIMIT_S = 3.0
"""The longest a reader may take over one document (two shared cores)."""

# Values of every YAML type the safe loader makes, long and odd ones included.
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(min_value=10**300),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.text(min_size=2000, max_size=3000), st.dates(), st.binary(max_size=20))
VALUES = st.recursive(
    SCALARS, lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=8) | st.integers(), children, max_size=4),
    max_leaves=12)

HOSTILE_SNIPPETS = (
    "&a ", "*a", "&a [*a]", "<<: *a\n", "[" * 200, "{" * 200, "- " * 200, "\x00", "\ufeff",
    "\t", ": ", "- ", "---\n", "...\n", "%YAML 1.1\n", "!!python/object:os.system ",
    "!!binary ", "!!set ", "!!omap ", "? ", "'", '"', "\\x", "#", "|\n", ">\n",
    "9" * 5000, "2023-13-45", "1e999", ".nan", "x" * 3000,
    "a: &a [1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b]\n"
    "d: &d [*c,*c,*c,*c,*c,*c,*c,*c]\ne: &e [*d,*d,*d,*d,*d,*d,*d,*d]\n"
    "f: [*e,*e,*e,*e,*e,*e,*e,*e]\n",
)


def _slots(document: Any) -> list[tuple[Any, Any]]:
    """Every ``(container, key)`` of a nested document, the document's own slots first."""
    found: list[tuple[Any, Any]] = []
    pending = [document]
    while pending:
        container = pending.pop()
        keys = list(container) if isinstance(container, dict) else range(len(container))
        for key in keys:
            found.append((container, key))
            if isinstance(container[key], (dict, list)) and container[key]:
                pending.append(container[key])
    return found


@st.composite
def mutated_documents(draw: st.DrawFn, good: Any) -> Any:
    """``good`` (a parsed document) with a few values replaced, keys dropped or added."""
    document = copy.deepcopy(good)
    for _ in range(draw(st.integers(min_value=0, max_value=3))):
        slots = _slots(document)
        if not slots:
            break
        container, key = draw(st.sampled_from(slots))
        action = draw(st.sampled_from(("replace", "drop", "add")))
        if action == "replace":
            container[key] = draw(VALUES)
        elif action == "drop":
            del container[key]
        elif isinstance(container, dict):
            container[draw(st.text(max_size=10))] = draw(VALUES)
        else:
            container.append(draw(VALUES))
    return document


def as_yaml(document: Any) -> str:
    """The YAML text of a generated document (PyYAML's safe dumper)."""
    return yaml.safe_dump(document, sort_keys=False, allow_unicode=True)


@st.composite
def mutated_texts(draw: st.DrawFn, text: str) -> str:
    """``text`` with hostile snippets spliced in and slices cut out."""
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        position = draw(st.integers(min_value=0, max_value=len(text)))
        if draw(st.booleans()):
            snippet = draw(st.sampled_from(HOSTILE_SNIPPETS) | st.text(max_size=8))
            text = text[:position] + snippet + text[position:]
        else:
            length = draw(st.integers(min_value=1, max_value=40))
            text = text[:position] + text[position + length:]
    return text


def yaml_inputs(good_text: str) -> st.SearchStrategy[str]:
    """Documents of ``good_text``'s format: mutated in structure, mutated as text, or both."""
    good = yaml.safe_load(good_text)
    structural = mutated_documents(good).map(as_yaml)
    return st.one_of(structural, mutated_texts(good_text),
                     structural.flatmap(mutated_texts), st.text(max_size=200))


def check_reader[Result](read: Callable[[], Result],
                         refusal: type[Exception] | tuple[type[Exception], ...],
                         *, source: str = "") -> Result | None:
    """Run ``read``: a value, or a refusal of type ``refusal`` in one short line naming
    ``source``; either within :data:`TIME_LIMIT_S`. Any other exception fails the test."""
    start = time.perf_counter()
    try:
        result: Result | None = read()
    except refusal as error:
        message = str(error)
        assert "\n" not in message, f"refusal on more than one line: {message!r}"
        assert len(message) <= MESSAGE_LIMIT + len(source), (
            f"refusal of {len(message)} characters: {message[:600]!r}")
        assert source in message, f"refusal does not name {source}: {message!r}"
        result = None
    elapsed = time.perf_counter() - start
    assert elapsed < TIME_LIMIT_S, f"the reader took {elapsed:.1f} s"
    return result
