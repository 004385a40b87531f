"""Ground-truth state intervals of a bag (the sidecar ``labels.yaml`` / ``labels.json``).

Schema, version 1 (YAML or JSON; times in seconds after ``origin_ns``, the bag time of
second zero, so that a file stays readable and exact)::

    version: 1
    origin_ns: 1700000000000000000   # bag time (ns) of t = 0; default 0
    bag: demo_patrol                  # optional, informational
    laps: [[0.0, 35.0], [35.0, 70.0]] # optional: the laps of a patrol, in time order
    states:
      room_door_open:                 # a recognizer name
        description: the room door is open   # optional
        in_view: [[0.0, 20.0], [60.0, 75.0]] # where the state can be judged; default: always
        holds: [[8.5, 20.0], [60.0, 75.0]]   # where the state holds; each inside in_view

(The key is ``holds``, not ``true``: YAML 1.1 reads a bare ``true`` key as a boolean.)
Intervals are ``[start, end)``, ``start < end``, and do not overlap within a list. A state's
label is ``+1`` inside ``holds``, ``-1`` inside ``in_view`` but outside ``holds``, ``None``
(not scored) outside ``in_view``. ``laps`` are the rounds of a repeated patrol.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from clip_state_recognition.core.atomic_write import write_text_atomically
from clip_state_recognition.core.safe_documents import (clip_text, load_json, load_yaml,
                                                         read_text, shorten)
from clip_state_recognition.errors import DatasetError, DocumentError

LABELS_VERSION = 1
TOP_LEVEL_KEYS = frozenset({"version", "origin_ns", "bag", "laps", "states"})
STATE_KEYS = frozenset({"description", "in_view", "holds"})
MAX_LABELS_BYTES = 256 * 1024


@dataclass(frozen=True)
class Interval:
    """A half-open time interval ``[start, end)`` in seconds after the origin."""

    start: float
    end: float

    def contains(self, t: float) -> bool:
        """Whether ``start <= t < end``."""
        return self.start <= t < self.end


@dataclass(frozen=True)
class StateTruth:
    """One state's sorted, disjoint intervals: where it holds and is judged (``None``: always)."""

    name: str
    holds: tuple[Interval, ...]
    in_view: tuple[Interval, ...] | None = None
    description: str = ""

    def label_at(self, t: float) -> int | None:
        """The label at ``t`` seconds after the origin: ``+1``, ``-1``, or ``None``."""
        if self.in_view is not None and not any(item.contains(t) for item in self.in_view):
            return None
        return 1 if any(item.contains(t) for item in self.holds) else -1


@dataclass(frozen=True)
class GroundTruth:
    """A bag's ground truth: states in file order, bag time (ns) of t = 0, bag, source, laps."""

    states: Mapping[str, StateTruth]
    origin_ns: int = 0
    bag: str = ""
    source: str | None = None
    laps: tuple[Interval, ...] = ()

    @property
    def names(self) -> list[str]:
        """The labelled state names, in file order."""
        return list(self.states)

    def seconds(self, timestamp_ns: int) -> float:
        """Seconds after the origin of a bag time in nanoseconds."""
        return (int(timestamp_ns) - self.origin_ns) / 1e9

    def label(self, name: str, timestamp_ns: int) -> int | None:
        """The label of state ``name`` at bag time ``timestamp_ns`` (KeyError if unlabelled)."""
        return self.states[name].label_at(self.seconds(timestamp_ns))

    def lap_at(self, timestamp_ns: int) -> int | None:
        """The index (from 0) of the lap holding bag time ``timestamp_ns``, or ``None``."""
        t = self.seconds(timestamp_ns)
        return next((index for index, lap in enumerate(self.laps) if lap.contains(t)), None)

    def to_document(self) -> dict[str, Any]:
        """The schema-v1 document (plain dicts and lists) of these labels."""
        states = {name: _given(description=truth.description,
                               in_view=None if truth.in_view is None else _pairs(truth.in_view),
                               holds=_pairs(truth.holds))
                  for name, truth in self.states.items()}
        return {"version": LABELS_VERSION, "origin_ns": self.origin_ns,
                **_given(bag=self.bag, laps=_pairs(self.laps) or None), "states": states}


def _pairs(intervals: Sequence[Interval]) -> list[list[float]]:
    return [[item.start, item.end] for item in intervals]


def _given(**fields: Any) -> dict[str, Any]:
    """``fields`` without those that are ``None`` or an empty string (optional keys left out)."""
    return {key: value for key, value in fields.items() if value is not None and value != ""}


def _fail(source: str, field: str, message: str) -> DatasetError:
    return DatasetError(f"{source}: field '{clip_text(field, limit=100)}': {message}")


def _parse_intervals(value: Any, *, source: str, field: str) -> tuple[Interval, ...]:
    if not isinstance(value, list):
        raise _fail(source, field, "expected a list of [start, end] pairs (seconds)")
    intervals = []
    for index, pair in enumerate(value):
        where = f"{field}[{index}]"
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           for x in pair)):
            raise _fail(source, where, f"expected [start, end] in seconds, got {shorten(pair)}")
        try:
            start, end = float(pair[0]), float(pair[1])
        except OverflowError:
            start, end = math.inf, math.inf
        if not (math.isfinite(start) and math.isfinite(end)) or start >= end:
            raise _fail(source, where, f"needs finite start < end, got [{start}, {end}]")
        intervals.append(Interval(start, end))
    intervals.sort(key=lambda item: item.start)
    for before, after in zip(intervals, intervals[1:]):
        if after.start < before.end:
            raise _fail(source, field, f"intervals [{before.start}, {before.end}) and "
                        f"[{after.start}, {after.end}) overlap; merge them")
    return tuple(intervals)


def parse_labels(document: Any, *, source: str = "<labels>") -> GroundTruth:
    """Validate a parsed schema-v1 labels document; a ``DatasetError`` names the broken field."""
    if not isinstance(document, dict):
        raise DatasetError(f"{source}: expected a mapping with 'version' and 'states'")
    unknown = sorted(str(key) for key in set(document) - TOP_LEVEL_KEYS)
    if unknown:
        raise _fail(source, unknown[0],
                    f"unknown key; allowed: {', '.join(sorted(TOP_LEVEL_KEYS))}")
    if document.get("version") != LABELS_VERSION:
        raise _fail(source, "version", f"expected {LABELS_VERSION}, got "
                    f"{shorten(document.get('version'))}")
    origin = document.get("origin_ns", 0)
    if not isinstance(origin, int) or isinstance(origin, bool) or origin < 0:
        raise _fail(source, "origin_ns", "expected a non-negative integer (ns), got "
                    f"{shorten(origin)}")
    bag = document.get("bag", "")
    if not isinstance(bag, str):
        raise _fail(source, "bag", f"expected a string, got {shorten(bag)}")
    laps = _parse_intervals(document.get("laps", []), source=source, field="laps")
    raw_states = document.get("states")
    if not isinstance(raw_states, dict) or not raw_states:
        raise _fail(source, "states", "expected a non-empty mapping of state name to intervals")
    states: dict[str, StateTruth] = {}
    for name, entry in raw_states.items():
        field = f"states.{name}"
        if not isinstance(name, str) or not name:
            raise _fail(source, field, "state names must be non-empty strings")
        if not isinstance(entry, dict):
            raise _fail(source, field, "expected a mapping with 'holds' (and 'in_view')")
        unknown = sorted(str(key) for key in set(entry) - STATE_KEYS)
        if unknown:
            hint = " (YAML reads a bare 'true' key as a boolean)" if True in entry else ""
            raise _fail(source, f"{field}.{unknown[0]}",
                        f"unknown key; allowed: {', '.join(sorted(STATE_KEYS))}{hint}")
        if "holds" not in entry:
            raise _fail(source, f"{field}.holds", "missing (use [] if the state never holds)")
        holds = _parse_intervals(entry["holds"], source=source, field=f"{field}.holds")
        in_view = None
        if "in_view" in entry:
            in_view = _parse_intervals(entry["in_view"], source=source, field=f"{field}.in_view")
            for index, interval in enumerate(holds):
                if not any(outer.start <= interval.start and interval.end <= outer.end
                           for outer in in_view):
                    raise _fail(source, f"{field}.holds[{index}]",
                                f"[{interval.start}, {interval.end}) is not inside one in_view "
                                "interval")
        description = entry.get("description", "")
        if not isinstance(description, str):
            raise _fail(source, f"{field}.description", "expected a string")
        states[name] = StateTruth(name, holds, in_view, description)
    return GroundTruth(states, origin, bag, source, laps)


def load_labels(path: str | Path) -> GroundTruth:
    """Read and validate a labels file (``.json``, otherwise YAML with the safe loader)."""
    file = Path(path)
    try:
        text = read_text(file, max_bytes=MAX_LABELS_BYTES)
        loader = load_json if file.suffix == ".json" else load_yaml
        document: object = loader(text, max_chars=MAX_LABELS_BYTES)
    except DocumentError as err:
        raise DatasetError(f"labels file '{file}': {err.problem}") from err
    except UnicodeDecodeError as err:
        raise DatasetError(f"labels file '{file}' is not UTF-8 text ({err.reason} at byte "
                           f"{err.start})") from err
    except OSError as err:
        raise DatasetError(f"labels file '{file}' cannot be read: {err.strerror or err}") from err
    return parse_labels(document, source=str(file))


def format_labels(truth: GroundTruth, *, as_json: bool = False) -> str:
    """The text of a schema-v1 labels file: YAML (intervals as ``[start, end]`` rows) or JSON."""
    document = truth.to_document()
    if as_json:
        return json.dumps(document, indent=2) + "\n"
    return yaml.safe_dump(document, sort_keys=False, default_flow_style=None)


def save_labels(truth: GroundTruth, path: str | Path) -> None:
    """Write labels as schema-v1 YAML (or JSON when ``path`` ends in ``.json``), atomically."""
    file = Path(path)
    text = format_labels(truth, as_json=file.suffix == ".json")
    try:
        write_text_atomically(file, text)
    except OSError as err:
        raise DatasetError(f"labels file '{file}' cannot be written: "
                           f"{err.strerror or err}") from err
