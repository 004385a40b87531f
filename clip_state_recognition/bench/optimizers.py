"""Benchmark: fast mode against paper mode, side by side, on the same data and fitness.

Paper mode (:func:`~clip_state_recognition.offline.optimizer.paper.optimize_paper`) and fast
mode (:func:`~clip_state_recognition.offline.optimizer.fast.optimize_fast`) on synthetic
tasks, as the section's printed notes describe. Run it as
``python -m clip_state_recognition.bench optimizers`` (``--quick``: T = 20, N = 8 and 64, E2).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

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


@dataclass(frozen=True)
class Comparison:
    """Paper mode and fast mode on one problem."""

    images: int
    prompts: int
    kind: str
    paper_fitness: float
    paper_seconds: float
    fast_fitness: float
    fast_seconds: float
    fast_evaluations: int

    @property
    def speed_ratio(self) -> float:
        """Paper wall time over fast wall time."""
        return self.paper_seconds / self.fast_seconds

    @property
    def at_least_as_fit(self) -> bool:
        """Whether fast mode's fitness is >= paper mode's (to 1e-9, float rounding)."""
        return self.fast_fitness >= self.paper_fitness - 1e-9


def compare(images: int, prompts: int, kind: method.FitnessKind) -> Comparison:
    """Run both optimisers on one synthetic problem and return the figures."""
    task = synthetic.make_task(TASK_FAMILY, TASK_SEED, n_prompts=prompts, n_opt=images)
    paper = optimize_paper(task.a_opt, task.y_opt, config=GAConfig(fitness=kind),
                           seed=RUN_SEED)
    fast = optimize_fast(task.a_opt, task.y_opt, kind=kind, config=FastConfig(),
                         seed=RUN_SEED)
    return Comparison(
        images=images, prompts=prompts, kind=kind,
        paper_fitness=method.fitness(task.a_opt, task.y_opt, paper.weights, kind),
        paper_seconds=paper.seconds, fast_fitness=fast.fitness, fast_seconds=fast.seconds,
        fast_evaluations=fast.evaluations)


def run(*, quick: bool) -> str:
    """Measure every case and return the Markdown section."""
    cases: list[tuple[int, int, method.FitnessKind]] = (
        [(20, 8, "E2"), (20, 64, "E2")] if quick else
        [(t, n, k) for t in IMAGE_COUNTS for n in PROMPT_COUNTS for k in KINDS])
    started = time.perf_counter()
    import scipy.optimize  # noqa: F401 - fast mode's E2 step; imported once per process

    import_seconds = time.perf_counter() - started
    rows = [compare(*case) for case in cases]
    ratios = np.array([row.speed_ratio for row in rows])
    fitter = sum(row.at_least_as_fit for row in rows)
    lines = [
        "## Optimisers: fast mode vs paper mode",
        "",
        f"Same data (synthetic `{TASK_FAMILY}` task, seed {TASK_SEED}), same fitness "
        "(`method.fitness`), same seed "
        f"({RUN_SEED}), one after the other in one process. Paper mode: DEAP GA, 300 x 300 "
        "(90,300 evaluations, one Python call each). Fast mode: `optimize_fast` defaults "
        "-- the same operators on NumPy arrays (the whole population's fitness per generation "
        "in one batch: one matrix product, one sort, one cumulative sum), elitism, up to 100 "
        "generations on `auto_islands` populations (up to 4 for small problems), then a "
        "batched local search (coordinate, corner, pair and gaussian moves, and a "
        "projected-gradient walk along the edge of the E1 region), an exact linear-programme "
        "step for E2 and a Fisher-direction start for E3. Fast mode's fitness is "
        "recomputed by `method.fitness` (the reference), not by the vectorised code. The E2 "
        "step's solver (`scipy.optimize`) is imported before the first run, so no row pays "
        f"for it: that import took {import_seconds:.2f} s in this process, once per process.",
        "",
        "| T | N | fitness | paper fitness | fast fitness | fast - paper | paper s | fast s "
        "| speed-up | fast evaluations |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row.images} | {row.prompts} | {row.kind} | {row.paper_fitness:.4f} | "
            f"{row.fast_fitness:.4f} | {row.fast_fitness - row.paper_fitness:+.4f} | "
            f"{row.paper_seconds:.2f} | {row.fast_seconds:.3f} | {row.speed_ratio:.0f}x | "
            f"{row.fast_evaluations:,} ({auto_islands(row.images, row.prompts)} island(s)) |")
    lines += [
        "",
        f"Fast mode at least as fit as paper mode in {fitter} of {len(rows)} cases; speed-up "
        f"min {ratios.min():.0f}x, median {np.median(ratios):.0f}x, max {ratios.max():.0f}x.",
    ]
    return "\n".join(lines)
