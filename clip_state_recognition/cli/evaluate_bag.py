"""``clip-state evaluate --bag``: every frame scored as the node would, each state against the
labels where it is in view; a state in view on no frame, or labels matching nothing: exit 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from clip_state_recognition.usecases.view_scoring import format_view_table
from clip_state_recognition.usecases.bag_evaluation import (BagEvaluation, evaluate_bag,
                                                            format_accuracy_table,
                                                            format_wrong_intervals)
from clip_state_recognition.usecases.bag_selection import labels_miss_error
from clip_state_recognition.cli.model_options import embedder_from_args, model_spec_from_args
from clip_state_recognition.errors import ClipStateError, DatasetError, RecognizerFileError
from clip_state_recognition.bags.labels import load_labels
from clip_state_recognition.core.recognizer_file import load_recognizers
from clip_state_recognition.core.bank import RecognizerBank, StabilityConfig, own_config
from clip_state_recognition.offline.report import write_json_document

EXIT_REJECTED = 2
HYSTERESIS_MAX = 1.0  # the node's parameter ranges
CONSECUTIVE_FRAMES_MAX = 1000


def add_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the bag mode's options to the evaluate parser."""
    group = parser.add_argument_group("bag mode")
    group.add_argument("--bag", type=Path, default=None,
                       metavar="BAG", help="rosbag2 folder to evaluate on (needs --labels)")
    group.add_argument("--labels", type=Path, default=None, metavar="LABELS",
                       help="ground-truth state intervals of the bag (YAML or JSON)")
    group.add_argument("--topic", default=None, metavar="TOPIC",
                       help="image topic of the bag (default: every image topic)")
    group.add_argument("--hysteresis", type=float, default=0.0, metavar="H",
                       help="hysteresis band on the margin, as the node's 'hysteresis' "
                       "parameter (0 to 1; default 0: off, the paper's rule)")
    group.add_argument("--consecutive-frames", type=int, default=1, metavar="N",
                       help="frames in a row that must agree before a state changes, as the "
                       "node's 'consecutive_frames' parameter (1 to 1000; default 1: off)")
    group.add_argument("--stability", action="append", default=[], metavar="NAME:H:N",
                       help="recognizer NAME's own hysteresis H and frame count N, as the "
                       "node's stability.NAME.hysteresis and stability.NAME.consecutive_frames "
                       "(H < 0 or N < 1: use --hysteresis / --consecutive-frames); repeatable")
    group.add_argument("--plots", type=Path, default=None, metavar="DIR",
                       help="write DIR/<state>.png per state: its margin e - C_thre over bag "
                       "time, the truth shaded, the in-view intervals marked")


def print_errors(errors: Sequence[ClipStateError]) -> None:
    """Each error as one ``clip-state evaluate: error:`` line on standard error."""
    for error in errors:
        print(f"clip-state evaluate: error: {error}", file=sys.stderr)


def stability_from_args(args: argparse.Namespace) -> StabilityConfig:
    """The stability filter of ``--hysteresis`` and ``--consecutive-frames``."""
    hysteresis, frames = float(args.hysteresis), int(args.consecutive_frames)
    if not 0.0 <= hysteresis <= HYSTERESIS_MAX:
        raise ClipStateError(f"--hysteresis must be between 0 and {HYSTERESIS_MAX:g} (the "
                             f"node's range), got {args.hysteresis}")
    if not 1 <= frames <= CONSECUTIVE_FRAMES_MAX:
        raise ClipStateError("--consecutive-frames must be between 1 and "
                             f"{CONSECUTIVE_FRAMES_MAX} (the node's range), got {frames}")
    return StabilityConfig(hysteresis=hysteresis, consecutive_frames=frames)


def stability_overrides_from_args(args: argparse.Namespace, default: StabilityConfig
                                  ) -> dict[str, StabilityConfig]:
    """Per recognizer name, its filter from the ``--stability NAME:H:N`` options."""
    overrides: dict[str, StabilityConfig] = {}
    for text in args.stability:
        parts = str(text).rsplit(":", 2)
        try:
            name, hysteresis, frames = parts[0], float(parts[1]), int(parts[2])
        except (IndexError, ValueError) as err:
            raise ClipStateError(f"--stability {text}: expected NAME:HYSTERESIS:FRAMES, e.g. "
                                 "door_open:0.02:3 (-1 or 0 keeps the default)") from err
        if not name or hysteresis > HYSTERESIS_MAX or frames > CONSECUTIVE_FRAMES_MAX:
            raise ClipStateError(f"--stability {text}: needs a name, a hysteresis up to "
                                 f"{HYSTERESIS_MAX:g} and at most {CONSECUTIVE_FRAMES_MAX} frames")
        overrides[name] = own_config(default, hysteresis=hysteresis, consecutive_frames=frames)
    return overrides


def results_document(evaluation: BagEvaluation, *, model: str) -> dict[str, Any]:
    """The JSON document of ``--json`` in bag mode (accuracies in percent)."""
    document: dict[str, Any] = {**evaluation.to_dict(), "model": model}
    for entry in document["per_state"].values():
        if entry["accuracy"] is not None:
            entry["accuracy"] = 100.0 * entry["accuracy"]
    if document["mean_accuracy"] is not None:
        document["mean_accuracy"] = 100.0 * document["mean_accuracy"]
    return document


def run_bag(args: argparse.Namespace) -> int:
    """Evaluate recognizers on a bag against its labels; print the per-state table."""
    if args.labels is None:
        raise ClipStateError("--bag needs --labels LABELS (the ground-truth intervals)")
    stability = stability_from_args(args)
    overrides = stability_overrides_from_args(args, stability)
    truth = load_labels(args.labels)
    expected = model_spec_from_args(args).model_ref()
    recognizers, errors = load_recognizers(args.recognizers, expected_model=expected)
    print_errors(errors)
    if not recognizers:
        if not errors:
            raise RecognizerFileError("no recognizer to evaluate", path=None)
        return EXIT_REJECTED
    embedder = embedder_from_args(args, parity_recognizers=recognizers, check_source=args.bag)
    bank = RecognizerBank.build(recognizers, embedder)
    if not any(recognizer.name in truth.states for recognizer in recognizers):
        raise DatasetError(
            f"{args.labels}: no recognizer is named after a labelled state (labelled: "
            f"{', '.join(truth.names)}; recognizers: "
            f"{', '.join(recognizer.name for recognizer in recognizers)}); name the "
            "recognizers after the states (optimize names them after the similarity file's "
            "task) or rename the states in the labels")
    evaluation = evaluate_bag(args.bag, truth, bank, embedder, topic=args.topic,
                              batch_size=args.batch_size, stability=stability,
                              stability_overrides=overrides)
    unseen = [name for name, item in evaluation.per_state.items() if item.frames == 0]
    if len(unseen) == len(evaluation.per_state):
        raise labels_miss_error(truth, [item.bag_time_ns for item in evaluation.frames],
                                bag=args.bag, what="no labelled state is in view on any frame")
    if args.json is not None:
        write_json_document(results_document(evaluation, model=expected.describe()), args.json)
    filtered = ("" if stability.is_paper_behaviour else
                f", stability: hysteresis {stability.hysteresis:g}, "
                f"{stability.consecutive_frames} consecutive frames")
    print(f"{args.bag}: {len(evaluation.frames)} frames, {len(evaluation.names)} recognizers"
          f"{filtered}")
    print(format_accuracy_table(evaluation.per_state))
    print(format_wrong_intervals({name: runs for name, runs in evaluation.wrong.items()
                                  if name not in unseen}))
    print("view (the node's view gates: out of view it holds the last in-view state; changes "
          "split by the labels' in_view; frames from coming into view to the right value):")
    print(format_view_table({name: view for name, view in evaluation.views.items()
                             if name not in unseen}))
    if args.plots is not None:
        from clip_state_recognition.usecases.bag_plots import write_margin_plots

        written = write_margin_plots(evaluation, truth, args.plots)
        print(f"plots: {len(written)} margin figure(s) in {args.plots}")
    for name in evaluation.unrecognized:
        print(f"note: state '{name}' is labelled but no recognizer has that name")
    for name in sorted(set(overrides) - set(evaluation.names)):
        print(f"note: --stability names '{name}', which no recognizer has")
    for name in evaluation.unlabelled:
        print(f"note: recognizer '{name}' has no ground truth in {args.labels}")
    if evaluation.skipped:
        print(f"note: {len(evaluation.skipped)} frame(s) did not decode, first: "
              f"{evaluation.skipped[0].reason}")
    for name in unseen:
        print(f"clip-state evaluate: error: {args.labels}: state '{name}' is in view on no frame "
              f"of {args.bag}; check its in_view intervals (or the --topic)", file=sys.stderr)
    return EXIT_REJECTED if errors or unseen else 0
