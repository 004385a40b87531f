"""Reading YAML, JSON and ``.npz`` files that may be hostile, with bounded work (a refusal is a
one-line ``DocumentError`` without the file name, which each reader re-raises naming it)."""

from __future__ import annotations

import errno
import json
import os
import re
import reprlib
import stat
import zipfile
from pathlib import Path

import numpy as np
import yaml
from numpy.typing import NDArray

from clip_state_recognition.errors import DocumentError

type JsonValue = dict[str, JsonValue] | list[JsonValue] | str | int | float | bool | None
"""A parsed JSON document (narrow it with ``isinstance``)."""

# Default limits: a document's size and nesting, the values a YAML document expands to
# (aliases counted in full) and its alias uses, an .npz archive's bytes and members; how
# much of a value shorten() keeps, and of a parser's own problem text a refusal keeps.
MAX_DOCUMENT_BYTES = 256 * 1024
MAX_DEPTH = 32
MAX_NODES = 250_000
MAX_ALIASES = 1_000
MAX_ARCHIVE_BYTES = 256 * 1024 * 1024
MAX_ARCHIVE_MEMBERS = 64
VALUE_CHARS = 60
PROBLEM_CHARS = 160

_REPR = reprlib.Repr(maxlevel=2, maxtuple=4, maxlist=4, maxarray=4, maxdict=4, maxset=4,
                     maxfrozenset=4, maxdeque=4, maxstring=VALUE_CHARS, maxlong=40,
                     maxother=VALUE_CHARS)


def shorten(value: object, *, limit: int = VALUE_CHARS) -> str:
    """``repr(value)`` for errors, about ``limit`` characters at most, in bounded work."""
    if isinstance(value, str) and len(value) > limit:
        return f"{value[:limit]!r}... ({len(value)} characters)"
    if isinstance(value, (bytes, bytearray)) and len(value) > limit:
        return f"{bytes(value[:limit])!r}... ({len(value)} bytes)"
    if isinstance(value, (str, bytes, bytearray)):
        return repr(value)
    text = _REPR.repr(value)
    return text if len(text) <= 2 * limit else f"{text[:2 * limit]}..."


def json_number(value: object) -> int | float | str:
    """``value`` if ``int()`` and ``float()`` take it (a number or a string), else TypeError."""
    if not isinstance(value, (int, float, str)):
        raise TypeError(f"expected a number, got {shorten(value)}")
    return value


def clip_text(text: str, *, limit: int = VALUE_CHARS) -> str:
    """``text`` for a message, unquoted, unprintable characters escaped, cut to ``limit``."""
    shown = text[:limit]
    if not shown.isprintable():
        shown = shown.encode("unicode_escape").decode("ascii")
    return shown if len(text) <= limit else f"{shown}... ({len(text)} characters)"


def one_line(text: str, limit: int = PROBLEM_CHARS) -> str:
    """``text`` on one line (whitespace runs made one space), cut to ``limit`` characters."""
    line = " ".join(text.split())
    return line if len(line) <= limit else f"{line[:limit]}... ({len(line)} characters)"


def first_line(error: BaseException) -> str:
    """The first line of ``error``'s message (else its type's name), at most 300 characters."""
    text = str(error).strip() or type(error).__name__
    return text.splitlines()[0][:300]


def read_text(path: str | os.PathLike[str], *, max_bytes: int = MAX_DOCUMENT_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes`` bytes (else DocumentError)."""
    descriptor = os.open(Path(path), os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(descriptor, "rb") as stream:
        mode = os.fstat(stream.fileno()).st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
        if not stat.S_ISREG(mode):
            raise DocumentError("not a regular file (a pipe, socket or device); give a file")
        data = stream.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise DocumentError(f"larger than {max_bytes} bytes, the most this kind of file may "
                            "hold; is it the right file?")
    return data.decode("utf-8")


def _mark(error: yaml.YAMLError) -> str:
    mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
    return f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader, counting depth, alias uses and expanded nodes as it composes."""

    def __init__(self, stream: str, *, max_depth: int, max_nodes: int, max_aliases: int) -> None:
        super().__init__(stream)
        self.max_depth = max_depth
        self.max_nodes = max_nodes
        self.max_aliases = max_aliases
        self.depth = self.aliases = 0
        # id(node) -> (nodes it expands to, its height); a node is kept alive by the tree.
        self.sizes: dict[int, tuple[int, int]] = {}

    def _where(self) -> str:
        mark = self.peek_event().start_mark
        return f" at line {mark.line + 1}, column {mark.column + 1}"

    def compose_node(self, parent: yaml.Node | None, index: int) -> yaml.Node | None:
        # ``index`` is passed on as PyYAML gives it (its stubs type it ``int``).
        if self.check_event(yaml.AliasEvent):
            return self._compose_alias(parent, index)
        if self.depth >= self.max_depth:
            raise DocumentError(f"nested deeper than {self.max_depth} levels{self._where()}")
        self.depth += 1
        try:
            node = super().compose_node(parent, index)
        finally:
            self.depth -= 1
        if node is not None:
            self._measure(node)
        return node

    def _compose_alias(self, parent: yaml.Node | None, index: int) -> yaml.Node | None:
        event = self.peek_event()
        self.aliases += 1
        if self.aliases > self.max_aliases:
            raise DocumentError(f"more than {self.max_aliases} aliases (*name){self._where()}")
        target = self.anchors.get(event.anchor)
        if target is not None:
            size = self.sizes.get(id(target))
            if size is None:
                raise DocumentError(f"alias *{shorten(event.anchor)[1:-1]} refers to a value "
                                    f"that contains it (a recursive alias){self._where()}")
            if self.depth + size[1] > self.max_depth:
                raise DocumentError(f"alias *{shorten(event.anchor)[1:-1]} nests deeper than "
                                    f"{self.max_depth} levels{self._where()}")
        return super().compose_node(parent, index)

    def _measure(self, node: yaml.Node) -> None:
        children: list[yaml.Node] = []
        if isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [child for pair in node.value for child in pair]
        count, height = 1, 1
        for child in children:
            child_count, child_height = self.sizes.get(id(child), (1, 1))
            count += child_count
            height = max(height, child_height + 1)
        if count > self.max_nodes:
            mark = node.start_mark
            raise DocumentError(f"expands to more than {self.max_nodes} values (aliases "
                                f"counted in full) at line {mark.line + 1}")
        self.sizes[id(node)] = (count, height)


def load_yaml(text: str, *, max_chars: int = MAX_DOCUMENT_BYTES, max_depth: int = MAX_DEPTH,
              max_nodes: int = MAX_NODES, max_aliases: int = MAX_ALIASES) -> object:
    """The value of one YAML document, read by the safe loader within the limits given."""
    if len(text) > max_chars:
        raise DocumentError(f"longer than {max_chars} characters, the most this kind of "
                            "document may hold")
    loader: _BoundedLoader | None = None
    try:
        loader = _BoundedLoader(text, max_depth=max_depth, max_nodes=max_nodes,
                                max_aliases=max_aliases)
        return loader.get_single_data()
    except yaml.YAMLError as error:
        problem = getattr(error, "problem", None) or str(error)
        context = getattr(error, "context", None)
        problem = f"{context}, {problem}" if context and problem.startswith("but ") else problem
        raise DocumentError(f"not valid YAML{_mark(error)}: {one_line(problem)}") from error
    except (ValueError, OverflowError, TypeError) as error:
        # SafeConstructor's int(), date() or base64 of a value out of range.
        raise DocumentError(f"not valid YAML: a value cannot be read "
                            f"({one_line(str(error))})") from error
    finally:
        if loader is not None:
            loader.dispose()


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_JSON_BRACKET = re.compile(r"[\[\]{}]")


def load_json(text: str | bytes, *, max_chars: int = MAX_DOCUMENT_BYTES,
              max_depth: int = MAX_DEPTH) -> JsonValue:
    """The value of a JSON document, its size and nesting checked before parsing."""
    if len(text) > max_chars:
        raise DocumentError(f"longer than {max_chars} characters, the most this kind of "
                            "document may hold")
    if isinstance(text, (bytes, bytearray)):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError as error:
            raise DocumentError(f"not UTF-8 JSON ({error.reason} at byte {error.start})"
                                ) from error
    depth = 0
    for bracket in _JSON_BRACKET.finditer(_JSON_STRING.sub('""', text)):
        depth += 1 if bracket.group() in "[{" else -1
        if depth > max_depth:
            raise DocumentError(f"nested deeper than {max_depth} levels")
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise DocumentError(f"not valid JSON at line {error.lineno}, column {error.colno}: "
                            f"{one_line(error.msg)}") from error
    except ValueError as error:  # an integer of more digits than int() takes
        raise DocumentError(f"not valid JSON: {one_line(str(error))}") from error


def load_npz(path: str | os.PathLike[str], *, max_bytes: int = MAX_ARCHIVE_BYTES,
             max_members: int = MAX_ARCHIVE_MEMBERS) -> dict[str, NDArray[np.generic[object]]]:
    """The arrays of an ``.npz`` file, its members and sizes checked first, nothing unpickled."""
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
    except (zipfile.BadZipFile, EOFError, ValueError, NotImplementedError) as error:
        # NotImplementedError: a zip version zipfile cannot read ("zip file version 6.4").
        raise DocumentError(f"not an .npz archive ({one_line(str(error))})") from error
    if len(members) > max_members:
        raise DocumentError(f"holds {len(members)} members, more than the {max_members} accepted")
    declared = sum(member.file_size for member in members)
    if declared > max_bytes:
        raise DocumentError(f"its arrays declare {declared} bytes, more than the {max_bytes} "
                            "accepted")
    for member in members:
        if not member.filename.endswith(".npy"):
            raise DocumentError(f"member {shorten(member.filename)} is not a .npy array")
    try:
        with np.load(path, allow_pickle=False) as stored:
            arrays = {name: stored[name] for name in stored.files}
    except (zipfile.BadZipFile, EOFError, ValueError, KeyError, NotImplementedError,
            RuntimeError) as error:
        # ValueError: a bad .npy header, an object array (pickled), a truncated array;
        # NotImplementedError / RuntimeError: a compression method zipfile lacks.
        raise DocumentError(f"not a readable .npz archive ({one_line(str(error))})") from error
    for name, value in arrays.items():
        if not isinstance(value, np.ndarray):
            raise DocumentError(f"member {shorten(name)} is not an array")
    return arrays
