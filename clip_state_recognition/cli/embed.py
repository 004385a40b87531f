"""``clip-state embed``: cosine similarities of a labelled image folder (or, with ``--bag``,
:mod:`~clip_state_recognition.cli.embed_bag`) to a prompt set, written once all are embedded."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.bag_selection import add_selection_arguments
from clip_state_recognition.cli.embed_bag import check_out_file, run_bag
from clip_state_recognition.cli.model_options import (add_batch_size_argument,
                                                      add_model_arguments, embedder_from_args)
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.offline.dataset import scan_image_folder_dataset
from clip_state_recognition.offline.similarity_file import save_similarities
from clip_state_recognition.usecases.similarities import compute_similarities


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``embed`` subcommand."""
    parser = subparsers.add_parser(
        "embed", help="compute image-prompt similarities of a labelled dataset",
        description="Embed the images of DATASET (opt/true, opt/false, optional eval/true, "
        "eval/false), or the labelled frames of a bag (--bag, --labels), and the prompts of "
        "PROMPTS.yaml with CLIP and save their cosine similarities to SIMS.npz for "
        "'clip-state optimize'.")
    parser.add_argument("dataset", type=Path, nargs="?", default=None, metavar="DATASET",
                        help="labelled image folder (or --bag)")
    parser.add_argument("--prompts", type=Path, required=True, action="append",
                        metavar="PROMPTS.yaml", help="prompt file (see 'clip-state prompts'); "
                        "with --bag repeatable, or a folder of prompt specs named after the "
                        "labelled states")
    parser.add_argument("--out", type=Path, required=True, metavar="SIMS.npz",
                        help="similarity file to write (with --bag and several states: a "
                        "folder, one STATE.npz each)")
    parser.add_argument("--task", default=None,
                        help="task name stored in the file (default: the prompt file's name)")
    add_model_arguments(parser)
    add_batch_size_argument(parser)
    add_selection_arguments(parser, bag_required=False)
    from clip_state_recognition.usecases.gate_fitting import (DEFAULT_GATE_MAX_PER_CLASS,
                                                              DEFAULT_GATE_PROMPTS,
                                                              GATE_PROMPT_SOURCES)

    parser.add_argument("--gates", action="store_true", help="with --bag and a folder --out: also "
                        "write each state's view-gate set STATE_gate.npz (in-view frames of both "
                        "classes against the patrol's out-of-view frames, same --split)")
    parser.add_argument("--gate-prompts", choices=GATE_PROMPT_SOURCES,
                        default=DEFAULT_GATE_PROMPTS,
                        help="the gates' prompts: the state's own (state, default), its spec's "
                        "subject and wordings (subject), or those against the other states' "
                        f"subjects (contrast); default {DEFAULT_GATE_PROMPTS}")
    parser.add_argument("--gate-max-per-class", type=int, default=DEFAULT_GATE_MAX_PER_CLASS,
                        metavar="N", help="at most N in-view and N out-of-view frames per "
                        f"gate and side (default {DEFAULT_GATE_MAX_PER_CLASS})")
    return parser


def run(args: argparse.Namespace) -> int:
    """Embed the dataset and write the similarity file."""
    from clip_state_recognition.offline.prompts import prompts_from_file

    if args.batch_size < 1:
        raise DatasetError(f"--batch-size must be at least 1, got {args.batch_size}")
    if (args.dataset is None) == (args.bag is None):
        raise DatasetError("give exactly one of DATASET (a labelled folder) or --bag BAG")
    if args.bag is not None:
        return run_bag(args)
    if args.gates:
        raise DatasetError("--gates needs --bag: a view gate is fitted on a patrol's in-view "
                           "and out-of-view frames")
    if len(args.prompts) != 1:
        raise DatasetError("DATASET takes one --prompts file (several only with --bag)")
    dataset = scan_image_folder_dataset(args.dataset)
    name, texts, polarity = prompts_from_file(args.prompts[0])
    out = Path(args.out)
    check_out_file(out)
    embedder = embedder_from_args(args)
    sims = compute_similarities(dataset, task=args.task or name, prompts=texts, polarity=polarity,
                                embedder=embedder, batch_size=args.batch_size)
    save_similarities(sims, out)
    n_eval = 0 if dataset.eval is None else len(dataset.eval)
    print(f"{out}: task '{sims.task}', {sims.n_prompts} prompts, {len(dataset.opt)} "
          f"optimisation and {n_eval} evaluation images, model {sims.model}")
    return 0
