"""``clip-state evaluate``: accuracy of recognizer files on labelled data, scored as the node
scores frames (``--sims``: cached similarities, no CLIP); exit status 2 if a file is rejected."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.cli.evaluate_bag import (EXIT_REJECTED, add_bag_arguments,
                                                     print_errors, run_bag)
from clip_state_recognition.cli.model_options import (add_batch_size_argument, add_model_arguments,
                                                      embedder_from_args, model_spec_from_args)
from clip_state_recognition.offline.dataset import (iter_image_batches, labels_of,
                                                    scan_image_folder_dataset)
from clip_state_recognition.errors import (ClipStateError, DatasetError, RecognizerFileError,
                                           SimilarityFileError)
from clip_state_recognition.core.bank import RecognizerBank, StateFilterBank
from clip_state_recognition.core.recognizer_file import Recognizer, load_recognizers
from clip_state_recognition.offline.confusion import count_confusion
from clip_state_recognition.offline.report import format_percent, write_json_document
from clip_state_recognition.offline.similarity_file import load_similarities
from clip_state_recognition.usecases.scoring import score_embeddings


@dataclass(frozen=True)
class ScoredSplit:
    """One labelled split: T labels (+1/-1) and ``T x R`` decisions, column r for recognizer r."""

    name: str
    labels: NDArray[np.int64]
    states: NDArray[np.bool_]


@dataclass
class Evaluation:
    """What a data source hands back: recognizers, rejections and scored splits."""

    source: str
    model: str | None
    recognizers: list[Recognizer]
    errors: list[ClipStateError]
    splits: list[ScoredSplit] = field(default_factory=list)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``evaluate`` subcommand."""
    parser = subparsers.add_parser(
        "evaluate", help="accuracy of recognizer files on a dataset or similarity file",
        description="Score recognizer files on the opt/eval splits of a labelled image "
        "folder (embedding it with CLIP) or of a similarity file, and print their accuracy.")
    parser.add_argument("dataset", type=Path, nargs="?", default=None, metavar="DATASET",
                        help="labelled image folder (give it before --recognizers)")
    parser.add_argument("--sims", type=Path, default=None, metavar="SIMS.npz",
                        help="similarity file to use instead of a dataset (no CLIP needed)")
    parser.add_argument("--recognizers", type=Path, nargs="+", required=True,
                        metavar="FILE_OR_DIR", help="recognizer files and/or folders of them")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT",
                        help="also write the results as JSON (accuracies in percent)")
    add_model_arguments(parser)
    add_batch_size_argument(parser)
    add_bag_arguments(parser)
    return parser


def from_similarities(args: argparse.Namespace) -> Evaluation:
    """Score the recognizers on the splits of a similarity file."""
    sims = load_similarities(args.sims)
    recognizers, file_errors = load_recognizers(args.recognizers, expected_model=sims.model_ref)
    errors: list[ClipStateError] = list(file_errors)
    usable = []
    for recognizer in recognizers:
        missing = [text for text in recognizer.texts if text not in sims.prompts]
        if missing:
            errors.append(SimilarityFileError(
                f"{recognizer.source}: prompt '{missing[0]}' of recognizer '{recognizer.name}' "
                f"is not in {args.sims} ({len(missing)} missing); re-run 'clip-state embed' "
                "with a prompt file that holds it, or evaluate on the images"))
            continue
        usable.append(recognizer)
    splits = [("opt", sims.a_opt, sims.y_opt)]
    if sims.a_eval is not None and sims.y_eval is not None:
        splits.append(("eval", sims.a_eval, sims.y_eval))
    # The file's similarities are ``P @ v`` already: the bank's prompts are the unit axes.
    bank = RecognizerBank([replace(recognizer, gate=None) for recognizer in usable],
                          np.eye(len(sims.prompts)), prompt_texts=sims.prompts)
    scored = [ScoredSplit(name, labels, decide(bank, similarities))
              for name, similarities, labels in splits]
    return Evaluation(str(args.sims), sims.model, usable, errors, scored)


def from_dataset(args: argparse.Namespace) -> Evaluation:
    """Embed a labelled image folder and score it with a recognizer bank."""
    dataset = scan_image_folder_dataset(args.dataset, require_opt=False)
    expected = model_spec_from_args(args).model_ref()
    recognizers, errors = load_recognizers(args.recognizers, expected_model=expected)
    evaluation = Evaluation(str(args.dataset), expected.describe(), list(recognizers),
                            list(errors))
    if not recognizers:
        return evaluation
    embedder = embedder_from_args(args, parity_recognizers=recognizers, check_source=args.dataset)
    bank = RecognizerBank.build(recognizers, embedder)
    for name in ("opt", "eval"):
        files = dataset.split(name)
        if not files:
            continue
        rows = [decide(bank, embedder.embed_images(images))
                for _, images in iter_image_batches(files, batch_size=args.batch_size)]
        evaluation.splits.append(ScoredSplit(name, labels_of(files), np.concatenate(rows)))
    return evaluation


def decide(bank: RecognizerBank, embeddings: NDArray[np.float32] | NDArray[np.float64]
           ) -> NDArray[np.bool_]:
    """``T x R`` per-frame decisions of every recognizer, as the node scores frames."""
    frames = score_embeddings(embeddings, bank=bank, filters=StateFilterBank())
    return np.array([[result.state for result in frame.results] for frame in frames],
                    dtype=bool).reshape(len(frames), len(bank))


def split_metrics(labels: NDArray[np.int64], states: NDArray[np.bool_]) -> dict[str, Any]:
    """Counts and accuracy (percent) of one recognizer on one split."""
    confusion = count_confusion(labels == 1, states)
    counts = {"n": int(labels.size), "true_positive": confusion.true_positives,
              "false_positive": confusion.false_positives,
              "true_negative": confusion.true_negatives,
              "false_negative": confusion.false_negatives}
    accuracy = confusion.correct / max(counts["n"], 1)
    return {"accuracy": 100.0 * accuracy, **counts}


def results_document(evaluation: Evaluation) -> dict[str, Any]:
    """The JSON document of ``--json``."""
    entries = [{"name": recognizer.name, "file": recognizer.source, "fitted": recognizer.fitted,
                "method": recognizer.provenance.method, "threshold": recognizer.threshold,
                "splits": {split.name: split_metrics(split.labels, split.states[:, index])
                           for split in evaluation.splits}}
               for index, recognizer in enumerate(evaluation.recognizers)]
    return {"source": evaluation.source, "model": evaluation.model, "recognizers": entries,
            "errors": [str(error) for error in evaluation.errors]}


def results_table(document: dict[str, Any]) -> str:
    """The printed table: one line per recognizer and split."""
    width = max([len("recognizer")] + [len(entry["name"]) for entry in document["recognizers"]])
    header = (f"{'recognizer':<{width}} {'split':<5} {'n':>5} {'acc%':>6} {'TP':>4} "
              f"{'FP':>4} {'TN':>4} {'FN':>4}  file")
    lines = [header, "-" * len(header)]
    for entry in document["recognizers"]:
        note = "" if entry["fitted"] else "  (not fitted: placeholder threshold)"
        for split_name, metrics in entry["splits"].items():
            lines.append(f"{entry['name']:<{width}} {split_name:<5} {metrics['n']:>5} "
                         f"{format_percent(metrics['accuracy']):>6} {metrics['true_positive']:>4} "
                         f"{metrics['false_positive']:>4} {metrics['true_negative']:>4} "
                         f"{metrics['false_negative']:>4}  {entry['file']}{note}")
    return "\n".join(lines)


def _check_sources(args: argparse.Namespace) -> None:
    sources = {"DATASET": args.dataset, "--sims": args.sims, "--bag": args.bag}
    given = [name for name, value in sources.items() if value is not None]
    if len(given) != 1:
        what = " and ".join(given) if given else "none"
        raise DatasetError(f"give exactly one of DATASET, --sims SIMS.npz or --bag BAG ({what} "
                           "given); put DATASET before --recognizers, which takes several paths")
    if args.batch_size < 1:
        raise DatasetError(f"--batch-size must be at least 1, got {args.batch_size}")
    if args.json is not None and (args.json.is_dir() or not args.json.parent.is_dir()):
        raise ClipStateError(f"{args.json}: --json needs a file path in an existing folder")


def run(args: argparse.Namespace) -> int:
    """Evaluate the recognizers and print (and optionally save) the results."""
    _check_sources(args)
    if args.bag is not None:
        return run_bag(args)
    evaluation = from_similarities(args) if args.sims is not None else from_dataset(args)
    if not evaluation.recognizers:
        print_errors(evaluation.errors)
        if not evaluation.errors:
            raise RecognizerFileError("no recognizer to evaluate", path=None)
        return EXIT_REJECTED
    document = results_document(evaluation)
    if args.json is not None:
        write_json_document(document, args.json)
    print(results_table(document))
    print_errors(evaluation.errors)
    return EXIT_REJECTED if evaluation.errors else 0
