"""``clip-state dataset``: the frames ``embed --bag`` would take, as ``opt/true`` ...
``eval/false`` PNGs named by bag time (``t0012.250s_<ns>.png``, seconds after ``origin_ns``) in
``DIR`` (several states: ``DIR/<state>/``); no ``eval`` folders when they would hold one class."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.bag_selection import (add_selection_arguments, describe_selection,
                                                      load_bag_inputs, select)
from clip_state_recognition.usecases.bag_selection import write_selection_dataset


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``dataset`` subcommand."""
    parser = subparsers.add_parser(
        "dataset", help="write a labelled bag's frames as opt/eval image folders",
        description="Write the labelled in-view frames of BAG, split into fit (opt) and "
        "check (eval) sets by laps, time blocks or a time, as opt/true, opt/false, eval/true, "
        "eval/false PNG folders for 'clip-state embed DATASET' and 'clip-state evaluate'.")
    add_selection_arguments(parser, bag_required=True)
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="dataset folder (several states: one sub-folder per state)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Select the frames and write the folders."""
    truth, frames, rule = load_bag_inputs(args)
    names = list(args.state or truth.names)
    out = Path(args.out)
    for item in select(truth, frames, rule, names, max_per_class=args.max_per_class):
        target = out if len(names) == 1 else out / item.name
        counts = write_selection_dataset(frames, truth, item, target)
        eval_note = "" if "eval/true" in counts else " (no eval folders: one class only)"
        print(f"{target}: state '{item.name}', {describe_selection(item, rule)}{eval_note}")
    return 0
