"""Generalisation benchmark: R_eval of every method over many tasks and seeds.

Writes ``doc/RESULTS_GENERALIZATION.md`` and ``doc/results/generalization.json``, over the
synthetic families and the twelve fixture tasks (D_opt: 10 training-domain renders per state and
family; D_eval: 30 shifted ones). Methods are fitted on D_opt; R_eval is measured on D_eval with
the D_opt threshold. OPT-1/2/3 run the paper's GA via :meth:`FastConfig.replica`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core import method
from clip_state_recognition.core.embedders import image_text_similarities
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.offline.optimizer import generalize
from clip_state_recognition.offline.optimizer.fast import FastConfig
from clip_state_recognition.offline.similarity_file import SimilaritySet
from clip_state_recognition.bench.generalization_stats import (
    BASELINES, CANDIDATES, REFERENCE, Record, choose_default, spreads, summarise)
from clip_state_recognition.bench.generalization_report import markdown

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO_ROOT / "doc" / "RESULTS_GENERALIZATION.md"
DEFAULT_JSON = REPO_ROOT / "doc" / "results" / "generalization.json"
FIXTURE_SEED_BASE = 20_000_000
"""Scene seeds of the fixture families (training, datasets and tests use lower ranges)."""
FIXTURE_EVAL_PER_STATE = 30


def _replica(kind: method.FitnessKind) -> generalize.FitFunction:
    return partial(generalize.fit_fast, kind=kind, config=FastConfig.replica())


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


def synthetic_tasks(seeds: int) -> Iterator[tuple[str, int, SimilaritySet]]:
    """Every synthetic family, seeds ``0 .. seeds - 1``."""
    for name in synthetic.FAMILIES:
        for seed in range(seeds):
            yield name, seed, synthetic.make_task(name, seed)


def _accuracy(a: NDArray[np.float64], labels: NDArray[np.int64], fitted: Any) -> float:
    """Accuracy of ``fitted``'s weights and threshold on ``(a, labels)``."""
    return method.accuracy(method.scores(a, fitted.weights), labels, fitted.threshold)


def fixture_tasks(seeds: int) -> tuple[Iterator[tuple[str, int, SimilaritySet]], str]:
    """The fixture families' ``(family, seed, task)`` (or none), and a note for the report."""
    if seeds <= 0:
        return iter(()), "fixture families not run (--fixture-seeds 0)"
    try:
        from clip_state_recognition.fixture.datasets import EVAL_SPLIT, OPT_SPLIT, TASKS
        from clip_state_recognition.fixture.families import render_scene
        from clip_state_recognition.fixture.patrol_fit import fixture_embedder
        from clip_state_recognition.offline.prompts import prompts_from_file

        embedder = fixture_embedder()
    except Exception as error:  # any failure means "not available", reported
        return iter(()), f"fixture families skipped: {type(error).__name__}: {error}"
    specs = REPO_ROOT / "recognizers" / "prompt_specs"

    def split(task, seed: int, *, evaluation: bool):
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
                    difficulty = float(rng.uniform(*config.difficulty))
                    images.append(render_scene(family, state, seed=scene_seed, size=64,
                                               shift=config.shift, difficulty=difficulty))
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
            records.append(Record(family=family, seed=seed, method=name,
                                  r_opt=_accuracy(task.a_opt, task.y_opt, fitted),
                                  r_eval=_accuracy(a_eval, y_eval, fitted), seconds=seconds))
        if progress is not None and seed == 0:
            progress(family)
    return records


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
                "paper_r_eval": _accuracy(a_eval, y_eval, paper),
                "replica_r_eval": _accuracy(a_eval, y_eval, replica),
                "paper_seconds": paper.seconds})
    return rows


def patrol_check(methods: Sequence[str]) -> tuple[dict[str, dict[str, dict]], str]:
    """Every method fitted on lap 1 of the demo patrol, scored on lap 2: method -> state ->
    ``{"frames", "accuracy", "filtered_accuracy"}`` (empty if unavailable), and a note."""
    try:
        from clip_state_recognition.fixture import patrol_fit

        tasks = patrol_fit.load_lap_tasks(patrol_fit.fixture_embedder())
    except Exception as error:  # any failure means "not available", reported
        return {}, f"patrol check skipped: {type(error).__name__}: {error}"

    def adapt(fit: generalize.FitFunction) -> patrol_fit.FitFunction:
        def fit_lap(a, labels, polarity):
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
    patrol, patrol_note = patrol_check(methods) if args.patrol else ({}, "patrol check not run")
    notes = [f"synthetic families: {seeds} seeds each, 20 D_opt images (80 for mixed-80), "
             "200 D_eval images", note,
             "OPT-1/2/3: the paper's GA (300 x 300, same operators) as its NumPy replica "
             "`FastConfig.replica()`; FAST-2: fast mode (fitter on D_opt than paper mode, "
             "doc/PERFORMANCE.md)", patrol_note]
    seconds = time.perf_counter() - started
    notes.append(f"run time {seconds / 60:.1f} min")
    default = _write_report(args.out, records, methods, notes=notes, checks=checks,
                            seconds=seconds, patrol=patrol)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "methods": methods, "reference": REFERENCE, "default": default, "notes": notes,
        "seconds": seconds, "records": [record.__dict__ for record in records],
        "paper_check": checks, "patrol": patrol}, indent=1) + "\n")
    print(f"generalization: wrote {args.out} and {args.json} ({seconds:.0f} s); default "
          f"{default}", file=sys.stderr)
    return 0


def _write_report(out: Path, records: list[Record], methods: Sequence[str], *,
                  notes: Sequence[str], checks: Sequence[dict], seconds: float,
                  patrol: dict[str, dict[str, dict]]) -> str | None:
    """Write the Markdown report of ``records`` to ``out``; the default method it picks."""
    families, table = summarise(records, methods)
    spread = spreads(records, methods)
    default = choose_default(spread, methods, patrol=patrol)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown(families, table, methods, notes=notes, checks=checks,
                            seconds=seconds, default=default, spread=spread, patrol=patrol))
    return default


def rewrite_report(source: Path, out: Path) -> int:
    """Write the Markdown report again from a JSON file of an earlier run."""
    saved = json.loads(source.read_text())
    default = _write_report(out, [Record(**record) for record in saved["records"]],
                            saved["methods"], notes=saved["notes"], checks=saved["paper_check"],
                            seconds=saved.get("seconds", 0.0), patrol=saved.get("patrol") or {})
    print(f"generalization: wrote {out} from {source}; default {default}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
