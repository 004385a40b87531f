"""Fit a state's view gate, like a recognizer, from its bag: in view against not.

``--gate-prompts``: ``state`` (the state's own prompts, all +1), ``subject`` (prompts naming the
spec's ``subject``) or ``contrast`` (``subject`` +1, the other states' subject prompts -1).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_file import Gate, Recognizer
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.offline.optimizer.paper import GAConfig
from clip_state_recognition.offline.similarity_file import SimilaritySet
from clip_state_recognition.offline.prompts import (load_prompt_spec, prompts_from_file,
                                                    shipped_recognizer_name, subject_prompts)
from clip_state_recognition.usecases.bag_selection import (SplitRule, StateSelection, split_of,
                                                           spread_sides)
from clip_state_recognition.usecases.fitting import (DEFAULT_CV_REPEATS, FittingOutcome,
                                                     fit_recognizers)

GATE_PROMPT_SOURCES = ("state", "subject", "contrast")
DEFAULT_GATE_PROMPTS = "state"
DEFAULT_GATE_MAX_PER_CLASS = 20
GATE_SUFFIX = "_gate"
GATE_DIR = "gate"
"""Sub-folder of a state's fit folder with its gate's report (and the gate as a recognizer)."""


def gate_task(name: str) -> str:
    """The task name of state ``name``'s gate (its similarity file and report)."""
    return f"{name}{GATE_SUFFIX}"


def _gate_side(bag_time_ns: int, *, rule: SplitRule, truth: GroundTruth, name: str) -> str | None:
    """A frame's side; under ``--split blocks`` out of view, the interval's before it."""
    if rule.kind != "blocks" or rule.value is not None:
        return split_of(bag_time_ns, rule=rule, truth=truth, name=name)
    seconds = truth.seconds(bag_time_ns)
    starts = [interval.start for interval in truth.states[name].in_view or ()]
    index = max(0, sum(1 for start in starts if start <= seconds) - 1)
    return "opt" if index % 2 == 0 else "eval"


def select_gate_frames(bag_times_ns: Sequence[int], truth: GroundTruth, name: str, *,
                       rule: SplitRule, max_per_class: int = DEFAULT_GATE_MAX_PER_CLASS
                       ) -> StateSelection:
    """State ``name``'s gate frames: in view (+1) against not (-1), outside every lap left out."""
    state = truth.states.get(name)
    if state is None:
        raise DatasetError(f"{truth.source or 'the labels'}: no state '{name}'")
    if state.in_view is None:
        raise DatasetError(f"{truth.source or 'the labels'}: state '{name}' has no in_view "
                           "intervals (it is always in view): there is no view gate to fit; "
                           "label where it is in view with 'clip-state label'")
    times = np.asarray(bag_times_ns, dtype=np.int64)
    in_patrol = np.array([not truth.laps or truth.lap_at(int(t)) is not None for t in times],
                         dtype=bool)
    labels = np.array([1 if truth.label(name, int(t)) is not None else -1 for t in times],
                      dtype=np.int64)
    sides = np.array([_gate_side(int(t), rule=rule, truth=truth, name=name) or "" for t in times])
    selection = spread_sides(gate_task(name), labels, np.where(in_patrol, sides, ""),
                             max_per_class, in_view=int(np.count_nonzero(labels > 0)))
    for value, word in ((1, "in view"), (-1, "out of view")):
        if value not in selection.y_opt:
            raise DatasetError(
                f"{truth.source or 'the labels'}: state '{name}' is {word} on no frame of "
                f"{rule.describe('opt')} (--split {rule.text}); its view gate needs both")
    return selection


def _spec_files(spec_files: Sequence[Path], names: Sequence[str]) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for file in spec_files:
        spec_name, _, _ = prompts_from_file(file)
        state = next((candidate for candidate in (spec_name, shipped_recognizer_name(spec_name))
                      if candidate in names), file.stem)
        found[state] = file
    return found


def _subject_texts(file: Path) -> list[str]:
    spec = load_prompt_spec(file).spec
    if spec is None:
        raise DatasetError(f"{file}: a listed prompt set has no 'subject'; the subject and "
                           "contrast gate prompts need a generated spec (use --gate-prompts "
                           "state)")
    return subject_prompts(spec)


def gate_prompts(name: str, *, spec_files: Sequence[Path], names: Sequence[str],
                 source: str = DEFAULT_GATE_PROMPTS) -> tuple[list[str], list[int]]:
    """The prompts and polarities of state ``name``'s gate from ``source``, among ``names``."""
    if source not in GATE_PROMPT_SOURCES:
        raise DatasetError(f"--gate-prompts {source}: use one of "
                           f"{', '.join(GATE_PROMPT_SOURCES)}")
    files = _spec_files(spec_files, [*names, name])
    if name not in files:
        raise DatasetError(f"no prompt spec for the labelled state '{name}' among "
                           f"{', '.join(str(file) for file in spec_files)}")
    if source == "state":
        _, texts, _ = prompts_from_file(files[name])
        return list(texts), [1] * len(texts)
    own = _subject_texts(files[name])
    if source == "subject":
        return own, [1] * len(own)
    others = list(dict.fromkeys(text for other in names if other != name and other in files
                                for text in _subject_texts(files[other]) if text not in own))
    return own + others, [1] * len(own) + [-1] * len(others)


def gate_of(outcome: FittingOutcome) -> Gate:
    """The gate of a gate fit: the default method's prompts, weights, threshold, provenance."""
    recognizer = outcome.default.recognizer
    return Gate(prompts=recognizer.prompts, threshold=recognizer.threshold,
                provenance=recognizer.provenance)


def with_gate(recognizer: Recognizer, gate: Gate | None) -> Recognizer:
    """``recognizer`` with ``gate`` (schema version 2; ``None`` removes a gate)."""
    return dataclasses.replace(recognizer, gate=gate, version=max(2, recognizer.version))


def gate_summary(outcome: FittingOutcome) -> str:
    """One line: the gate's method and accuracy on its fit and check frames."""
    result = outcome.default.result
    check = result.eval
    checked = "" if check is None else f", {100 * check.accuracy:.0f} % of the check frames"
    return (f"gate {result.fit.method} on {len(outcome.default.recognizer.prompts)} prompts: "
            f"in view vs not right on {100 * result.opt.accuracy:.0f} % of its fit frames"
            f"{checked}")


def gate_prompt_sets(names: Sequence[str], *, spec_files: Sequence[Path],
                     source: str = DEFAULT_GATE_PROMPTS
                     ) -> Mapping[str, tuple[list[str], list[int]]]:
    """:func:`gate_prompts` of every state, keyed by its gate task (``<state>_gate``)."""
    return {gate_task(name): gate_prompts(name, spec_files=spec_files, names=names,
                                          source=source) for name in names}


def fit_gate(sims: SimilaritySet, *, methods: Sequence[str], model: ModelRef, seed: int = 0,
             ga_config: GAConfig | None = None, cv_repeats: int = DEFAULT_CV_REPEATS,
             source: str = "a similarity set") -> FittingOutcome:
    """Fit a gate on its similarity set (``<state>_gate``) with the state's methods."""
    state = sims.task.removesuffix(GATE_SUFFIX)
    return fit_recognizers(sims, methods=list(methods), model=model, seed=seed,
                           ga_config=ga_config, cv_repeats=cv_repeats,
                           source=f"{source}, in view vs not",
                           default_description=f"whether {state}'s object is in view")


def attach_gate(outcome: FittingOutcome, gate: FittingOutcome) -> FittingOutcome:
    """``outcome`` with the default gate of ``gate`` stored in every method's recognizer."""
    view_gate = gate_of(gate)
    return dataclasses.replace(outcome, fitted=tuple(
        dataclasses.replace(item, recognizer=with_gate(item.recognizer, view_gate))
        for item in outcome.fitted))
