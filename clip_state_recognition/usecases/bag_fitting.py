"""From a labelled bag straight to recognizer folders: ``embed --bag`` then ``optimize``."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.core.embedders import ClipLikeEmbedder
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.offline.optimizer.methods import DEFAULT_METHOD
from clip_state_recognition.offline.prompts import prompts_by_state
from clip_state_recognition.offline.report import MethodResult
from clip_state_recognition.usecases.bag_selection import (DEFAULT_MAX_PER_CLASS, SplitRule,
                                                           StateSelection, bag_similarities,
                                                           list_bag_frames, select_state_frames)
from clip_state_recognition.usecases.fitting import FittingOutcome, fit_recognizers, save_fitting
from clip_state_recognition.usecases.gate_fitting import (DEFAULT_GATE_MAX_PER_CLASS,
                                                          DEFAULT_GATE_PROMPTS, GATE_DIR,
                                                          attach_gate, fit_gate, gate_prompt_sets,
                                                          gate_task, select_gate_frames)


@dataclass(frozen=True)
class FittedState:
    """One state fitted from a bag: frames, default result, files, and the gate's fit."""

    name: str
    selection: StateSelection
    result: MethodResult
    recognizer_file: Path
    folder: Path
    gate: FittingOutcome | None = None
    gate_selection: StateSelection | None = None


def fit_bag_recognizers(bag: str | Path, truth: GroundTruth, *, prompt_specs: Path, out: Path,
                        embedder: ClipLikeEmbedder, rule: SplitRule, topic: str | None = None,
                        max_per_class: int = DEFAULT_MAX_PER_CLASS,
                        names: Sequence[str] | None = None, cv_repeats: int = 3,
                        methods: Sequence[str] = (DEFAULT_METHOD,), gates: bool = False,
                        gate_prompts: str = DEFAULT_GATE_PROMPTS,
                        gate_max_per_class: int = DEFAULT_GATE_MAX_PER_CLASS) -> list[FittedState]:
    """Fit a recognizer (with ``gates``, its view gate too) per labelled state or per one of
    ``names`` into ``out/<state>/``; ``prompt_specs`` is a folder of one spec per state, named
    after it or its shipped recognizer (``room_door_open`` serves ``door_open``)."""
    frames = list_bag_frames(bag, topic=topic)
    wanted = list(truth.names if names is None else names)
    spec_files = sorted(Path(prompt_specs).glob("*.yaml"))
    specs = prompts_by_state(spec_files, wanted)
    missing = [name for name in wanted if name not in specs]
    if missing:
        raise DatasetError(f"{prompt_specs}: no prompt spec for the labelled state "
                           f"'{missing[0]}'; write one named after it ('clip-state prompts' "
                           "shows what it generates)")
    prompts = {name: specs[name] for name in wanted}
    selections = [select_state_frames(frames.bag_times_ns, truth, name, rule=rule,
                                      max_per_class=max_per_class, bag=bag) for name in wanted]
    gate_selections = {name: select_gate_frames(frames.bag_times_ns, truth, name, rule=rule,
                                                max_per_class=gate_max_per_class)
                       for name in wanted} if gates else {}
    if gates:
        prompts.update(gate_prompt_sets(wanted, spec_files=spec_files, source=gate_prompts))
    sets = bag_similarities(frames, truth, [*selections, *gate_selections.values()], prompts,
                            embedder=embedder).sets
    source = f"{Path(bag).name}, --split {rule.text}"
    fitted = []
    for selection in selections:
        sims = sets[selection.name]
        outcome = fit_recognizers(sims, methods=list(methods), model=embedder.model_ref,
                                  cv_repeats=cv_repeats, source=source)
        folder = Path(out) / selection.name
        gate_outcome = None
        if selection.name in gate_selections:
            gate_outcome = fit_gate(sets[gate_task(selection.name)], methods=methods,
                                    model=embedder.model_ref, cv_repeats=cv_repeats,
                                    source=f"{source}, {gate_prompts} prompts")
            outcome = attach_gate(outcome, gate_outcome)
        files = save_fitting(outcome, sims, model=embedder.model_ref, out_dir=folder)
        if gate_outcome is not None:
            save_fitting(gate_outcome, sets[gate_task(selection.name)],
                         model=embedder.model_ref, out_dir=folder / GATE_DIR)
        default = next(index for index, item in enumerate(outcome.fitted) if item.is_default)
        fitted.append(FittedState(selection.name, selection, outcome.default.result,
                                  folder / files[default], folder, gate_outcome,
                                  gate_selections.get(selection.name)))
    return fitted

