"""Synthetic similarity tasks whose structure mimics CLIP's, for a generalisation benchmark.

A real CLIP similarity ``a_i^t`` of image ``t`` and prompt ``i`` is not "state signal plus
white noise". It carries, in this generator's terms:

- ``base_i``: a per-prompt constant (some wordings score higher on every image);
- ``offset_t``: a per-image offset shared by every prompt (some photos score higher against
  every text);
- ``visibility``: how much of the object the photo shows moves every prompt that names the
  object, whatever its state, each prompt by its own amount;
- ``state``: the cue the recognizer needs, ``polarity_i * strength_i * y_t``, weaker when
  the object is barely visible; for *contradicting* prompts the sign is the opposite of
  what their wording says (CLIP reads "closed door" as closer to open doors);
- ``nuisance``: a few latent image factors (light, background, clutter) with per-prompt
  loadings, correlating prompts with each other;
- ``noise``: independent per image and prompt, and for a few images (outliers) strong
  heavy-tailed noise of their own.

The user's labels of the optimisation set may contain mistakes.

The evaluation set may come from a shifted *domain* (another day, camera or room): a
different mean offset, other nuisance conditions, another visibility range and a weaker
cue. Each :data:`FAMILIES` entry stresses one of these, ``mixed`` all of them; a task is
drawn from a family and a seed, so a benchmark can average over many seeds. Tasks are
:class:`~clip_state_recognition.offline.similarity_file.SimilaritySet` objects (METHOD.md
section 9) and can be saved as ``.npz`` files.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.similarity_file import SimilaritySet

PROMPT_COUNTS: tuple[int, ...] = (8, 16, 32, 64)
"""Prompt counts a family's tasks cycle through, by seed."""


@dataclass(frozen=True)
class FamilySpec:
    """How one family of tasks is drawn; magnitudes are in units of cosine similarity.

    Attributes:
        name: Family name.
        description: One line for reports.
        signal: Mean state sensitivity of a prompt (``strength_i`` is drawn around it).
        offset: Standard deviation of the per-image offset shared by all prompts.
        visibility: Scale of the per-prompt response to object visibility.
        visibility_state_correlation: Correlation of visibility with the state in the
            optimisation set (a spurious cue; 0 in the evaluation set).
        nuisance: Standard deviation of the prompt loadings on the latent image factors.
        noise: Standard deviation of the independent noise.
        contradicting: Fraction of prompts whose sensitivity contradicts their wording.
        shift: Strength of the domain shift of the evaluation set (0: same domain).
        outliers: Fraction of images (in both sets) hit by strong noise of their own
            (blur, occlusion, glare): heavy-tailed rather than gaussian data.
        mislabelled: Images of the optimisation set whose label is wrong (a user's
            mistakes; evaluation labels are always right).
        n_opt: Images in the optimisation set (half of each state).
        n_eval: Images in the evaluation set (half of each state).
    """

    name: str
    description: str
    signal: float = 0.004
    offset: float = 0.008
    visibility: float = 0.008
    visibility_state_correlation: float = 0.0
    nuisance: float = 0.005
    noise: float = 0.003
    contradicting: float = 0.15
    shift: float = 0.0
    outliers: float = 0.0
    mislabelled: int = 0
    n_opt: int = 20
    n_eval: int = 200


NUISANCE_FACTORS = 4
"""Latent image factors (light, background, ...) of every task."""

FAMILIES: dict[str, FamilySpec] = {spec.name: spec for spec in (
    FamilySpec("offset", "large per-image offset shared by all prompts", offset=0.03),
    FamilySpec("visibility", "prompts respond to object visibility regardless of state; "
               "visibility correlates with the state in D_opt only",
               visibility=0.03, visibility_state_correlation=0.5),
    FamilySpec("contradicting", "40% of prompts respond opposite to their wording",
               contradicting=0.4),
    FamilySpec("noisy", "weak cue in strong independent noise", noise=0.009),
    FamilySpec("shift", "D_eval from a shifted domain (offset, nuisance, visibility, cue)",
               shift=1.0),
    FamilySpec("outliers", "15% of images hit by strong noise of their own (heavy tails)",
               outliers=0.15),
    FamilySpec("mislabelled", "2 of the 20 optimisation labels are wrong", mislabelled=2),
    FamilySpec("mixed", "all of the above, moderately", offset=0.02, visibility=0.02,
               visibility_state_correlation=0.3, contradicting=0.25, noise=0.005, shift=0.6),
    FamilySpec("mixed-80", "'mixed' with 80 optimisation images (like 'various doors')",
               offset=0.02, visibility=0.02, visibility_state_correlation=0.3,
               contradicting=0.25, noise=0.005, shift=0.6, n_opt=80),
)}
"""The benchmark's task families by name."""


def family(name: str) -> FamilySpec:
    """The family registered as ``name``.

    Raises:
        OptimizationError: listing the families, if ``name`` is unknown.
    """
    try:
        return FAMILIES[name]
    except KeyError:
        raise OptimizationError(f"unknown synthetic family '{name}': use one of "
                                f"{', '.join(FAMILIES)}") from None


@dataclass(frozen=True)
class _Prompts:
    """Per-prompt parameters of one task."""

    polarity: NDArray[np.int64]
    base: NDArray[np.float64]
    state: NDArray[np.float64]
    visibility: NDArray[np.float64]
    loadings: NDArray[np.float64]


def _draw_prompts(spec: FamilySpec, n_prompts: int, rng: np.random.Generator) -> _Prompts:
    """Polarities (half each), constants, state sensitivities, visibility responses."""
    polarity = np.where(np.arange(n_prompts) % 2 == 0, 1, -1).astype(np.int64)
    strength = spec.signal * rng.lognormal(0.0, 0.8, size=n_prompts)
    sign = polarity.astype(np.float64)
    contradicting = rng.random(n_prompts) < spec.contradicting
    sign[contradicting] *= -1.0
    return _Prompts(
        polarity=polarity,
        base=0.24 + 0.015 * rng.normal(size=n_prompts),
        state=sign * strength,
        visibility=spec.visibility * np.abs(rng.normal(1.0, 0.6, size=n_prompts)),
        loadings=spec.nuisance * rng.normal(size=(n_prompts, NUISANCE_FACTORS)),
    )


def _draw_images(
    spec: FamilySpec,
    prompts: _Prompts,
    labels: NDArray[np.int64],
    rng: np.random.Generator,
    *,
    evaluation: bool,
    domain: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Similarities ``T x N`` of images with ``labels`` in the optimisation or eval domain."""
    count = labels.size
    shift = spec.shift if evaluation else 0.0
    correlation = 0.0 if evaluation else spec.visibility_state_correlation
    latent_visibility = correlation * labels + np.sqrt(1.0 - correlation ** 2) * rng.normal(
        size=count)
    visibility = 1.0 / (1.0 + np.exp(-(latent_visibility - 1.2 * shift * domain[0])))
    offset = spec.offset * rng.normal(size=count) + 0.02 * shift * domain[1]
    factors = rng.normal(size=(count, NUISANCE_FACTORS)) + shift * domain[2:]
    cue = (1.0 - 0.35 * shift) * (0.4 + 0.6 * visibility) * labels
    hit = rng.random(count) < spec.outliers
    outlier_noise = 0.03 * rng.standard_t(2.5, size=(count, prompts.base.size)) * hit[:, None]
    return (prompts.base[None, :]
            + offset[:, None]
            + np.outer(visibility - 0.5, prompts.visibility)
            + np.outer(cue, prompts.state)
            + factors @ prompts.loadings.T
            + spec.noise * rng.normal(size=(count, prompts.base.size))
            + outlier_noise)


def _balanced_labels(count: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """``count`` labels, half +1 and half -1 (the extra one +1), in random order."""
    labels = np.where(np.arange(count) < (count + 1) // 2, 1, -1).astype(np.int64)
    return rng.permutation(labels)


def make_task(
    family_name: str | FamilySpec,
    seed: int,
    *,
    n_prompts: int | None = None,
    n_opt: int | None = None,
    n_eval: int | None = None,
) -> SimilaritySet:
    """Draw one synthetic task of a family.

    Args:
        family_name: A key of :data:`FAMILIES`, or a :class:`FamilySpec` (see
            :func:`with_changes`).
        seed: Seed of the draw; equal arguments give equal tasks.
        n_prompts: Prompts N; by default ``PROMPT_COUNTS[seed % 4]``.
        n_opt: Images in D_opt (default: the family's, 20 for most).
        n_eval: Images in D_eval (default: the family's, 200).

    Returns:
        A :class:`SimilaritySet` with ``a_opt``/``y_opt`` and ``a_eval``/``y_eval``, task
        ``synthetic_<family>_<seed>`` and model ``synthetic``.

    Raises:
        OptimizationError: for an unknown family or fewer than 2 images or 1 prompt.
    """
    spec = family_name if isinstance(family_name, FamilySpec) else family(family_name)
    prompt_count = n_prompts if n_prompts is not None else PROMPT_COUNTS[seed % len(
        PROMPT_COUNTS)]
    opt_count = spec.n_opt if n_opt is None else n_opt
    eval_count = spec.n_eval if n_eval is None else n_eval
    if prompt_count < 1 or opt_count < 2 or eval_count < 2:
        raise OptimizationError("a synthetic task needs at least 1 prompt and 2 images per "
                                "set")
    rng = np.random.default_rng([seed, zlib.crc32(spec.name.encode()), 20240917])
    prompts = _draw_prompts(spec, prompt_count, rng)
    domain = rng.normal(size=2 + NUISANCE_FACTORS)
    domain[:2] = np.abs(domain[:2]) * rng.choice((-1.0, 1.0), size=2)
    y_opt = _balanced_labels(opt_count, rng)
    y_eval = _balanced_labels(eval_count, rng)
    a_opt = _draw_images(spec, prompts, y_opt, rng, evaluation=False, domain=domain)
    a_eval = _draw_images(spec, prompts, y_eval, rng, evaluation=True, domain=domain)
    y_given = y_opt.copy()
    for state in (1, -1):
        wrong = rng.permutation(np.flatnonzero(y_opt == state))[:(spec.mislabelled + (
            state == 1)) // 2]
        y_given[wrong] = -state
    texts = tuple(f"p{index:02d} {'true' if sign > 0 else 'false'}-state wording"
                  for index, sign in enumerate(prompts.polarity))
    return SimilaritySet(task=f"synthetic_{spec.name}_{seed}", prompts=texts,
                         polarity=prompts.polarity, a_opt=a_opt, y_opt=y_given, a_eval=a_eval,
                         y_eval=y_eval, model="synthetic")


def with_changes(name: str, **changes: Any) -> FamilySpec:
    """A copy of family ``name`` with some fields changed (for experiments and tests)."""
    return dataclasses.replace(family(name), **changes)
