"""How a state's view gate did on a labelled recording: its confusion against the ``in_view``
intervals, the published value's changes in and out of view, and per visit the frames until
it is right (``0``: at once; ``None``: never in that visit)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.core.safe_documents import JsonValue
from clip_state_recognition.offline.confusion import Confusion, count_confusion


@dataclass(frozen=True)
class ViewScore:
    """One state's view measures on a recording (``gate``: ``None`` without one)."""

    name: str
    gate: Confusion | None
    changes_in_view: int
    changes_out_of_view: int
    frames_to_right: tuple[int | None, ...]

    @property
    def worst_frames_to_right(self) -> int | None:
        """The slowest visit's frames to right (``None``: a visit never right, or none)."""
        if not self.frames_to_right or any(value is None for value in self.frames_to_right):
            return None
        return max(value for value in self.frames_to_right if value is not None)

    def to_dict(self) -> dict[str, JsonValue]:
        """Plain values (for JSON)."""
        gate: JsonValue = None if self.gate is None else {
            "accuracy": self.gate.accuracy, "in_view_right": self.gate.true_positives,
            "out_of_view_right": self.gate.true_negatives,
            "in_view_missed": self.gate.false_negatives,
            "out_of_view_taken_as_in_view": self.gate.false_positives}
        return {"name": self.name, "gate": gate, "changes_in_view": self.changes_in_view,
                "changes_out_of_view": self.changes_out_of_view,
                "frames_to_right": list(self.frames_to_right),
                "worst_frames_to_right": self.worst_frames_to_right}


ViewFrame = tuple[int, Mapping[str, "bool | None"], Mapping[str, bool]]
"""``(bag_time_ns, published state per recognizer, in view per gated recognizer)``."""


def score_views(frames: Iterable[ViewFrame], truth: GroundTruth, *,
                names: Sequence[str]) -> dict[str, ViewScore]:
    """Score each state's gate, changes and frames to right on time-ordered ``ViewFrame`` s."""
    labels: dict[str, list[int]] = {name: [] for name in names}
    gate_decided: dict[str, list[bool]] = {name: [] for name in names}
    changes = {name: [0, 0] for name in names}
    previous: dict[str, bool | None] = dict.fromkeys(names)
    was_in_view = dict.fromkeys(names, False)
    pending: dict[str, int | None] = dict.fromkeys(names)
    visits: dict[str, list[int | None]] = {name: [] for name in names}
    for bag_time, states, in_view in frames:
        for name in names:
            if name not in states:
                continue
            label = truth.label(name, bag_time) if name in truth.states else None
            state = states[name]
            if name in in_view:
                labels[name].append(1 if label is not None else -1)
                gate_decided[name].append(bool(in_view[name]))
            if state is not None and previous[name] is not None and state != previous[name]:
                changes[name][0 if label is not None else 1] += 1
            if state is not None:
                previous[name] = state
            labelled_in_view = label is not None
            if labelled_in_view and not was_in_view[name]:
                pending[name] = 0
            elif not labelled_in_view and was_in_view[name] and pending[name] is not None:
                visits[name].append(None)
                pending[name] = None
            was_in_view[name] = labelled_in_view
            count = pending[name]
            if labelled_in_view and count is not None and label is not None:
                if state is not None and state == (label > 0):
                    visits[name].append(count)
                    pending[name] = None
                else:
                    pending[name] = count + 1
    for name in names:
        if pending[name] is not None:
            visits[name].append(None)
    return {name: ViewScore(
        name=name,
        gate=count_confusion(labels[name], gate_decided[name]) if labels[name] else None,
        changes_in_view=changes[name][0], changes_out_of_view=changes[name][1],
        frames_to_right=tuple(visits[name])) for name in names}


def format_view_table(scores: Mapping[str, ViewScore]) -> str:
    """A plain-text table: gate accuracy, changes in and out of view, frames to right."""
    width = max([len("state"), *(len(name) for name in scores)])
    lines = [f"{'state':<{width}}  gate acc  changes in view  out of view  frames to right "
             "(worst; per visit)"]
    for name, score in scores.items():
        accuracy = ("  no gate" if score.gate is None or score.gate.accuracy is None
                    else f"{100 * score.gate.accuracy:8.1f}%")
        worst = score.worst_frames_to_right
        visits = ", ".join("never" if value is None else str(value)
                           for value in score.frames_to_right)
        lines.append(f"{name:<{width}}  {accuracy}  {score.changes_in_view:15d}  "
                     f"{score.changes_out_of_view:11d}  "
                     f"{'never' if worst is None else worst!s:>5} ({visits or '-'})")
    return "\n".join(lines)
