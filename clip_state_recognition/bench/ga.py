"""Benchmark section ``ga``: wall time of the paper-mode GA (DEAP) on random similarities."""

from __future__ import annotations

import time

import numpy as np

from clip_state_recognition.offline.optimizer.paper import GAConfig, optimize_paper

IMAGE_COUNTS = (20, 80)
PROMPT_COUNTS = (8, 16, 32)
QUICK_GENERATIONS = 30


def synthetic_problem(n_images: int, n_prompts: int, *, seed: int = 0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """CLIP-like similarities, half of the images per state, a weak signal in 1 prompt in 4."""
    rng = np.random.default_rng(seed)
    labels = np.where(np.arange(n_images) < n_images // 2, 1, -1)
    similarities = rng.normal(0.25, 0.02, size=(n_images, n_prompts))
    signs = rng.choice((-1.0, 1.0), size=n_prompts)
    informative = np.arange(n_prompts) % 4 == 0
    similarities[:, informative] += 0.01 * labels[:, None] * signs[informative]
    return similarities, labels


def run(*, quick: bool) -> str:
    """Time one GA run per (T, N) and return a Markdown section."""
    config = GAConfig(generations=QUICK_GENERATIONS) if quick else GAConfig()
    lines = ["## Paper-mode GA (DEAP)", "",
             f"One `optimize_paper` run (fitness E2, population {config.population}, "
             f"{config.generations} generations"
             + (f"; quick mode: {QUICK_GENERATIONS} instead of the paper's 300 generations, "
                "so full runs take about 10x longer" if quick else ", the paper's settings")
             + ") on synthetic similarities, one thread.", "",
             "| T images | N prompts | seconds | evaluations | wall microseconds / evaluation |",
             "|---|---|---|---|---|"]
    for n_images in IMAGE_COUNTS:
        for n_prompts in PROMPT_COUNTS:
            similarities, labels = synthetic_problem(n_images, n_prompts)
            started = time.perf_counter()
            result = optimize_paper(similarities, labels, config=config, seed=0)
            seconds = time.perf_counter() - started
            per_evaluation = 1e6 * seconds / max(result.evaluations, 1)
            lines.append(f"| {n_images} | {n_prompts} | {seconds:.2f} | {result.evaluations} | "
                         f"{per_evaluation:.0f} |")
    return "\n".join(lines) + "\n"
