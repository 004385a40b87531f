"""Score recognizers on an image bag offline, per state, against ground-truth intervals.

Frames are decoded and scored as the node does (:func:`.scoring.score_embeddings`), so the
states equal what it publishes; labels apply at bag (receive) time, out of view is not scored."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.bags.bag_files import header_stamp_ns, iter_image_messages
from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.core.embedders import ImageEmbedder
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.core.bank import StabilityConfig, StateFilterBank
from clip_state_recognition.core.safe_documents import JsonValue
from clip_state_recognition.errors import ImageDecodeError
from clip_state_recognition.offline.confusion import Confusion, count_confusion
from clip_state_recognition.usecases.scoring import ScoringBank, score_embeddings
from clip_state_recognition.usecases.view_scoring import ViewScore, score_views

DEFAULT_BATCH_SIZE = 16


@dataclass(frozen=True)
class FrameDecision:
    """Every recognizer's decision on one bag frame, in bank order (``raw_states``: e > C_thre)."""

    stamp_ns: int
    bag_time_ns: int
    topic: str
    scores: tuple[float, ...]
    states: tuple[bool | None, ...]
    raw_states: tuple[bool, ...]
    in_view: tuple[bool, ...] = ()
    gate_margins: tuple[float | None, ...] = ()


@dataclass(frozen=True)
class SkippedFrame:
    """A frame that could not be decoded (the node would skip it too)."""

    bag_time_ns: int
    topic: str
    reason: str


@dataclass(frozen=True)
class StateAccuracy(Confusion):
    """A :class:`Confusion` of a state's in-view frames, and its decided frames out of view."""

    name: str = ""
    out_of_view: int = 0

    @property
    def frames(self) -> int:
        """Scored frames."""
        return self.total

    def to_dict(self) -> dict[str, JsonValue]:
        """Counts and accuracy as plain values (for JSON)."""
        return {"name": self.name, "frames": self.frames, "correct": self.correct,
                "accuracy": self.accuracy, "true_positives": self.true_positives,
                "true_negatives": self.true_negatives, "false_positives": self.false_positives,
                "false_negatives": self.false_negatives, "out_of_view": self.out_of_view}


@dataclass(frozen=True)
class WrongInterval:
    """A run of in-view frames decided wrong (``*_s``: after ``origin_ns``; ``truth``: label)."""

    start_ns: int
    end_ns: int
    start_s: float
    end_s: float
    frames: int
    truth: bool

    def to_dict(self) -> dict[str, JsonValue]:
        """Plain values (for JSON)."""
        return {"start_s": self.start_s, "end_s": self.end_s, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "frames": self.frames, "truth": self.truth}


def wrong_intervals(decisions: Iterable[tuple[int, bool | None]], truth: GroundTruth, name: str
                    ) -> tuple[WrongInterval, ...]:
    """State ``name``'s runs of wrong frames in time-ordered ``(bag_time_ns, state)`` pairs."""
    runs: list[WrongInterval] = []
    current: list[int] = []
    current_label: bool | None = None

    def close() -> None:
        if current:
            runs.append(WrongInterval(current[0], current[-1], truth.seconds(current[0]),
                                      truth.seconds(current[-1]), len(current),
                                      bool(current_label)))
            current.clear()

    for bag_time, decided in decisions:
        label = truth.label(name, bag_time)
        wrong = label is not None and (decided is None or (label > 0) != bool(decided))
        if not wrong or (label is not None and (label > 0) != current_label):
            close()
        if wrong and label is not None:
            current_label = label > 0
            current.append(int(bag_time))
    close()
    return tuple(runs)


def format_wrong_intervals(wrong: Mapping[str, Sequence[WrongInterval]]) -> str:
    """One line per state with its wrong runs: ``start-end s (frames, truth)``."""
    width = max([len("state"), *(len(name) for name in wrong)])
    lines = ["wrong intervals (seconds after the labels' origin_ns; frames; the truth there):"]
    for name, runs in wrong.items():
        text = ", ".join(f"{run.start_s:.2f}-{run.end_s:.2f} s ({run.frames}, "
                         f"{'holds' if run.truth else 'not'})" for run in runs)
        lines.append(f"  {name:<{width}}  {text or 'none'}")
    return "\n".join(lines)


@dataclass(frozen=True)
class BagEvaluation:
    """The result of :func:`evaluate_bag` (``unlabelled``: the recognizers not scored)."""

    bag: str
    names: tuple[str, ...]
    frames: tuple[FrameDecision, ...]
    per_state: Mapping[str, StateAccuracy]
    unrecognized: tuple[str, ...] = ()
    unlabelled: tuple[str, ...] = ()
    skipped: tuple[SkippedFrame, ...] = field(default=())
    thresholds: tuple[float, ...] = ()
    stability: StabilityConfig = field(default_factory=StabilityConfig)
    wrong: Mapping[str, tuple[WrongInterval, ...]] = field(default_factory=dict)
    views: Mapping[str, ViewScore] = field(default_factory=dict)

    @property
    def mean_accuracy(self) -> float | None:
        """The mean of the per-state accuracies (states with scored frames)."""
        values = [item.accuracy for item in self.per_state.values() if item.accuracy is not None]
        return float(np.mean(values)) if values else None

    def to_dict(self) -> dict[str, JsonValue]:
        """A JSON-ready summary with the per-frame decisions."""
        return {
            "bag": self.bag, "names": list(self.names), "thresholds": list(self.thresholds),
            "hysteresis": self.stability.hysteresis,
            "consecutive_frames": self.stability.consecutive_frames,
            "mean_accuracy": self.mean_accuracy,
            "per_state": {name: {**item.to_dict(), "wrong_intervals": [
                run.to_dict() for run in self.wrong.get(name, ())],
                "view": self.views[name].to_dict() if name in self.views else None}
                for name, item in self.per_state.items()},
            "unrecognized": list(self.unrecognized), "unlabelled": list(self.unlabelled),
            "skipped": [asdict(item) for item in self.skipped],
            "frames": [{"stamp_ns": item.stamp_ns, "bag_time_ns": item.bag_time_ns,
                        "topic": item.topic, "scores": list(item.scores),
                        "states": list(item.states), "raw_states": list(item.raw_states),
                        "in_view": list(item.in_view),
                        "gate_margins": list(item.gate_margins)}
                       for item in self.frames],
        }


def decide_frames(bag: str | Path, bank: ScoringBank, embedder: ImageEmbedder, *,
                  topic: str | None = None, batch_size: int = DEFAULT_BATCH_SIZE,
                  stability: StabilityConfig | None = None,
                  stability_overrides: Mapping[str, StabilityConfig] | None = None,
                  progress: Callable[[int], None] | None = None,
                  ) -> tuple[list[FrameDecision], list[SkippedFrame]]:
    """Decide every recognizer on every frame of ``topic`` (``None``: all image topics) as the
    node would, in bag order; ``progress`` gets the count decided after each batch."""
    filters = StateFilterBank()
    filters.configure(stability or StabilityConfig(), stability_overrides)
    decisions: list[FrameDecision] = []
    skipped: list[SkippedFrame] = []
    pending: list[tuple[int, int, str, NDArray[np.uint8]]] = []

    def flush() -> None:
        if not pending:
            return
        embeddings = embedder.embed_images([image for *_, image in pending])
        scored = score_embeddings(np.asarray(embeddings), bank=bank, filters=filters,
                                  times_s=[bag_time / 1e9 for _, bag_time, _, _ in pending])
        for (stamp, bag_time, name, _), frame in zip(pending, scored):
            decisions.append(FrameDecision(
                stamp, bag_time, name, tuple(result.score for result in frame.results),
                frame.states, tuple(result.state for result in frame.results),
                tuple(view.in_view for view in frame.views),
                tuple(view.gate_margin for view in frame.views)))
        pending.clear()
        if progress is not None:
            progress(len(decisions))

    for bag_time, name, message in iter_image_messages(bag, topic=topic):
        try:
            image = decode_image_message(message, source=name)
        except ImageDecodeError as err:
            skipped.append(SkippedFrame(bag_time, name, str(err)))
            continue
        pending.append((header_stamp_ns(message), bag_time, name, image))
        if len(pending) >= max(1, batch_size):
            flush()
    flush()
    return decisions, skipped


def score_decisions(decisions: Iterable[tuple[int, Mapping[str, bool | None]]], truth: GroundTruth,
                    *, names: Sequence[str] | None = None) -> dict[str, StateAccuracy]:
    """Per-state accuracy of ``(bag_time_ns, {name: state})`` frames (``None``: wrong in view)."""
    wanted = list(truth.names if names is None else names)
    labels: dict[str, list[int]] = {name: [] for name in wanted}
    decided: dict[str, list[bool]] = {name: [] for name in wanted}
    out_of_view = dict.fromkeys(wanted, 0)
    for bag_time, states in decisions:
        for name in (name for name in wanted if name in states):
            label = truth.label(name, bag_time) if name in truth.states else None
            if label is None:
                out_of_view[name] += 1
            else:
                labels[name].append(label)
                decided[name].append(not label > 0 if states[name] is None else bool(states[name]))
    return {name: StateAccuracy(**asdict(count_confusion(labels[name], decided[name])),
                                name=name, out_of_view=out_of_view[name]) for name in wanted}


def evaluate_bag(bag: str | Path, truth: GroundTruth, bank: ScoringBank, embedder: ImageEmbedder,
                 *, topic: str | None = None, batch_size: int = DEFAULT_BATCH_SIZE,
                 stability: StabilityConfig | None = None,
                 stability_overrides: Mapping[str, StabilityConfig] | None = None,
                 progress: Callable[[int], None] | None = None) -> BagEvaluation:
    """Decide every frame (:func:`decide_frames`) and score each state against the labels."""
    names = tuple(bank.names)
    decisions, skipped = decide_frames(bag, bank, embedder, topic=topic, batch_size=batch_size,
                                       stability=stability,
                                       stability_overrides=stability_overrides, progress=progress)
    scored = [name for name in names if name in truth.states]
    per_state = score_decisions(
        ((item.bag_time_ns, dict(zip(names, item.states))) for item in decisions), truth,
        names=scored)
    ordered = sorted(decisions, key=lambda item: item.bag_time_ns)
    wrong = {name: wrong_intervals(((item.bag_time_ns, item.states[names.index(name)])
                                    for item in ordered), truth, name) for name in scored}
    gated = [index for index, has_gate in enumerate(bank.gated) if has_gate]
    views = score_views(
        ((item.bag_time_ns, dict(zip(names, item.states)),
          {names[index]: item.in_view[index] for index in gated}) for item in ordered),
        truth, names=scored)
    return BagEvaluation(
        bag=str(bag), names=names, frames=tuple(decisions), per_state=per_state,
        unrecognized=tuple(name for name in truth.names if name not in names),
        unlabelled=tuple(name for name in names if name not in truth.states),
        skipped=tuple(skipped),
        thresholds=tuple(float(value) for value in np.asarray(bank.thresholds)),
        stability=stability or StabilityConfig(), wrong=wrong, views=views)


def format_accuracy_table(per_state: Mapping[str, StateAccuracy]) -> str:
    """A plain-text table: state, frames, correct, accuracy, FP, FN, mean at the bottom."""
    width = max([len("state"), *(len(name) for name in per_state)])
    lines = [f"{'state':<{width}}  frames  correct  accuracy   FP   FN"]
    values = [item.accuracy for item in per_state.values() if item.accuracy is not None]
    for name, item in per_state.items():
        accuracy = "    -" if item.accuracy is None else f"{100 * item.accuracy:5.1f}%"
        lines.append(f"{name:<{width}}  {item.frames:6d}  {item.correct:7d}  {accuracy:>8}"
                     f"  {item.false_positives:3d}  {item.false_negatives:3d}")
    if values:
        lines.append(f"{'mean':<{width}}  {'':6}  {'':7}  {100 * float(np.mean(values)):7.1f}%")
    return "\n".join(lines)
