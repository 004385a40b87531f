"""Generalisation benchmark: R_eval of every method over many tasks and seeds.

Run as ``python -m clip_state_recognition.bench.generalization`` (about five minutes on
one core; ``--paper-check 2`` adds about two); it writes ``doc/RESULTS_GENERALIZATION.md`` and
``doc/results/generalization.json``.

Task families:

- the synthetic families of :mod:`clip_state_recognition.bench.synthetic` (per-image offset,
  visibility nuisance, contradicting prompts, noise, domain shift, outliers, wrong labels,
  all mixed, all mixed with 80 images), ``--seeds`` tasks each;
- the fixture families: the paper's twelve tasks rendered by
  :mod:`clip_state_recognition.fixture` and embedded by the shipped fixture CLIP, with the
  task's own prompt spec; D_opt from the training domain (10 images per state and scene
  family), D_eval from the shifted domain (30 per state and family), fresh scene seeds per
  benchmark seed (``--fixture-seeds``). Skipped, and said so, if the fixture model or
  renderer cannot be loaded.

Every method is fitted on D_opt only; R_eval is measured on D_eval with the D_opt threshold.
OPT-1/2/3 are the paper's GA run by :meth:`FastConfig.replica` (the same algorithm as paper
mode on NumPy arrays, with another random stream); ``--paper-check K`` also runs real paper
mode (DEAP) on K seeds per synthetic family and reports both, to show that the stand-in is
fair.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core import method
from clip_state_recognition.core.embedders import image_text_similarities
from clip_state_recognition.bench import synthetic
from clip_state_recognition.offline.optimizer import generalize
from clip_state_recognition.offline.optimizer.fast import FastConfig
from clip_state_recognition.offline.similarity_file import SimilaritySet

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO_ROOT / "doc" / "RESULTS_GENERALIZATION.md"
DEFAULT_JSON = REPO_ROOT / "doc" / "results" / "generalization.json"
REFERENCE = "OPT-2"
"""The paper's method every other one is compared with."""
BASELINES = ("ALL", "ONE", "OPT-1", "OPT-2", "OPT-3", "LINEAR")
CANDIDATES = ("FAST-2", "FISHER", "FISHER-P", "CV")
REQUIRED_GAIN = 3.0
"""Points of mean R_eval over all families a method must gain on OPT-2 ..."""
ALLOWED_DROP = 5.0
"""... while losing at most this many points on any family."""
FIXTURE_SEED_BASE = 20_000_000
"""Scene seeds of the fixture families (training, datasets and tests use lower ranges)."""
FIXTURE_EVAL_PER_STATE = 30


def _replica(kind: method.FitnessKind) -> generalize.FitFunction:
    def fit(a, labels, polarity, *, seed=0):  # noqa: ANN001, ANN202
        return generalize.fit_fast(a, labels, polarity, seed=seed, kind=kind,
                                   config=FastConfig.replica())

    return fit


METHOD_FITS: dict[str, generalize.FitFunction] = {
    "ALL": generalize.CANDIDATE_FITS["ALL"],
    "ONE": generalize.CANDIDATE_FITS["ONE"],
    "OPT-1": _replica("E1"),
    "OPT-2": _replica("E2"),
    "OPT-3": _replica("E3"),
    "LINEAR": generalize.fit_linear_probe,
    "FAST-2": generalize.CANDIDATE_FITS["FAST-2"],
    "FISHER": generalize.fit_fisher,
    "FISHER-P": generalize.fit_fisher_prior,
    "CV": generalize.fit_cv_select,
}
"""How the benchmark fits each method (OPT-k: the paper's GA, NumPy replica)."""


METHOD_NOTES: dict[str, str] = {
    "ALL": "every prompt weighted by its polarity (paper baseline)",
    "ONE": "the single prompt with the best E2 (paper baseline)",
    "OPT-1": "paper GA, fitness E1",
    "OPT-2": "paper GA, fitness E2 (the reference)",
    "OPT-3": "paper GA, fitness E3",
    "LINEAR": "linear probe: L2 logistic regression (C = 1) on standardised similarities",
    "FAST-2": "fast mode, E2 (fitter than OPT-2 on D_opt: does a better optimum of the "
              "paper's fitness generalise better?)",
    "FISHER": "Ledoit-Wolf shrinkage Fisher discriminant on per-image-centred similarities",
    "FISHER-P": "FISHER with the class-mean difference shrunk (empirical Bayes) towards the "
                "prompts' wording",
    "CV": "5-fold x 2 cross-validation on D_opt picks FISHER-P, FISHER, ALL or LINEAR",
}
"""One line per method for the report."""


@dataclass(frozen=True)
class Record:
    """One method on one task."""

    family: str
    seed: int
    method: str
    r_opt: float
    r_eval: float
    seconds: float


def synthetic_tasks(seeds: int) -> Iterator[tuple[str, int, SimilaritySet]]:
    """Every synthetic family, seeds ``0 .. seeds - 1``."""
    for name in synthetic.FAMILIES:
        for seed in range(seeds):
            yield name, seed, synthetic.make_task(name, seed)


def fixture_tasks(seeds: int) -> tuple[Iterator[tuple[str, int, SimilaritySet]], str]:
    """The fixture families, or no tasks and the reason they are missing.

    Returns:
        An iterator of ``(family, seed, task)`` (family ``fixture/<task>``) and a note for
        the report.
    """
    if seeds <= 0:
        return iter(()), "fixture families not run (--fixture-seeds 0)"
    try:
        import torch

        from clip_state_recognition.core.embedding import ClipEmbedder
        from clip_state_recognition.fixture.datasets import EVAL_SPLIT, OPT_SPLIT, TASKS
        from clip_state_recognition.fixture.families import render_scene
        from clip_state_recognition.core.model_spec import ModelSpec
        from clip_state_recognition.offline.prompts import prompts_from_file

        torch.set_num_threads(1)
        embedder = ClipEmbedder(ModelSpec.fixture(), device="cpu")
    except Exception as error:  # noqa: BLE001 - any failure means "not available", reported
        return iter(()), f"fixture families skipped: {type(error).__name__}: {error}"
    specs = REPO_ROOT / "recognizers" / "prompt_specs"

    def split(task, seed: int, *, evaluation: bool):  # noqa: ANN001, ANN202
        config = EVAL_SPLIT if evaluation else OPT_SPLIT
        per_state = FIXTURE_EVAL_PER_STATE if evaluation else task.per_state
        task_index = [t.name for t in TASKS].index(task.name)
        base = (FIXTURE_SEED_BASE + 1_000_000 * int(evaluation) + 20_000 * task_index
                + 500 * seed)
        rng = np.random.default_rng([base, 11])
        images, labels = [], []
        for state in (True, False):
            for family_index, family in enumerate(task.families):
                for index in range(per_state):
                    scene_seed = base + 100 * family_index + 2 * index + int(state)
                    images.append(render_scene(family, state, seed=scene_seed,
                                               shift=config.shift, size=64,
                                               difficulty=float(rng.uniform(
                                                   *config.difficulty))))
                    labels.append(1 if state else -1)
        return np.asarray(embedder.embed_images(images), np.float64), np.asarray(labels)

    def generate() -> Iterator[tuple[str, int, SimilaritySet]]:
        for task in TASKS:
            _, texts, polarity = prompts_from_file(specs / f"{task.prompt_spec}.yaml")
            text = np.asarray(embedder.embed_texts(list(texts)), np.float64)
            for seed in range(seeds):
                image_opt, y_opt = split(task, seed, evaluation=False)
                image_eval, y_eval = split(task, seed, evaluation=True)
                yield f"fixture/{task.name}", seed, SimilaritySet(
                    task=f"fixture_{task.name}_{seed}", prompts=tuple(texts),
                    polarity=polarity, a_opt=image_text_similarities(image_opt, text),
                    y_opt=y_opt, a_eval=image_text_similarities(image_eval, text),
                    y_eval=y_eval, model="fixture-clip")

    checkpoint = embedder.model_ref.checkpoint_sha256 or "unknown"
    return generate(), (f"fixture families: the fixture CLIP (checkpoint sha256 "
                        f"{checkpoint[:12]}...) on rendered scenes, {seeds} seeds per task")


def _evaluation_set(task: SimilaritySet) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """``(a_eval, y_eval)`` of a benchmark task (every benchmark task has one)."""
    if task.a_eval is None or task.y_eval is None:
        raise ValueError("a benchmark task needs an evaluation set")
    return task.a_eval, task.y_eval


def run_methods(tasks: Iterator[tuple[str, int, SimilaritySet]], methods: Sequence[str],
                *, progress: Callable[[str], None] | None = None) -> list[Record]:
    """Fit every method on every task; R_opt on D_opt, R_eval on D_eval."""
    records = []
    for family, seed, task in tasks:
        a_eval, y_eval = _evaluation_set(task)
        for name in methods:
            started = time.perf_counter()
            fitted = METHOD_FITS[name](task.a_opt, task.y_opt, task.polarity, seed=seed)
            seconds = time.perf_counter() - started
            records.append(Record(
                family=family, seed=seed, method=name,
                r_opt=method.accuracy(method.scores(task.a_opt, fitted.weights), task.y_opt,
                                      fitted.threshold),
                r_eval=method.accuracy(method.scores(a_eval, fitted.weights), y_eval,
                                       fitted.threshold),
                seconds=seconds))
        if progress is not None and seed == 0:
            progress(family)
    return records


def bootstrap_interval(values: np.ndarray, *, resamples: int = 10_000, seed: int = 0
                       ) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean of ``values``."""
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(resamples, values.size)).mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


@dataclass(frozen=True)
class Cell:
    """Mean and spread across seeds of one method on one family (percent)."""

    r_opt: float
    r_eval: float
    r_eval_std: float
    gain: float
    gain_low: float
    gain_high: float
    seeds: int
    seconds: float


def summarise(records: Sequence[Record], methods: Sequence[str]
              ) -> tuple[list[str], dict[tuple[str, str], Cell]]:
    """Per family and method: means, seed spread, paired gain on OPT-2 with its interval."""
    families = list(dict.fromkeys(record.family for record in records))
    table: dict[tuple[str, str], Cell] = {}
    for family in families:
        by_method = {name: sorted((r for r in records if r.family == family
                                   and r.method == name), key=lambda r: r.seed)
                     for name in methods}
        reference = np.array([100 * r.r_eval for r in by_method[REFERENCE]])
        for name in methods:
            rows = by_method[name]
            r_eval = np.array([100 * r.r_eval for r in rows])
            gain = r_eval - reference
            low, high = bootstrap_interval(gain)
            table[family, name] = Cell(
                r_opt=float(np.mean([100 * r.r_opt for r in rows])),
                r_eval=float(r_eval.mean()), r_eval_std=float(r_eval.std(ddof=1))
                if r_eval.size > 1 else 0.0, gain=float(gain.mean()), gain_low=low,
                gain_high=high, seeds=len(rows),
                seconds=float(np.mean([r.seconds for r in rows])))
    return families, table


def verdict(families: Sequence[str], table: dict[tuple[str, str], Cell], name: str
            ) -> tuple[float, float, str, bool]:
    """Mean gain over families, the worst family gain, that family, and the criterion."""
    gains = np.array([table[family, name].gain for family in families])
    worst = int(np.argmin(gains))
    passed = bool(gains.mean() >= REQUIRED_GAIN and gains.min() >= -ALLOWED_DROP)
    return float(gains.mean()), float(gains[worst]), families[worst], passed


def paper_check(families: Sequence[str], seeds: int) -> list[dict]:
    """Real paper mode (DEAP) against its NumPy replica for OPT-2 on a few seeds."""
    from clip_state_recognition.offline.optimizer.paper import GAConfig, optimize_paper

    rows = []
    for family in families:
        for seed in range(seeds):
            task = synthetic.make_task(family, seed)
            a_eval, y_eval = _evaluation_set(task)
            paper = optimize_paper(task.a_opt, task.y_opt, config=GAConfig(fitness="E2"),
                                   seed=seed)
            replica = METHOD_FITS["OPT-2"](task.a_opt, task.y_opt, task.polarity, seed=seed)
            rows.append({
                "family": family, "seed": seed,
                "paper_fitness": method.fitness(task.a_opt, task.y_opt, paper.weights, "E2"),
                "replica_fitness": method.fitness(task.a_opt, task.y_opt, replica.weights,
                                                  "E2"),
                "paper_r_eval": method.accuracy(method.scores(a_eval, paper.weights),
                                                y_eval, paper.threshold),
                "replica_r_eval": method.accuracy(method.scores(a_eval, replica.weights),
                                                  y_eval, replica.threshold),
                "paper_seconds": paper.seconds})
    return rows


def worst_case_lines(spread: dict[str, Spread], methods: Sequence[str], default: str | None,
                     patrol: dict[str, dict[str, dict]] | None) -> list[str]:
    """The section on the worst case and the rule that picks the default."""
    best_worst = max(spread[name].worst for name in methods)
    states = list(next(iter(patrol.values()))) if patrol else []
    lines = ["## Worst case: mean, worst family and 10th percentile of R_eval (%)", "",
             "Mean: over families (each the mean over its seeds); worst family: the lowest of "
             "those family means; p10 and lowest: over every task and seed. Patrol: fitted "
             "on lap 1 of the demo patrol, the lowest per-state accuracy on lap 2 per frame "
             "(and with the node's stability filter, consecutive_frames 3; it delays every "
             "change, and every arrival at a scene whose state differs from the verdict "
             "while the camera looked elsewhere, by 2 frames of 24).", "",
             "| method | mean | worst family | p10 | lowest | patrol lap 2, worst state | "
             "eligible |", "|---|---|---|---|---|---|---|"]
    for name in sorted(methods, key=lambda m: -spread[m].mean):
        item = spread[name]
        eligible = item.worst >= best_worst - WORST_CASE_MARGIN
        patrol_cell = "-"
        if patrol and name in patrol:
            weakest = min(states, key=lambda state: patrol[name][state]["accuracy"])
            lowest = patrol[name][weakest]["accuracy"]
            filtered = min(score["filtered_accuracy"] for score in patrol[name].values())
            patrol_cell = (f"{100 * lowest:.0f}" + (f" ({weakest})" if lowest < 1.0 else "")
                           + f" / {100 * filtered:.0f}")
        marker = f"**{name}** (default)" if name == default else name
        lines.append(f"| {marker} | {item.mean:.1f} | {item.worst:.1f} ({item.worst_family}) | "
                     f"{item.p10:.1f} | {item.lowest:.1f} | {patrol_cell} | "
                     f"{'yes' if eligible else 'no'} |")
    lines += ["", f"Rule (`choose_default`): eligible are the methods whose worst family is "
              f"within {WORST_CASE_MARGIN:g} points of the best worst family "
              f"({best_worst:.1f} %); of those, the best mean wins unless, fitted on lap 1 of "
              "the demo patrol, it misses 90 % on a state of lap 2 per frame (then the next "
              f"best mean). The rule picks **{default or 'none'}**."]
    if default and "FISHER" in spread:
        chosen, fisher = spread[default], spread["FISHER"]
        met = chosen.mean >= fisher.mean - 1e-9 and chosen.worst >= fisher.worst - 1e-9
        lines.append(f"Goal (issue 12: mean and worst family at least FISHER's): {default} "
                     f"{chosen.mean:.1f} / {chosen.worst:.1f} vs FISHER {fisher.mean:.1f} / "
                     f"{fisher.worst:.1f}: {'met' if met else 'not met'}.")
    if patrol:
        lines += ["", "Patrol, per state (lap 2 per frame / with consecutive_frames 3, %):", "",
                  "| method | " + " | ".join(states) + " |", "|---|" + "---|" * len(states)]
        for name in methods:
            if name in patrol:
                lines.append(f"| {name} | " + " | ".join(
                    f"{100 * patrol[name][state]['accuracy']:.0f} / "
                    f"{100 * patrol[name][state]['filtered_accuracy']:.0f}"
                    for state in states) + " |")
    return lines + [""]


def markdown(families: Sequence[str], table: dict[tuple[str, str], Cell],
             methods: Sequence[str], *, notes: Sequence[str], checks: Sequence[dict],
             seconds: float, default: str | None, spread: dict[str, Spread] | None = None,
             patrol: dict[str, dict[str, dict]] | None = None) -> str:
    """The report (``doc/RESULTS_GENERALIZATION.md``)."""
    lines = [
        "# Generalisation: R_eval beyond the paper's optimiser",
        "",
        f"Generated {datetime.date.today().isoformat()} by "
        "`python -m clip_state_recognition.bench.generalization` "
        f"({seconds / 60:.1f} min on one core). Every method is fitted on D_opt only; R_eval "
        "is the accuracy on D_eval with the D_opt threshold. Families and methods: see the "
        "module docstrings of `bench/generalization.py`, `synthetic.py` and "
        "`optimizer/generalize.py`.",
        "",
        *[f"- {note}" for note in notes],
        "",
        *summary(families, table, default),
        *(worst_case_lines(spread, methods, default, patrol) if spread else []),
        "Synthetic families (`clip_state_recognition/synthetic.py`; magnitudes in cosine "
        "units, every family also has a per-prompt constant, 15 % contradicting prompts, "
        "four latent nuisance factors and heavy-tailed prompt strengths):",
        "",
        *[f"- `{spec.name}`: {spec.description}" for spec in synthetic.FAMILIES.values()],
        "",
        "Methods (`optimizer/generalize.py`, registered in `optimizer/methods.py`):",
        "",
        *[f"- `{name}`: {METHOD_NOTES[name]}" for name in methods if name in METHOD_NOTES],
        "",
        "## Mean R_eval (%) per family, ± standard deviation across seeds",
        "",
        "| family | seeds | " + " | ".join(methods) + " |",
        "|---|---|" + "---|" * len(methods),
    ]
    for family in families:
        cells = [f"{table[family, name].r_eval:.1f} ± {table[family, name].r_eval_std:.1f}"
                 for name in methods]
        lines.append(f"| {family} | {table[family, methods[0]].seeds} | "
                     + " | ".join(cells) + " |")
    means = [np.mean([table[family, name].r_eval for family in families]) for name in methods]
    r_opts = [np.mean([table[family, name].r_opt for family in families]) for name in methods]
    lines += ["| **mean over families** | | " + " | ".join(f"**{m:.1f}**" for m in means)
              + " |",
              "| mean R_opt | | " + " | ".join(f"{m:.1f}" for m in r_opts) + " |",
              "",
              "## Gain on paper OPT-2 (R_eval points), paired by seed, 95 % bootstrap interval",
              "",
              "| family | " + " | ".join(name for name in methods if name != REFERENCE) + " |",
              "|---|" + "---|" * (len(methods) - 1)]
    for family in families:
        cells = [f"{table[family, name].gain:+.1f} [{table[family, name].gain_low:+.1f}, "
                 f"{table[family, name].gain_high:+.1f}]"
                 for name in methods if name != REFERENCE]
        lines.append(f"| {family} | " + " | ".join(cells) + " |")
    lines += ["", f"## Criterion: mean gain >= {REQUIRED_GAIN:g} points, no family below "
              f"-{ALLOWED_DROP:g}", "", "| method | mean gain | worst family | passes |",
              "|---|---|---|---|"]
    for name in methods:
        if name == REFERENCE:
            continue
        gain, worst, where, passed = verdict(families, table, name)
        lines.append(f"| {name} | {gain:+.1f} | {worst:+.1f} ({where}) | "
                     f"{'yes' if passed else 'no'} |")
    if checks:
        paper = np.array([row["paper_r_eval"] for row in checks]) * 100
        replica = np.array([row["replica_r_eval"] for row in checks]) * 100
        fitter = sum(row["replica_fitness"] >= row["paper_fitness"] - 1e-9 for row in checks)
        lines += ["", "## Stand-in check: paper mode (DEAP) vs its NumPy replica, OPT-2", "",
                  f"{len(checks)} tasks (synthetic families, first seeds): mean R_eval paper "
                  f"{paper.mean():.1f} %, replica {replica.mean():.1f} % (mean difference "
                  f"{(replica - paper).mean():+.1f}, standard deviation "
                  f"{(replica - paper).std():.1f}); replica fitness >= paper fitness in "
                  f"{fitter} of {len(checks)}. Paper mode took "
                  f"{np.mean([row['paper_seconds'] for row in checks]):.1f} s per fit."]
    return "\n".join(lines) + "\n"


def summary(families: Sequence[str], table: dict[tuple[str, str], Cell], default: str | None
            ) -> list[str]:
    """The headline paragraph: the default method against OPT-2, overall and per group."""
    if default is None:
        return ["No method is eligible; the default stays the paper's OPT-2.", ""]
    gains = np.array([table[family, default].gain for family in families])
    low, high = bootstrap_interval(gains)
    _, worst, where, _ = verdict(families, table, default)
    groups = []
    for label, members in (("synthetic", [f for f in families if "/" not in f]),
                           ("fixture", [f for f in families if f.startswith("fixture/")])):
        if members:
            reference = np.mean([table[f, REFERENCE].r_eval for f in members])
            chosen = np.mean([table[f, default].r_eval for f in members])
            groups.append(f"{label} families {reference:.1f} -> {chosen:.1f} %")
    overall_reference = np.mean([table[f, REFERENCE].r_eval for f in families])
    overall = np.mean([table[f, default].r_eval for f in families])
    return ["## Summary", "",
            f"**{default}** raises mean R_eval over the {len(families)} families from "
            f"{overall_reference:.1f} % (paper OPT-2) to {overall:.1f} % "
            f"({gains.mean():+.1f} points, 95 % bootstrap interval over families "
            f"[{low:+.1f}, {high:+.1f}]; {'; '.join(groups)}). Its worst family is "
            f"{where} ({worst:+.1f} points, 95 % interval over seeds "
            f"[{table[where, default].gain_low:+.1f}, {table[where, default].gain_high:+.1f}]);"
            f" it gains on {int(np.sum(gains > 0))} of {len(families)} families. Mean fit time "
            f"{1000 * np.mean([table[f, default].seconds for f in families]):.2f} ms "
            f"(OPT-2 replica {np.mean([table[f, REFERENCE].seconds for f in families]):.2f} s, "
            "paper mode several seconds).", ""]


WORST_CASE_MARGIN = 5.0
"""Points of R_eval a method's worst family may lie below the best worst family of all
methods and the method still be the default."""


@dataclass(frozen=True)
class Spread:
    """How one method's R_eval (percent) spreads over the benchmark.

    Attributes:
        mean: Mean over families of the family's mean over seeds.
        worst: The lowest family mean (the worst task).
        worst_family: That family.
        p10: 10th percentile of R_eval over every task and seed.
        lowest: The lowest R_eval of a single task and seed.
    """

    mean: float
    worst: float
    worst_family: str
    p10: float
    lowest: float


def spreads(records: Sequence[Record], methods: Sequence[str]) -> dict[str, Spread]:
    """The :class:`Spread` of every method over the families and seeds of ``records``."""
    families = list(dict.fromkeys(record.family for record in records))
    result = {}
    for name in methods:
        mine = [record for record in records if record.method == name]
        by_family = {family: float(np.mean([100 * r.r_eval for r in mine
                                            if r.family == family])) for family in families}
        worst_family = min(by_family, key=by_family.__getitem__)
        every = np.array([100 * record.r_eval for record in mine])
        result[name] = Spread(mean=float(np.mean(list(by_family.values()))),
                              worst=by_family[worst_family], worst_family=worst_family,
                              p10=float(np.percentile(every, 10)), lowest=float(every.min()))
    return result


def patrol_passes(patrol: dict[str, dict[str, dict]] | None, name: str) -> bool | None:
    """Whether ``name`` fitted on lap 1 of the demo patrol reaches
    :data:`~clip_state_recognition.fixture.patrol_fit.GOAL` on every state of lap 2 (per
    frame); ``None`` when the patrol check did not run for it."""
    if not patrol or name not in patrol:
        return None
    from clip_state_recognition.fixture.patrol_fit import GOAL

    return all(score["accuracy"] >= GOAL for score in patrol[name].values())


def choose_default(spread: dict[str, Spread], candidates: Sequence[str], *,
                   patrol: dict[str, dict[str, dict]] | None = None) -> str | None:
    """The method ``clip-state optimize`` should use by default, or ``None``.

    The rule: a method is eligible when its worst family is within
    :data:`WORST_CASE_MARGIN` points of the best worst family among ``candidates``; of the
    eligible ones, the best mean over families wins, unless it fails the patrol check
    (:func:`patrol_passes` is false), in which case the next best mean is tried.
    """
    if not candidates:
        return None
    best_worst = max(spread[name].worst for name in candidates)
    eligible = sorted((name for name in candidates
                       if spread[name].worst >= best_worst - WORST_CASE_MARGIN),
                      key=lambda name: -spread[name].mean)
    for name in eligible:
        if patrol_passes(patrol, name) is not False:
            return name
    return None


def patrol_check(methods: Sequence[str]) -> tuple[dict[str, dict[str, dict]], str]:
    """Every method fitted on lap 1 of the demo patrol, scored on lap 2 (per state).

    Returns:
        Method -> state -> ``{"frames", "accuracy", "filtered_accuracy"}`` (empty when
        the fixture model or the bag cannot be loaded) and a note for the report.
    """
    try:
        import torch

        from clip_state_recognition.core.embedding import ClipEmbedder
        from clip_state_recognition.core.model_spec import ModelSpec
        from clip_state_recognition.fixture import patrol_fit

        torch.set_num_threads(1)
        tasks = patrol_fit.load_lap_tasks(ClipEmbedder(ModelSpec.fixture(), device="cpu"))
    except Exception as error:  # noqa: BLE001 - any failure means "not available", reported
        return {}, f"patrol check skipped: {type(error).__name__}: {error}"

    def adapt(fit: generalize.FitFunction) -> patrol_fit.FitFunction:
        def fit_lap(a, labels, polarity):  # noqa: ANN001, ANN202
            fitted = fit(a, labels, polarity, seed=0)
            return fitted.weights, fitted.threshold

        return fit_lap

    scores = patrol_fit.lap_scores(tasks, {name: adapt(METHOD_FITS[name]) for name in methods},
                                   consecutive_frames=patrol_fit.CONSECUTIVE_FRAMES)
    sizes = [task.y_fit.size for task in tasks]
    return ({name: {state: dict(score.__dict__) for state, score in by_state.items()}
             for name, by_state in scores.items()},
            f"patrol check: the demo patrol (data/demo_patrol/), each state fitted on "
            f"{min(sizes)}-{max(sizes)} lap-1 frames (at most {patrol_fit.MAX_PER_CLASS} per "
            f"class, spread over the lap), scored on its lap-2 in-view frames, seed 0")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and write the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=14, help="seeds per synthetic family")
    parser.add_argument("--fixture-seeds", type=int, default=5,
                        help="seeds per fixture task (0: skip)")
    parser.add_argument("--methods", default=",".join(BASELINES + CANDIDATES))
    parser.add_argument("--paper-check", type=int, default=0, metavar="K",
                        help="also run DEAP paper mode on K seeds per synthetic family")
    parser.add_argument("--quick", action="store_true", help="3 seeds, 1 fixture seed")
    parser.add_argument("--no-patrol", dest="patrol", action="store_false",
                        help="skip the demo patrol check (lap-1 fit, lap-2 score)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--from-json", type=Path, default=None, metavar="JSON",
                        help="re-write the report from a saved JSON file without re-running")
    args = parser.parse_args(argv)
    if args.from_json is not None:
        return rewrite_report(args.from_json, args.out)
    seeds, fixture_seeds = (3, 1) if args.quick else (args.seeds, args.fixture_seeds)
    methods = [name.strip() for name in args.methods.split(",") if name.strip()]
    unknown = [name for name in methods if name not in METHOD_FITS]
    if unknown or REFERENCE not in methods:
        parser.error(f"methods must include {REFERENCE} and come from {', '.join(METHOD_FITS)}")
    started = time.perf_counter()

    def say(family: str) -> None:
        print(f"generalization: {family} ({time.perf_counter() - started:.0f} s)",
              file=sys.stderr, flush=True)

    records = run_methods(synthetic_tasks(seeds), methods, progress=say)
    fixture, note = fixture_tasks(fixture_seeds)
    records += run_methods(fixture, methods, progress=say)
    checks = paper_check(list(synthetic.FAMILIES), args.paper_check) if args.paper_check else []
    families, table = summarise(records, methods)
    spread = spreads(records, methods)
    patrol, patrol_note = patrol_check(methods) if args.patrol else ({}, "patrol check not run")
    default = choose_default(spread, methods, patrol=patrol)
    notes = [f"synthetic families: {seeds} seeds each, 20 D_opt images (80 for mixed-80), "
             "200 D_eval images", note,
             "OPT-1/2/3: the paper's GA (300 x 300, same operators) as its NumPy replica "
             "`FastConfig.replica()`; FAST-2: fast mode (fitter on D_opt than paper mode, "
             "doc/PERFORMANCE.md)", patrol_note]
    seconds = time.perf_counter() - started
    notes.append(f"run time {seconds / 60:.1f} min")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(markdown(families, table, methods, notes=notes, checks=checks,
                                 seconds=seconds, default=default, spread=spread,
                                 patrol=patrol))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "methods": methods, "reference": REFERENCE, "default": default, "notes": notes,
        "seconds": seconds, "records": [record.__dict__ for record in records],
        "paper_check": checks, "patrol": patrol}, indent=1) + "\n")
    print(f"generalization: wrote {args.out} and {args.json} ({seconds:.0f} s); default "
          f"{default}", file=sys.stderr)
    return 0


def rewrite_report(source: Path, out: Path) -> int:
    """Write the Markdown report again from a JSON file of an earlier run."""
    saved = json.loads(source.read_text())
    records = [Record(**record) for record in saved["records"]]
    methods = saved["methods"]
    families, table = summarise(records, methods)
    spread = spreads(records, methods)
    patrol = saved.get("patrol") or {}
    default = choose_default(spread, methods, patrol=patrol)
    out.write_text(markdown(families, table, methods, notes=saved["notes"],
                            checks=saved["paper_check"], seconds=saved.get("seconds", 0.0),
                            default=default, spread=spread, patrol=patrol))
    print(f"generalization: wrote {out} from {source}; default {default}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
