"""``clip-state optimize``: fit recognizers on a similarity file with one or more methods, the
default one's as ``DIR/<task>.yaml``, the others' as ``DIR/methods/<task>_<METHOD>.yaml``;
``--gate`` also fits the state's view gate (report in ``DIR/gate/``) and stores it in each."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.model_options import (add_model_arguments, model_given,
                                                      model_spec_from_args)
from clip_state_recognition.errors import SimilarityFileError
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.offline.optimizer.methods import (DEFAULT_METHOD, METHODS,
                                                              parse_method_list)
from clip_state_recognition.offline.optimizer.paper import GAConfig
from clip_state_recognition.offline.optimizer.trust import summary_lines
from clip_state_recognition.offline.report import MethodResult, format_percent
from clip_state_recognition.usecases.fitting import fit_recognizers, save_fitting
from clip_state_recognition.offline.similarity_file import SimilaritySet, load_similarities

PAPER_METHODS = ("OPT-1", "OPT-2", "OPT-3", "ALL", "ONE")
DEFAULT_METHODS = ",".join(PAPER_METHODS if DEFAULT_METHOD in PAPER_METHODS
                           else (DEFAULT_METHOD, *PAPER_METHODS))


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``optimize`` subcommand."""
    methods_help = "; ".join(f"{entry.name}: {entry.description}" for entry in METHODS.values())
    parser = subparsers.add_parser(
        "optimize", help="fit recognizer weights and thresholds on a similarity file",
        description="Fit one recognizer per method on the optimisation set of SIMS.npz "
        "(from 'clip-state embed'), score the evaluation set, and write recognizer files "
        "and a report to DIR.")
    parser.add_argument("sims", type=Path, metavar="SIMS.npz", help="similarity file")
    parser.add_argument("--methods", default=DEFAULT_METHODS, metavar="LIST",
                        help=f"comma-separated methods (default {DEFAULT_METHODS}). "
                        f"{methods_help}")
    parser.add_argument("--seed", type=int, default=0, help="seed of the optimisers "
                        "(default 0; the same seed gives the same weights)")
    parser.add_argument("--generations", type=int, default=None, metavar="G",
                        help="GA generations (default: the paper's 300)")
    parser.add_argument("--population", type=int, default=None, metavar="P",
                        help="GA population (default: the paper's 300)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder for the recognizer files and the report")
    parser.add_argument("--cv-repeats", type=int, default=3, metavar="R",
                        help="repetitions of the 5-fold cross-validation that estimates the "
                        "default method's accuracy on unseen images (default 3; 0: skip)")
    parser.add_argument("--gate", type=Path, default=None, metavar="GATE.npz",
                        help="the state's view-gate similarity file (embed --bag --gates): fit "
                        "it too and store it in the recognizers")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                        help="progress bar on stderr (default: when stderr is a terminal)")
    add_model_arguments(parser, devices=False)
    parser.epilog = ("The model options are needed only when SIMS.npz does not record the "
                     "model it was made with; they name the model in the recognizer files.")
    return parser


def model_ref_for(sims: SimilaritySet, args: argparse.Namespace) -> ModelRef:
    """The model the recognizers record: the one in the file, else the model options."""
    given = model_spec_from_args(args).model_ref() if model_given(args) else None
    if sims.model_ref is None:
        if given is None:
            raise SimilarityFileError(
                f"{args.sims}: records no model; name the model the similarities were "
                "computed with (--model/--pretrained, --checkpoint or --model-config)")
        return given
    if given is not None and not sims.model_ref.matches(given):
        raise SimilarityFileError(
            f"{args.sims}: was computed with {sims.model_ref.describe()}, not "
            f"{given.describe()}; drop the model options or re-run 'clip-state embed'")
    return sims.model_ref


def ga_config_from_args(args: argparse.Namespace) -> GAConfig:
    """The paper's GA settings with ``--generations``/``--population`` applied."""
    given = {"generations": args.generations, "population": args.population}
    return GAConfig(**{name: value for name, value in given.items() if value is not None})


def summary_table(results: Sequence[MethodResult], files: Sequence[str]) -> str:
    """The printed summary: one line per method."""
    header = f"{'method':<10} {'R_opt%':>7} {'R_eval%':>8} {'threshold':>11} {'seconds':>8}  file"
    lines = [header, "-" * len(header)]
    for result, name in zip(results, files):
        lines.append(f"{result.fit.method:<10} {format_percent(result.r_opt_percent):>7} "
                     f"{format_percent(result.r_eval_percent):>8} "
                     f"{result.fit.threshold:>11.5g} {result.fit.seconds:>8.2f}  {name}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Fit every method, then write the recognizers and the report."""
    methods = parse_method_list(args.methods)
    sims = load_similarities(args.sims)
    model = model_ref_for(sims, args)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    outcome = fit_recognizers(sims, methods=methods, model=model, seed=args.seed,
                              ga_config=ga_config_from_args(args), cv_repeats=args.cv_repeats,
                              source=f"clip-state optimize {Path(args.sims).name}",
                              progress=progress)
    gate_outcome = None
    if args.gate is not None:
        from clip_state_recognition.usecases.gate_fitting import (GATE_DIR, attach_gate,
                                                                  fit_gate, gate_summary)

        gate_sims = load_similarities(args.gate)
        if gate_sims.model_ref is not None and not gate_sims.model_ref.matches(model):
            raise SimilarityFileError(f"{args.gate}: was computed with "
                                      f"{gate_sims.model_ref.describe()}, not "
                                      f"{model.describe()}; embed both with one model")
        gate_outcome = fit_gate(gate_sims, methods=methods, model=model, seed=args.seed,
                                ga_config=ga_config_from_args(args), cv_repeats=args.cv_repeats,
                                source=f"clip-state optimize --gate {Path(args.gate).name}")
        outcome = attach_gate(outcome, gate_outcome)
        save_fitting(gate_outcome, gate_sims, model=model, out_dir=Path(args.out) / GATE_DIR)
    files = save_fitting(outcome, sims, model=model, out_dir=args.out)
    print(summary_table(outcome.results, [str(Path(args.out) / name) for name in files]))
    print("\n".join(summary_lines(outcome.trust)))
    print(f"report: {Path(args.out) / 'report.md'} (default method {outcome.default_method})")
    if gate_outcome is not None:
        print(f"{gate_summary(gate_outcome)}; report: {Path(args.out) / GATE_DIR / 'report.md'}")
    return 0
