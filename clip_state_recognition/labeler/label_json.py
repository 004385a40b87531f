"""The page's label JSON, and the labels file it is read from and saved to.

The page works in seconds after the bag's start. It sends and receives::

    {"states": [{"name": "door_open", "description": "",
                 "in_view": [[0.0, 6.0]],        # null: always in view
                 "holds": [[3.0, 6.0]]}]}

(a list: the lane order). A save becomes schema-v1 labels with ``origin_ns`` = the bag's
start, validated as ``evaluate --bag`` reads them, keeping the laps of the file it replaces.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from clip_state_recognition.errors import DatasetError, LabelRequestError
from clip_state_recognition.labeler.sources import (GroundTruth, Interval, load_labels,
                                                    parse_labels, save_labels)

PAGE_STATE_KEYS = frozenset({"name", "description", "in_view", "holds"})
TIME_DECIMALS = 9  # nanoseconds, the resolution of bag times


def _shifted(intervals: tuple[Interval, ...] | None, shift_s: float) -> list[list[float]] | None:
    if intervals is None:
        return None
    return [[round(item.start + shift_s, TIME_DECIMALS), round(item.end + shift_s, TIME_DECIMALS)]
            for item in intervals]


def page_labels(truth: GroundTruth | None, *, start_ns: int) -> dict[str, Any]:
    """The page's label JSON of ``truth`` (``None``: none yet), in seconds after ``start_ns``."""
    if truth is None:
        return {"states": []}
    shift_s = (truth.origin_ns - start_ns) / 1e9
    return {"states": [
        {"name": name, "description": state.description,
         "in_view": _shifted(state.in_view, shift_s), "holds": _shifted(state.holds, shift_s)}
        for name, state in truth.states.items()]}


def laps_from_bag_start(truth: GroundTruth | None, *, start_ns: int) -> list[list[float]]:
    """The laps of ``truth`` (``None``: none yet) in seconds after ``start_ns``."""
    return [] if truth is None else _shifted(truth.laps, (truth.origin_ns - start_ns) / 1e9) or []


def _rounded(value: Any) -> Any:
    if isinstance(value, list):
        return [_rounded(item) for item in value]
    if isinstance(value, float):
        return round(value, TIME_DECIMALS)
    return value


def truth_from_page(body: Any, *, start_ns: int, bag_name: str,
                    laps: list[list[float]] | None = None) -> GroundTruth:
    """Validate the page's label JSON into ground truth with origin ``start_ns``, leaving out
    lanes with nothing marked and keeping ``laps``; a ``LabelRequestError`` names the field."""
    if not isinstance(body, dict) or set(body) != {"states"}:
        raise LabelRequestError("label JSON: expected an object with one key 'states'")
    states = body["states"]
    if not isinstance(states, list):
        raise LabelRequestError("label JSON: 'states' must be a list of {name, in_view, holds}")
    document_states: dict[str, Any] = {}
    for position, entry in enumerate(states):
        where = f"label JSON: states[{position}]"
        if not isinstance(entry, dict):
            raise LabelRequestError(f"{where}: expected an object")
        unknown = sorted(str(key) for key in set(entry) - PAGE_STATE_KEYS)
        if unknown:
            raise LabelRequestError(f"{where}: unknown key '{unknown[0]}'; allowed: "
                                    f"{', '.join(sorted(PAGE_STATE_KEYS))}")
        name = entry.get("name")
        if not isinstance(name, str) or not name.strip():
            raise LabelRequestError(f"{where}.name: expected a non-empty string")
        if name in document_states:
            raise LabelRequestError(f"{where}.name: state '{name}' is given twice")
        if not entry.get("description") and entry.get("in_view") == entry.get("holds") == []:
            continue  # a lane with nothing marked
        converted: dict[str, Any] = {"holds": _rounded(entry.get("holds"))}
        if entry.get("in_view") is not None:
            converted["in_view"] = _rounded(entry["in_view"])
        if entry.get("description"):
            converted["description"] = entry["description"]
        document_states[name] = converted
    if not document_states:
        raise LabelRequestError("label JSON: no state has an interval; mark at least one "
                                "before saving")
    document = {"version": 1, "origin_ns": int(start_ns), "bag": bag_name,
                **({"laps": laps} if laps else {}), "states": document_states}
    try:
        return parse_labels(document, source="labels sent by the page")
    except DatasetError as err:
        raise LabelRequestError(str(err)) from err


class LabelsFile:
    """The labels file a labelling session reads and saves (atomically); the session's first
    save over an existing file copies it to ``<name>.bak`` first."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._backed_up = False

    @property
    def backup_path(self) -> Path:
        """Where the earlier file is kept."""
        return self.path.with_name(self.path.name + ".bak")

    def read(self) -> GroundTruth | None:
        """The labels in the file, or ``None`` when it does not exist yet."""
        return load_labels(self.path) if self.path.exists() else None

    def save(self, truth: GroundTruth) -> Path | None:
        """Write ``truth`` atomically; returns the backup written now, if any."""
        backup = None
        if self.path.exists() and not self._backed_up:
            try:
                partial = self.backup_path.with_name(self.backup_path.name + ".tmp")
                shutil.copy2(self.path, partial)
                partial.replace(self.backup_path)
            except OSError as err:
                raise DatasetError(f"labels file '{self.path}': cannot keep a backup at "
                                   f"'{self.backup_path}' ({err.strerror}); nothing was "
                                   "written") from err
            backup = self.backup_path
        self.path.parent.mkdir(parents=True, exist_ok=True)
        save_labels(truth, self.path)
        self._backed_up = True
        return backup

