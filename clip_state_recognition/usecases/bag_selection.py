"""Which frames of a labelled bag to fit a recognizer on, and which to check it on.

A split rule (:func:`parse_split`) sends whole laps or time ranges, never single frames, to a
side; each side keeps at most ``max_per_class`` frames per class, spread evenly."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.bags.bag_files import (choose_image_topic, iter_image_messages,
                                                   iter_raw_image_messages, read_bag_info)
from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.core.embedders import ClipLikeEmbedder, image_text_similarities
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.errors import DatasetError, ImageDecodeError
from clip_state_recognition.offline.similarity_file import SimilaritySet

DEFAULT_MAX_PER_CLASS = 10
DEFAULT_SPLIT = "lap"
DEFAULT_BATCH_SIZE = 32
SPLIT_HELP = ("lap[:K] (fit on lap K, default 1, of the labels' laps; check on the others), "
              "blocks (the state's in-view intervals, alternately fit and check), blocks:S "
              "(S-second blocks after origin_ns, alternately), time:T (fit before T seconds "
              "after origin_ns, check after) or none (fit on every frame, no check set)")


def spread_selection(candidates: NDArray[np.int64], limit: int) -> NDArray[np.int64]:
    """At most ``limit`` of the time-ordered ``candidates``, evenly spaced first to last."""
    if candidates.size <= limit:
        return candidates
    picks = np.round(np.linspace(0, candidates.size - 1, limit)).astype(int)
    return candidates[np.unique(picks)]


@dataclass(frozen=True)
class SplitRule:
    """A parsed ``--split``: ``value`` is the fit lap (from 1), the block seconds (``None``:
    in-view intervals) or the split time after ``origin_ns``; ``text`` the rule as given."""

    kind: str
    value: float | None
    text: str

    def describe(self, side: str) -> str:
        """What ``side`` (``opt`` or ``eval``) holds under this rule, in words."""
        fit = side == "opt"
        if self.kind == "lap":
            lap = int(self.value or 1)
            return f"lap {lap}" if fit else f"the laps other than {lap}"
        if self.kind == "time":
            return f"{'before' if fit else 'from'} {self.value:g} s"
        if self.kind == "blocks":
            blocks = "in-view intervals" if self.value is None else f"{self.value:g} s blocks"
            return f"the {'odd' if fit else 'even'} {blocks}"
        return "every frame" if fit else "nothing"


def parse_split(text: str) -> SplitRule:
    """Parse ``--split``: ``lap``, ``lap:K``, ``blocks``, ``blocks:S``, ``time:T``, ``none``."""
    kind, _, value = str(text).strip().partition(":")
    try:
        number = float(value) if value else None
    except ValueError as err:
        raise DatasetError(f"--split {text}: '{value}' is not a number; {SPLIT_HELP}") from err
    if kind == "none" and number is None:
        return SplitRule("none", None, text)
    if kind == "lap" and (number is None or (number >= 1 and number == int(number))):
        return SplitRule("lap", number or 1.0, text)
    if kind == "blocks" and (number is None or (math.isfinite(number) and number > 0)):
        return SplitRule("blocks", number, text)
    if kind == "time" and number is not None and math.isfinite(number):
        return SplitRule("time", number, text)
    raise DatasetError(f"--split {text}: not a split rule; use {SPLIT_HELP}")


def split_of(bag_time_ns: int, *, rule: SplitRule, truth: GroundTruth, name: str) -> str | None:
    """``opt``, ``eval`` or ``None`` (in neither: outside every lap) for one frame."""
    seconds = truth.seconds(bag_time_ns)
    if rule.kind == "none":
        return "opt"
    if rule.kind == "time":
        return "opt" if seconds < float(rule.value or 0.0) else "eval"
    if rule.kind == "lap":
        lap = truth.lap_at(bag_time_ns)
        return None if lap is None else ("opt" if lap + 1 == int(rule.value or 1) else "eval")
    if rule.value is not None:
        return "opt" if math.floor(seconds / rule.value) % 2 == 0 else "eval"
    in_view = truth.states[name].in_view or ()
    index = next((i for i, interval in enumerate(in_view) if interval.contains(seconds)), None)
    return None if index is None else ("opt" if index % 2 == 0 else "eval")


@dataclass(frozen=True)
class StateSelection:
    """One state's frames (indices into the topic's), their labels and its in-view frames."""

    name: str
    opt: tuple[int, ...]
    eval: tuple[int, ...]
    y_opt: tuple[int, ...]
    y_eval: tuple[int, ...]
    in_view: int

    def side(self, split: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """``(frames, labels)`` of ``opt`` or ``eval``."""
        return (self.opt, self.y_opt) if split == "opt" else (self.eval, self.y_eval)


def frame_id(bag_time_ns: int, truth: GroundTruth) -> str:
    """A bag frame's similarity-file id: ``t<s after origin_ns>s@<bag time ns>``."""
    return f"t{truth.seconds(bag_time_ns):08.3f}s@{int(bag_time_ns)}"


def labels_miss_error(truth: GroundTruth, bag_times_ns: Sequence[int], *, bag: str | Path,
                      what: str) -> DatasetError:
    """The one-line error for labels that match no frame of the bag, saying ``what``."""
    source = truth.source or "the labels"
    if not bag_times_ns:
        return DatasetError(f"{source}: {what}: bag '{bag}' holds no image frame")
    first, last = truth.seconds(min(bag_times_ns)), truth.seconds(max(bag_times_ns))
    origin = ("origin_ns 0: the labels give none, so t = 0 is the Unix epoch"
              if truth.origin_ns == 0 else f"origin_ns {truth.origin_ns}")
    return DatasetError(
        f"{source}: {what}: the {len(bag_times_ns)} frames of bag '{bag}' run from "
        f"{first:.3f} to {last:.3f} s after the labels' t = 0 ({origin}); set origin_ns to the "
        f"bag's start ({min(bag_times_ns)}) or relabel with 'clip-state label'")


def select_state_frames(bag_times_ns: Sequence[int], truth: GroundTruth, name: str, *,
                        rule: SplitRule, max_per_class: int = DEFAULT_MAX_PER_CLASS,
                        bag: str | Path = "the bag") -> StateSelection:
    """State ``name``'s fit and check frames, from every frame's bag time (in time order)."""
    source = truth.source or "the labels"
    if max_per_class < 1:
        raise DatasetError(f"--max-per-class must be at least 1, got {max_per_class}")
    if name not in truth.states:
        raise DatasetError(f"{source}: no state '{name}'; labelled: {', '.join(truth.names)}")
    if rule.kind == "lap" and len(truth.laps) < 2:
        raise DatasetError(f"{source}: --split {rule.text} needs two or more 'laps', the labels "
                           f"give {len(truth.laps)}; add them or use --split blocks or time:T")
    if rule.kind == "lap" and int(rule.value or 1) > len(truth.laps):
        raise DatasetError(f"--split {rule.text}: the labels give only {len(truth.laps)} laps")
    in_view = truth.states[name].in_view or ()
    if rule.kind == "blocks" and rule.value is None and len(in_view) < 2:
        raise DatasetError(f"{source}: state '{name}' has {len(in_view)} in_view interval(s); "
                           "--split blocks alternates them and needs two; use --split "
                           "blocks:S or time:T")
    times = np.asarray(bag_times_ns, dtype=np.int64)
    labels = np.array([truth.label(name, int(t)) or 0 for t in times], dtype=np.int64)
    if not np.any(labels):
        raise labels_miss_error(truth, list(times), bag=bag,
                                what=f"state '{name}' is in view on no frame")
    sides = np.array([split_of(int(t), rule=rule, truth=truth, name=name) or "" for t in times])
    selection = spread_sides(name, labels, sides, max_per_class,
                             in_view=int(np.count_nonzero(labels)))
    for value, word in ((1, "holds"), (-1, "does not hold")):
        if value not in selection.y_opt:
            raise DatasetError(
                f"{source}: state '{name}' {word} on no frame of {rule.describe('opt')} "
                f"(--split {rule.text}); fitting needs frames of both states there: label "
                "them, or choose another --split")
    return selection


def spread_sides(name: str, labels: NDArray[np.int64], sides: NDArray[np.str_],
                 max_per_class: int, *, in_view: int) -> StateSelection:
    """Per side (``""``: neither) and class, at most ``max_per_class`` frames spread evenly."""
    chosen: dict[str, NDArray[np.int64]] = {}
    for side in ("opt", "eval"):
        picks = [spread_selection(np.flatnonzero((sides == side) & (labels == value)),
                                  max_per_class) for value in (1, -1)]
        chosen[side] = np.sort(np.concatenate(picks))
    opt, check = chosen["opt"], chosen["eval"]
    return StateSelection(name, tuple(opt.tolist()), tuple(check.tolist()),
                          tuple(labels[opt].tolist()), tuple(labels[check].tolist()), in_view)


@dataclass(frozen=True)
class BagFrameList:
    """The frames of one image topic of a bag, not decoded: their bag times, in bag order."""

    bag: Path
    topic: str
    bag_times_ns: tuple[int, ...]


def list_bag_frames(bag: str | Path, *, topic: str | None = None) -> BagFrameList:
    """The frames of the bag's image topic (``topic``, or its only one)."""
    name = choose_image_topic(read_bag_info(bag), topic)
    times = tuple(raw.timestamp_ns for raw in iter_raw_image_messages(bag, topic=name))
    return BagFrameList(Path(bag), name, times)


def iter_selected_images(frames: BagFrameList, wanted: set[int]
                         ) -> Iterator[tuple[int, NDArray[np.uint8] | None, str]]:
    """``(index, rgb, "")`` per ``wanted`` frame, ``(index, None, reason)`` if it fails."""
    for index, (_, _, message) in enumerate(iter_image_messages(frames.bag, topic=frames.topic)):
        if index not in wanted:
            continue
        try:
            yield index, decode_image_message(message, source=frames.topic), ""
        except ImageDecodeError as err:
            yield index, None, str(err)


def _side_rows(item: StateSelection, split: str, embeddings: Mapping[int, NDArray[np.float32]],
               text: NDArray[np.float32], frames: BagFrameList, truth: GroundTruth
               ) -> tuple[NDArray[np.float64], NDArray[np.int64], tuple[str, ...]]:
    """Similarities, labels and ids of one side's frames that were embedded."""
    indices, labels = item.side(split)
    kept = [(index, label) for index, label in zip(indices, labels) if index in embeddings]
    if kept:
        rows = np.array([embeddings[index] for index, _ in kept])
        similarity = np.asarray(image_text_similarities(rows, text), np.float64)
    else:
        similarity = np.zeros((0, text.shape[0]), np.float64)
    return (similarity, np.array([label for _, label in kept], np.int64),
            tuple(frame_id(frames.bag_times_ns[index], truth) for index, _ in kept))


@dataclass(frozen=True)
class BagSimilarities:
    """One similarity set per state, and ``(bag_time_ns, reason)`` per frame left out."""

    sets: dict[str, SimilaritySet]
    skipped: tuple[tuple[int, str], ...]


def bag_similarities(frames: BagFrameList, truth: GroundTruth,
                     selections: Sequence[StateSelection],
                     prompts: Mapping[str, tuple[Sequence[str], Sequence[int]]], *,
                     embedder: ClipLikeEmbedder, batch_size: int = DEFAULT_BATCH_SIZE,
                     progress: Callable[[int, int], None] | None = None) -> BagSimilarities:
    """Embed the selected frames once, in batches, and build each state's similarity set."""
    if batch_size < 1:
        raise DatasetError(f"--batch-size must be at least 1, got {batch_size}")
    wanted = {index for item in selections for index in (*item.opt, *item.eval)}
    embeddings: dict[int, NDArray[np.float32]] = {}
    skipped: list[tuple[int, str]] = []
    pending: list[tuple[int, NDArray[np.uint8]]] = []

    def flush() -> None:
        if pending:
            rows = np.asarray(embedder.embed_images([image for _, image in pending]))
            embeddings.update({index: row for (index, _), row in zip(pending, rows)})
            pending.clear()
            if progress is not None:
                progress(len(embeddings), len(wanted))

    for index, image, reason in iter_selected_images(frames, wanted):
        if image is None:
            skipped.append((frames.bag_times_ns[index], reason))
            continue
        pending.append((index, image))
        if len(pending) >= batch_size:
            flush()
    flush()
    sets = {}
    for item in selections:
        texts, polarity = prompts[item.name]
        text = np.asarray(embedder.embed_texts(list(texts)))
        a_opt, y_opt, ids_opt = _side_rows(item, "opt", embeddings, text, frames, truth)
        a_eval, y_eval, ids_eval = _side_rows(item, "eval", embeddings, text, frames, truth)
        if len(set(y_opt.tolist())) < 2:
            raise DatasetError(f"state '{item.name}': the optimisation frames that decode hold "
                               f"one class only ({len(skipped)} frames did not decode)")
        has_eval = y_eval.size > 0
        sets[item.name] = SimilaritySet(
            task=item.name, prompts=tuple(texts), polarity=np.asarray(polarity),
            a_opt=a_opt, y_opt=y_opt, a_eval=a_eval if has_eval else None,
            y_eval=y_eval if has_eval else None, model=embedder.model_ref.describe(),
            ids_opt=ids_opt, ids_eval=ids_eval if has_eval else None,
            model_ref=embedder.model_ref)
    return BagSimilarities(sets, tuple(skipped))


def write_selection_dataset(frames: BagFrameList, truth: GroundTruth,
                            selection: StateSelection, out: str | Path) -> dict[str, int]:
    """Write a selection as ``opt|eval/true|false`` PNGs, all at once; the images per folder."""
    import cv2

    from clip_state_recognition.offline.staged_output import staged_directory

    places: dict[int, list[str]] = {}
    splits = ["opt"] + (["eval"] if len(set(selection.y_eval)) == 2 else [])
    for split in splits:
        indices, labels = selection.side(split)
        for index, label in zip(indices, labels):
            places.setdefault(index, []).append(f"{split}/{'true' if label > 0 else 'false'}")
    counts = {f"{split}/{name}": 0 for split in splits for name in ("true", "false")}
    with staged_directory(out) as staging:
        for folder in counts:
            (staging / folder).mkdir(parents=True, exist_ok=True)
        for index, image, reason in iter_selected_images(frames, set(places)):
            bag_time = frames.bag_times_ns[index]
            if image is None:
                raise DatasetError(f"bag '{frames.bag}': the frame at {bag_time} ns on "
                                   f"'{frames.topic}' does not decode ({reason})")
            file_name = frame_id(bag_time, truth).replace("@", "_") + ".png"
            for folder in places[index]:
                target = staging / folder / file_name
                if not cv2.imwrite(str(target), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
                    raise DatasetError(f"{target}: cannot write the image")
                counts[folder] += 1
    return counts
