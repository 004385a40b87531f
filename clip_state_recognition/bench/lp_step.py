"""Benchmark section ``lp_step``: fast mode's E2 LP step, HiGHS against a tableau simplex."""

from __future__ import annotations

import time
from unittest import mock

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.bench.optimizers import (IMAGE_COUNTS, PROMPT_COUNTS, RUN_SEED,
                                                    TASK_FAMILY, TASK_SEED)
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.core import method
from clip_state_recognition.offline.optimizer import fast, lp_step

START_COUNT = 8
BASELINE_MAX_PIVOTS = 5000


def tableau_simplex_max(objective: NDArray[np.float64], constraints: NDArray[np.float64],
                        bounds: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The baseline solver: maximise ``objective . x``, ``constraints @ x <= bounds``, ``x >= 0``
    (a dense tableau simplex with Bland's rule, for ``bounds >= 0``); ``None`` if unbounded."""
    rows, columns = constraints.shape
    tableau = np.zeros((rows + 1, columns + rows + 1))
    tableau[:rows, :columns] = constraints
    tableau[:rows, columns:columns + rows] = np.eye(rows)
    tableau[:rows, -1] = bounds
    tableau[rows, :columns] = -objective
    basis = np.arange(columns, columns + rows)
    for _ in range(BASELINE_MAX_PIVOTS):
        entering = np.flatnonzero(tableau[rows, :-1] < -1e-12)
        if entering.size == 0:
            break
        column = entering[0]
        pivot_column = tableau[:rows, column]
        usable = pivot_column > 1e-12
        if not usable.any():
            return None
        ratios = np.full(rows, np.inf)
        ratios[usable] = tableau[:rows, -1][usable] / pivot_column[usable]
        tied = np.flatnonzero(ratios <= ratios.min() + 1e-15)
        row = tied[np.argmin(basis[tied])]
        tableau[row] /= tableau[row, column]
        factors = tableau[:, column].copy()
        factors[row] = 0.0
        tableau -= np.outer(factors, tableau[row])
        basis[row] = column
    solution = np.zeros(columns + rows)
    solution[basis] = tableau[:rows, -1]
    return solution[:columns]


def _best_after_step(starts: NDArray[np.float64], sims: NDArray[np.float64],
                     labels: NDArray[np.int64], solve: lp_step.LinearProgramSolver
                     ) -> tuple[float, float]:
    """Best reference E2 fitness over the LP candidates of every start, and the seconds."""
    started = time.perf_counter()
    candidate_sets = [lp_step._lp_candidates(start, sims, labels, solve=solve) for start in starts]
    seconds = time.perf_counter() - started
    best = max(method.fitness(sims, labels, candidate, "E2")
               for candidates in candidate_sets for candidate in candidates)
    return float(best), seconds


def compare(images: int, prompts: int) -> tuple[str, bool, bool]:
    """Both solvers on one problem (LP step, whole E2 run): the row, whether HiGHS is as fit."""
    task = synthetic.make_task(TASK_FAMILY, TASK_SEED, n_prompts=prompts, n_opt=images)
    sims = np.asarray(task.a_opt, dtype=np.float64)
    labels = method.as_labels(task.y_opt)
    short = fast.FastConfig(generations=10, polish_iterations=0)
    starts = np.vstack([fast.optimize_fast(sims, labels, kind="E2", config=short,
                                           seed=seed).weights
                        for seed in range(START_COUNT)])
    start_fitness = max(method.fitness(sims, labels, start, "E2") for start in starts)
    simplex_step, simplex_step_s = _best_after_step(starts, sims, labels, tableau_simplex_max)
    highs_step, highs_step_s = _best_after_step(starts, sims, labels, lp_step.linprog_max)
    with mock.patch.object(lp_step, "linprog_max", tableau_simplex_max):
        simplex_run = fast.optimize_fast(sims, labels, kind="E2", seed=RUN_SEED)
    highs_run = fast.optimize_fast(sims, labels, kind="E2", seed=RUN_SEED)
    row = (f"| {images} | {prompts} | {start_fitness:.4f} | {simplex_step:.4f} | "
           f"{highs_step:.4f} | {simplex_step_s:.4f} | {highs_step_s:.4f} | "
           f"{simplex_run.fitness:.4f} | {highs_run.fitness:.4f} | "
           f"{simplex_run.seconds:.3f} | {highs_run.seconds:.3f} |")
    return (row, highs_step >= simplex_step - 1e-9,
            highs_run.fitness >= simplex_run.fitness - 1e-9)


def run(*, quick: bool) -> str:
    """Measure every case and return the Markdown section."""
    cases = ([(20, 8), (20, 64)] if quick else
             [(t, n) for t in IMAGE_COUNTS for n in PROMPT_COUNTS])
    results = [compare(*case) for case in cases]
    step_ok = sum(step for _, step, _ in results)
    run_ok = sum(whole_run for _, _, whole_run in results)
    lines = [
        "## E2 linear-programme step: HiGHS vs the hand-written simplex",
        "",
        f"Synthetic `{TASK_FAMILY}` task, seed {TASK_SEED}. *Step*: from the best points of "
        f"{START_COUNT} short GA runs (10 generations, no local search), fast mode's LP step "
        "(`lp_step._lp_candidates`) with the old dense tableau simplex (Bland's rule, kept in "
        "`bench/lp_step.py` as the baseline) and with `scipy.optimize.linprog` "
        "(`method=\"highs\"`); the best E2 fitness (`method.fitness`) over its candidates and "
        "the solver time for all starts. *Run*: the whole `optimize_fast` E2 run with each "
        f"solver, seed {RUN_SEED}.",
        "",
        "| T | N | start E2 | step E2 simplex | step E2 HiGHS | step s simplex | "
        "step s HiGHS | run E2 simplex | run E2 HiGHS | run s simplex | run s HiGHS |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *[row for row, _, _ in results],
        "",
        f"HiGHS at least as fit as the simplex: LP step in {step_ok} of {len(results)} cases, "
        f"whole run in {run_ok} of {len(results)}.",
    ]
    return "\n".join(lines)
