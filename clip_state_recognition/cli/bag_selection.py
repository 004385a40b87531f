"""The frame-selection options of ``clip-state embed --bag`` and ``clip-state dataset``."""

from __future__ import annotations

import argparse
from pathlib import Path

from clip_state_recognition.bags.labels import GroundTruth, load_labels
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.usecases.bag_selection import (DEFAULT_MAX_PER_CLASS, DEFAULT_SPLIT,
                                                           SPLIT_HELP, BagFrameList, SplitRule,
                                                           StateSelection, list_bag_frames,
                                                           parse_split, select_state_frames)


def add_selection_arguments(parser: argparse.ArgumentParser, *, bag_required: bool) -> None:
    """Add the options of frames from a labelled bag."""
    group = parser.add_argument_group("frames from a labelled bag")
    group.add_argument("--bag", type=Path, default=None, required=bag_required, metavar="BAG",
                       help="rosbag2 folder (or .mcap / .db3) to take frames from "
                       "(needs --labels)")
    group.add_argument("--labels", type=Path, default=None, metavar="LABELS.yaml",
                       help="its ground-truth state intervals ('clip-state label' writes them)")
    group.add_argument("--topic", default=None, metavar="TOPIC",
                       help="image topic (default: the bag's only image topic)")
    group.add_argument("--split", default=DEFAULT_SPLIT, metavar="RULE",
                       help=f"how frames go to the fit (opt) and check (eval) sets, never by "
                       f"random frames: {SPLIT_HELP}; default {DEFAULT_SPLIT}")
    group.add_argument("--max-per-class", type=int, default=DEFAULT_MAX_PER_CLASS,
                       metavar="N", help="at most N frames per class and set, spread evenly "
                       f"over the intervals (default {DEFAULT_MAX_PER_CLASS})")
    group.add_argument("--state", action="append", default=[], metavar="NAME",
                       help="only this labelled state (repeatable; default: every labelled "
                       "state that has a prompt spec)")


def load_bag_inputs(args: argparse.Namespace) -> tuple[GroundTruth, BagFrameList, SplitRule]:
    """The labels, the topic's frames and the split rule the options name (checked)."""
    if args.labels is None:
        raise DatasetError("--bag needs --labels LABELS.yaml (the ground-truth intervals; "
                           "write them with 'clip-state label BAG')")
    if args.max_per_class < 1:
        raise DatasetError(f"--max-per-class must be at least 1, got {args.max_per_class}")
    rule = parse_split(args.split)
    truth = load_labels(args.labels)
    frames = list_bag_frames(args.bag, topic=args.topic)
    unknown = [name for name in args.state if name not in truth.states]
    if unknown:
        raise DatasetError(f"{truth.source}: --state {unknown[0]} is not labelled; labelled "
                           f"states: {', '.join(truth.names)}")
    return truth, frames, rule


def select(truth: GroundTruth, frames: BagFrameList, rule: SplitRule, names: list[str], *,
           max_per_class: int) -> list[StateSelection]:
    """Every named state's frames (:func:`select_state_frames`)."""
    return [select_state_frames(frames.bag_times_ns, truth, name, rule=rule,
                                max_per_class=max_per_class, bag=frames.bag) for name in names]


def describe_selection(item: StateSelection, rule: SplitRule) -> str:
    """``10 true + 10 false fit frames (lap 1), 24 + 24 check frames (...)``."""
    def counts(labels: tuple[int, ...]) -> str:
        return f"{labels.count(1)} true + {labels.count(-1)} false"

    return (f"{counts(item.y_opt)} fit frames ({rule.describe('opt')}), {counts(item.y_eval)} "
            f"check frames ({rule.describe('eval')}) of {item.in_view} in view")
