"""What the demo prints while it runs: the live table of published states."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from clip_state_recognition.bags.bag_files import header_stamp_ns, iter_image_messages
from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.ros.node_frame import NodeFrame
from clip_state_recognition.demo.config import DemoResult, IMAGE_TOPIC


def describe_paths(paths: Sequence[Path]) -> str:
    """``recognizers/fixture``, or ``5 files in /tmp/x`` for files sharing a grandparent."""
    if len(paths) == 1:
        return str(paths[0])
    parents = {path.parent.parent for path in paths}
    if len(parents) == 1:
        return f"{len(paths)} files in {parents.pop()}"
    return ", ".join(str(path) for path in paths)


def published_changes(result: DemoResult, names: Sequence[str]) -> int:
    """How often a published state of ``names`` changed between consecutive frames."""
    return sum(1 for before, after in zip(result.frames, result.frames[1:]) for name in names
               if before.states.get(name) is not None and after.states.get(name) is not None
               and before.states[name] != after.states[name])


def bag_stamps(bag: Path) -> dict[int, int]:
    """Header stamp to bag time of every image frame of ``bag``."""
    return {header_stamp_ns(message): bag_time
            for bag_time, _, message in iter_image_messages(bag, topic=IMAGE_TOPIC)}


class LiveTable:
    """Prints one row whenever one of its published states changes, with the state in view."""

    def __init__(self, names: Sequence[str], truth: GroundTruth, stamps: dict[int, int],
                 printer: Callable[[str], None]):
        self._names = list(names)
        self._truth = truth
        self._stamps = stamps
        self._printer = printer
        self._last: dict[str, bool | None] | None = None
        self._widths = [max(len(name), 5) for name in self._names]

    def header(self) -> None:
        """Print the column names."""
        cells = "  ".join(f"{name:^{width}}" for name, width in zip(self._names, self._widths))
        self._printer(f"{'bag t':>7}  {cells}  in view (truth)")

    def update(self, frame: NodeFrame) -> None:
        """Print a row if any of the table's states differs from the last row."""
        shown = {name: frame.states.get(name) for name in self._names}
        if self._last == shown:
            return
        bag_time = self._stamps.get(frame.stamp_ns, frame.stamp_ns)
        cells = []
        for name, width in zip(self._names, self._widths):
            value = frame.states.get(name)
            text = "-" if value is None else ("ON" if value else "off")
            if self._last is not None and self._last.get(name) != value:
                text = f"*{text}*"
            cells.append(f"{text:^{width}}")
        in_view = []
        for name in self._names:
            label = self._truth.label(name, bag_time) if name in self._truth.states else None
            if label is not None:
                verdict = "ok" if frame.states.get(name) == (label > 0) else "WRONG"
                in_view.append(f"{name} ({'ON' if label > 0 else 'off'}, {verdict})")
        seconds = self._truth.seconds(bag_time)
        self._printer(f"{seconds:6.2f}s  {'  '.join(cells)}  {', '.join(in_view) or '-'}")
        self._last = shown
