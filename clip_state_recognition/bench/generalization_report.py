"""The generalisation benchmark's report: ``doc/RESULTS_GENERALIZATION.md``'s Markdown."""

from __future__ import annotations

import datetime
from collections.abc import Sequence

import numpy as np

from clip_state_recognition.fixture import synthetic
from clip_state_recognition.bench.generalization_stats import (
    ALLOWED_DROP, Cell, REFERENCE, REQUIRED_GAIN, Spread, WORST_CASE_MARGIN,
    bootstrap_interval, verdict)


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
        f"Generated {datetime.date.today().isoformat()} by `python -m "
        f"clip_state_recognition.bench.generalization` ({seconds / 60:.1f} min on one core). "
        "Every method is fitted on D_opt only; R_eval is the accuracy on D_eval with the D_opt "
        "threshold. Families and methods: see the module docstrings of `bench/generalization.py`, "
        "`fixture/synthetic.py` and `optimizer/generalize.py`.",
        "",
        *[f"- {note}" for note in notes],
        "",
        *summary(families, table, default),
        *(worst_case_lines(spread, methods, default, patrol) if spread else []),
        "Synthetic families (`fixture/synthetic.py`; magnitudes in cosine "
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
