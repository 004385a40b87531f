"""``clip-state embed --bag``: one prompt file and ``--out SIMS.npz`` give one similarity file,
else ``DIR/<state>.npz`` (``--gates``: also ``DIR/<state>_gate.npz``) per prompted state."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clip_state_recognition.cli.bag_selection import describe_selection, load_bag_inputs, select
from clip_state_recognition.cli.model_options import embedder_from_args
from clip_state_recognition.errors import DatasetError, SimilarityFileError
from clip_state_recognition.offline.similarity_file import save_similarities
from clip_state_recognition.usecases.bag_selection import bag_similarities


def prompt_files(paths: list[Path]) -> list[Path]:
    """The prompt files of ``--prompts``: files as given, folders' ``*.yaml`` sorted."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(path.glob("*.yaml"))
            if not found:
                raise DatasetError(f"{path}: no .yaml prompt spec in this folder")
            files.extend(found)
        elif path.is_file():
            files.append(path)
        else:
            raise DatasetError(f"{path}: no such prompt file or folder")
    return files


def check_out_file(out: Path) -> None:
    """Reject an ``--out`` similarity file that is a folder or lies in a missing folder."""
    if out.is_dir():
        raise SimilarityFileError(f"{out}: is a folder; --out names the .npz file to write")
    if not out.parent.is_dir():
        raise SimilarityFileError(f"{out}: folder {out.parent} does not exist; create it first")


def state_prompts(args: argparse.Namespace, labelled: list[str]
                  ) -> tuple[dict[str, tuple[list[str], list[int]]], bool, list[str]]:
    """Per chosen state, its prompts; whether one file is asked for; unprompted states."""
    from clip_state_recognition.offline.prompts import prompts_by_state

    files = prompt_files(list(args.prompts))
    single = len(files) == 1 and not Path(args.prompts[0]).is_dir() \
        and Path(args.out).suffix == ".npz"
    specs = prompts_by_state(files, labelled)
    if single:
        (name, prompts), = specs.items()
        if args.state:
            if len(args.state) > 1:
                raise DatasetError("--out SIMS.npz takes one --state; give --out a folder for "
                                   "several")
            name = args.state[0]
        elif name not in labelled:
            if len(labelled) != 1:
                raise DatasetError(f"{files[0]}: names state '{name}', which the labels do "
                                   f"not have; choose one with --state ({', '.join(labelled)})")
            name = labelled[0]
        return {name: prompts}, True, []
    wanted = args.state or labelled
    chosen = {name: specs[name] for name in wanted if name in specs}
    if not chosen:
        raise DatasetError(f"no prompt spec names a labelled state: the labels have "
                           f"{', '.join(wanted)}, the prompt files {', '.join(specs)}; name "
                           "each prompt file (or its 'name') after its state")
    if args.state and len(chosen) < len(args.state):
        missing = [name for name in args.state if name not in chosen]
        raise DatasetError(f"--state {missing[0]}: no prompt file of that name in --prompts")
    return chosen, False, [name for name in wanted if name not in specs]


def run_bag(args: argparse.Namespace) -> int:
    """Select, embed and write the similarity files of a labelled bag."""
    truth, frames, rule = load_bag_inputs(args)
    prompts, single, unprompted = state_prompts(args, truth.names)
    out = Path(args.out)
    if single:
        check_out_file(out)
    elif out.suffix == ".npz":
        raise SimilarityFileError(f"{out}: several states give one file each; --out names a "
                                  "folder")
    if args.gates and single:
        raise SimilarityFileError(f"{out}: --gates writes two files per state; --out names a "
                                  "folder")
    selections = select(truth, frames, rule, list(prompts), max_per_class=args.max_per_class)
    gate_names: dict[str, str] = {}
    if args.gates:
        from clip_state_recognition.usecases.gate_fitting import (gate_prompt_sets,
                                                                  select_gate_frames)

        states = list(prompts)
        prompts = {**prompts, **gate_prompt_sets(states, spec_files=prompt_files(
            list(args.prompts)), source=args.gate_prompts)}
        for name in states:
            gate = select_gate_frames(frames.bag_times_ns, truth, name, rule=rule,
                                      max_per_class=args.gate_max_per_class)
            gate_names[gate.name] = name
            selections.append(gate)
    embedder = embedder_from_args(args)
    result = bag_similarities(frames, truth, selections, prompts,
                              embedder=embedder, batch_size=args.batch_size)
    if not single:
        out.mkdir(parents=True, exist_ok=True)
    for item in selections:
        target = out if single else out / f"{item.name}.npz"
        save_similarities(result.sets[item.name], target)
        if item.name in gate_names:
            described = (f"view gate of '{gate_names[item.name]}', "
                         f"{item.y_opt.count(1)} in-view + {item.y_opt.count(-1)} out-of-view "
                         f"fit frames ({rule.describe('opt')}), {item.y_eval.count(1)} + "
                         f"{item.y_eval.count(-1)} check frames ({rule.describe('eval')})")
        else:
            described = f"state '{item.name}', {describe_selection(item, rule)}"
        print(f"{target}: {described}, {len(prompts[item.name][0])} prompts, model "
              f"{embedder.model_ref.describe()}")
    for name in unprompted:
        print(f"note: state '{name}' is labelled but no prompt file is named after it; "
              "skipped", file=sys.stderr)
    if result.skipped:
        print(f"note: {len(result.skipped)} chosen frame(s) did not decode and were left out, "
              f"first at {result.skipped[0][0]} ns: {result.skipped[0][1]}", file=sys.stderr)
    return 0
