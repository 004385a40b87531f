"""The fast optimiser's exact linear-programme step for E2 (SciPy's HiGHS)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.offline.optimizer.population import _split

LP_BLENDS = np.geomspace(1e-6, 0.5, 20)
"""Fractions of the current point mixed into the LP optimum to step off its edge."""

LinearProgramSolver = Callable[
    [NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]], "NDArray[np.float64] | None"]
"""``solve(objective, constraints, bounds)``, as :func:`linprog_max`."""


def _lp_step(point: NDArray[np.float64], value: float, sims: NDArray[np.float64],
             label_vector: NDArray[np.int64],
             evaluate: Callable[[NDArray[np.float64]], NDArray[np.float64]]
             ) -> tuple[NDArray[np.float64], float, int]:
    """Move ``point`` to the fittest of :func:`_lp_candidates` if that improves it."""
    candidates = _lp_candidates(point, sims, label_vector)
    values = evaluate(candidates)
    index = int(np.argmax(values))
    if values[index] > value:
        best = candidates[index]
        return best / np.abs(best).max(), float(values[index]), len(values)
    return point, value, len(values)


def _lp_candidates(point: NDArray[np.float64], sims: NDArray[np.float64],
                   label_vector: NDArray[np.int64], *,
                   solve: LinearProgramSolver | None = None) -> NDArray[np.float64]:
    """E2's LP optimum keeping ``point``'s correct images correct, blended by :data:`LP_BLENDS`."""
    count, genes = sims.shape
    current = point / np.abs(point).sum()
    e = sims @ current
    threshold = _split(e[None, :], label_vector)[0][0]
    labels = label_vector.astype(np.float64)
    kept = labels * (e - threshold) > 0.0
    centred = sims - sims.mean(axis=0)
    kept_rows = -labels[kept, None] * np.hstack(
        [centred[kept], -centred[kept], -np.ones((kept.sum(), 1)), np.ones((kept.sum(), 1))])
    norm_row = np.concatenate([np.ones(2 * genes), [0.0, 0.0]])[None, :]
    gain = labels @ centred
    objective = np.concatenate([gain, -gain, [-labels.sum(), labels.sum()]])
    solution = (solve or linprog_max)(objective, np.vstack([kept_rows, norm_row]),
                                      np.concatenate([np.zeros(kept.sum()), [1.0]]))
    if solution is None:
        return current[None, :]
    optimum = solution[:genes] - solution[genes:2 * genes]
    return (1.0 - LP_BLENDS)[:, None] * optimum[None, :] + LP_BLENDS[:, None] * current[None, :]


def linprog_max(objective: NDArray[np.float64], constraints: NDArray[np.float64],
                bounds: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """``x >= 0`` maximising ``objective . x`` with ``constraints @ x <= bounds``, or ``None``."""
    # Imported here: the encoder server's environment loads the CLI but cannot import scipy.
    from scipy.optimize import linprog

    result = linprog(-objective, A_ub=constraints, b_ub=bounds, bounds=(0.0, None),
                     method="highs")
    if result.status != 0 or result.x is None:
        return None
    return np.asarray(result.x, dtype=np.float64)
