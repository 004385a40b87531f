"""Benchmark section ``optimizers``: fast mode against paper mode on synthetic tasks."""

from __future__ import annotations

import time

import numpy as np

from clip_state_recognition.core import method
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.offline.optimizer.fast import FastConfig, auto_islands, optimize_fast
from clip_state_recognition.offline.optimizer.paper import GAConfig, optimize_paper

IMAGE_COUNTS = (20, 80)
PROMPT_COUNTS = (8, 16, 32, 64)
KINDS: tuple[method.FitnessKind, ...] = ("E1", "E2", "E3")
TASK_FAMILY = "mixed"
TASK_SEED = 1
RUN_SEED = 0


def compare(images: int, prompts: int, kind: method.FitnessKind) -> tuple[str, float, bool]:
    """Both optimisers on one problem: the row, paper / fast time, whether fast is as fit."""
    task = synthetic.make_task(TASK_FAMILY, TASK_SEED, n_prompts=prompts, n_opt=images)
    paper = optimize_paper(task.a_opt, task.y_opt, config=GAConfig(fitness=kind),
                           seed=RUN_SEED)
    fast = optimize_fast(task.a_opt, task.y_opt, kind=kind, config=FastConfig(),
                         seed=RUN_SEED)
    paper_fitness = method.fitness(task.a_opt, task.y_opt, paper.weights, kind)
    ratio = paper.seconds / fast.seconds
    row = (f"| {images} | {prompts} | {kind} | {paper_fitness:.4f} | {fast.fitness:.4f} | "
           f"{fast.fitness - paper_fitness:+.4f} | {paper.seconds:.2f} | {fast.seconds:.3f} | "
           f"{ratio:.0f}x | {fast.evaluations:,} ({auto_islands(images, prompts)} island(s)) |")
    return row, ratio, fast.fitness >= paper_fitness - 1e-9


def run(*, quick: bool) -> str:
    """Measure every case and return the Markdown section."""
    cases: list[tuple[int, int, method.FitnessKind]] = (
        [(20, 8, "E2"), (20, 64, "E2")] if quick else
        [(t, n, k) for t in IMAGE_COUNTS for n in PROMPT_COUNTS for k in KINDS])
    started = time.perf_counter()
    import scipy.optimize  # noqa: F401 - fast mode's E2 step; imported once per process

    import_seconds = time.perf_counter() - started
    results = [compare(*case) for case in cases]
    ratios = np.array([ratio for _, ratio, _ in results])
    fitter = sum(fit for _, _, fit in results)
    lines = [
        "## Optimisers: fast mode vs paper mode",
        "",
        f"Same data (synthetic `{TASK_FAMILY}` task, seed {TASK_SEED}), same fitness "
        f"(`method.fitness`), same seed ({RUN_SEED}), one after the other in one process. Paper "
        "mode: DEAP GA, 300 x 300 (90,300 evaluations, one Python call each). Fast mode: "
        "`optimize_fast` defaults -- the same operators on NumPy arrays (the whole population's "
        "fitness per generation in one batch: one matrix product, one sort, one cumulative sum), "
        "elitism, up to 100 generations on `auto_islands` populations (up to 4 for small "
        "problems), then a batched local search (coordinate, corner, pair and gaussian moves, and "
        "a projected-gradient walk along the edge of the E1 region), an exact linear-programme "
        "step for E2 and a Fisher-direction start for E3. Fast mode's fitness is recomputed by "
        "`method.fitness` (the reference), not by the vectorised code. The E2 step's solver "
        "(`scipy.optimize`) is imported before the first run, so no row pays for it: that import "
        f"took {import_seconds:.2f} s in this process, once per process.",
        "",
        "| T | N | fitness | paper fitness | fast fitness | fast - paper | paper s | fast s "
        "| speed-up | fast evaluations |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *[row for row, _, _ in results],
        "",
        f"Fast mode at least as fit as paper mode in {fitter} of {len(results)} cases; speed-up "
        f"min {ratios.min():.0f}x, median {np.median(ratios):.0f}x, max {ratios.max():.0f}x.",
    ]
    return "\n".join(lines)
