"""Reports of an optimisation run: ``report.json``, ``report.md`` and margin figures.

``report.json``::

    {"task": "room_door",
     "default": "OPT-2",
     "results": {"OPT-2": {"R_opt": 100.0, "R_eval": 90.0, "threshold": 0.01,
                           "weights": [0.3, -0.8, ...], "seconds": 4.2}, ...},
     "trust": {"method": "OPT-2", "R_opt": 100.0, "R_cv": 85.0, "R_cv_low": 64.0,
               "R_cv_high": 95.0, "margin": 0.002, "gap": 0.004, "relative_gap": 0.3,
               "warnings": [...], ...}}

``R_opt``/``R_eval`` are accuracies in **percent** on the optimisation/evaluation set
(``R_eval`` ``null`` without one; thresholds fitted on the optimisation set). ``trust``
(:mod:`.optimizer.trust`, when the default method was assessed) holds ``R_cv``, the
cross-validated accuracy, with its 95 % interval. ``report.md`` holds the paper's table and
each method's details; ``<task>_<METHOD>_margins.png`` plots each image's ``e - C_thre``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core import method
from clip_state_recognition.core.atomic_write import write_json_atomically
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.offline.optimizer.methods import Fit
from clip_state_recognition.offline.similarity_file import SimilaritySet

REPORT_JSON = "report.json"
REPORT_MD = "report.md"
TRUE_COLOUR = "tab:blue"
FALSE_COLOUR = "tab:orange"


@dataclass(frozen=True)
class SplitScores:
    """Scores and labels of one split under one recognizer."""

    scores: NDArray[np.float64]
    labels: NDArray[np.int64]
    threshold: float

    @property
    def accuracy(self) -> float:
        """Fraction of images classified correctly."""
        return method.accuracy(self.scores, self.labels, self.threshold)

    @property
    def margins(self) -> NDArray[np.float64]:
        """``e - C_thre`` of every image."""
        return self.scores - self.threshold


@dataclass(frozen=True)
class MethodResult:
    """One method's fit and how it scores the optimisation and evaluation sets."""

    fit: Fit
    opt: SplitScores
    eval: SplitScores | None

    @classmethod
    def from_fit(cls, fit: Fit, sims: SimilaritySet) -> MethodResult:
        """Score ``sims`` with the weights and threshold of ``fit``."""
        opt = SplitScores(method.scores(sims.a_opt, fit.weights), sims.y_opt, fit.threshold)
        evaluation = None
        if sims.a_eval is not None and sims.y_eval is not None:
            evaluation = SplitScores(method.scores(sims.a_eval, fit.weights), sims.y_eval,
                                     fit.threshold)
        return cls(fit=fit, opt=opt, eval=evaluation)

    @property
    def r_opt_percent(self) -> float:
        """``R_opt`` in percent."""
        return 100.0 * self.opt.accuracy

    @property
    def r_eval_percent(self) -> float | None:
        """``R_eval`` in percent, or ``None`` without an evaluation set."""
        return None if self.eval is None else 100.0 * self.eval.accuracy


def format_percent(value: float | None) -> str:
    """``100``, ``98.8`` or ``-`` (missing), as the tables print accuracies."""
    if value is None:
        return "-"
    rounded = round(value, 1)
    return f"{rounded:.0f}" if rounded == int(rounded) else f"{rounded:.1f}"


def report_document(task: str, default: str, results: Sequence[MethodResult], *,
                    trust: Mapping | None = None) -> dict:
    """The content of ``report.json`` (``trust``: the default method's ``TrustReport.as_dict``)."""
    by_method = {result.fit.method: {"R_opt": result.r_opt_percent,
                                     "R_eval": result.r_eval_percent,
                                     "threshold": float(result.fit.threshold),
                                     "weights": [float(weight) for weight in result.fit.weights],
                                     "seconds": float(result.fit.seconds)}
                 for result in results}
    document: dict[str, Any] = {"task": task, "default": default, "results": by_method}
    if trust is not None:
        document["trust"] = dict(trust)
    return document


def paper_table(rows: Mapping[str, Mapping[str, tuple[float | None, float | None]]],
                methods: Sequence[str]) -> str:
    """The paper's table (METHOD.md section 8) of ``{task: {method: (R_opt, R_eval)}}``."""
    lines = ["| task | " + " | ".join(methods) + " |",
             "|---|" + "---|" * len(methods)]
    for task, by_method in rows.items():
        cells = []
        for name in methods:
            r_opt, r_eval = by_method.get(name, (None, None))
            cells.append(f"{format_percent(r_opt)}/{format_percent(r_eval)}")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure_name(task: str, method_name: str) -> str:
    """File name of a method's margin figure."""
    return f"{task}_{method_name}_margins.png"


def report_markdown(task: str, default: str, results: Sequence[MethodResult], *,
                    prompts: Sequence[str] = (), model: str | None = None,
                    trust_lines: Sequence[str] = ()) -> str:
    """The content of ``report.md``: the paper's table, per-method details and figures."""
    methods = [result.fit.method for result in results]
    table = paper_table({task: {result.fit.method: (result.r_opt_percent,
                                                    result.r_eval_percent)
                                for result in results}}, methods)
    first = results[0] if results else None
    n_opt = first.opt.labels.size if first else 0
    n_eval = first.eval.labels.size if first and first.eval is not None else 0
    lines = [f"# Recognizer report: {task}", "",
             f"Model: {model or 'not recorded'}. Optimisation set: {n_opt} images; "
             f"evaluation set: {n_eval or 'none'}. Default method: {default}.", "",
             "R_opt/R_eval: accuracy in % on the optimisation and evaluation sets "
             "(thresholds fitted on the optimisation set only).", "",
             table, ""]
    if trust_lines:
        lines += [f"## How far to trust {default}", "", "```", *trust_lines, "```", ""]
    lines += ["| method | R_opt % | R_eval % | threshold | non-zero weights | fitness | seed | "
              "seconds |",
              "|---|---|---|---|---|---|---|---|"]
    for result in results:
        fit = result.fit
        nonzero = int(np.count_nonzero(fit.weights))
        fitness = fit.fitness_kind or "-"
        seed = "-" if fit.seed is None else str(fit.seed)
        lines.append(f"| {fit.method} | {format_percent(result.r_opt_percent)} | "
                     f"{format_percent(result.r_eval_percent)} | {fit.threshold:.6g} | "
                     f"{nonzero}/{fit.weights.size} | {fitness} | {seed} | "
                     f"{fit.seconds:.2f} |")
    if prompts and results:
        lines += ["", "Weights per prompt:", "",
                  "| prompt | " + " | ".join(methods) + " |",
                  "|---|" + "---|" * len(methods)]
        for index, text in enumerate(prompts):
            weights = " | ".join(f"{result.fit.weights[index]:+.3f}" for result in results)
            lines.append(f"| {text} | {weights} |")
    lines += ["", "Margins `e - C_thre` per image, sorted by score (blue: state true, orange: "
              "false; a bar on the wrong side of zero is a mistake):", ""]
    for name in methods:
        lines += [f"![{name}]({figure_name(task, name)})", ""]
    return "\n".join(lines)


def plot_margins(result: MethodResult, path: Path, *, task: str) -> None:
    """Save the margin figure of one method (matplotlib, Agg back end, no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    splits: list[tuple[str, SplitScores, float | None]] = [
        ("optimisation set", result.opt, result.r_opt_percent)]
    if result.eval is not None:
        splits.append(("evaluation set", result.eval, result.r_eval_percent))
    figure = Figure(figsize=(4.0 * len(splits) + 1.0, 3.2), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(splits), squeeze=False)[0]
    for axis, (title, split, percent) in zip(axes, splits):
        order = np.argsort(-split.scores, kind="stable")
        margins = split.margins[order]
        colours = [TRUE_COLOUR if label == 1 else FALSE_COLOUR for label in split.labels[order]]
        axis.bar(np.arange(margins.size), margins, color=colours, width=0.8)
        axis.axhline(0.0, color="black", linewidth=0.8)
        axis.set_title(f"{title}: {format_percent(percent)}% correct", fontsize=9)
        axis.set_xlabel("images, sorted by score")
        axis.set_ylabel("e - C_thre")
    axes[0].legend(handles=[Patch(color=TRUE_COLOUR, label="state true"),
                            Patch(color=FALSE_COLOUR, label="state false")], fontsize=8)
    figure.suptitle(f"{task}: {result.fit.method}", fontsize=10)
    figure.savefig(path, dpi=100)


def write_report_files(folder: Path, *, task: str, default: str,
                       results: Sequence[MethodResult], prompts: Sequence[str] = (),
                       model: str | None = None, trust: Mapping | None = None,
                       trust_lines: Sequence[str] = ()) -> list[Path]:
    """Write ``report.json``, ``report.md`` and the figures into ``folder``; returns the paths.

    ``trust`` and ``trust_lines`` are the default method's trust report and summary lines.
    """
    written = [folder / REPORT_JSON, folder / REPORT_MD]
    written[0].write_text(json.dumps(report_document(task, default, results, trust=trust),
                                     indent=2) + "\n", encoding="utf-8")
    written[1].write_text(report_markdown(task, default, results, prompts=prompts,
                                          model=model, trust_lines=trust_lines) + "\n",
                          encoding="utf-8")
    for result in results:
        path = folder / figure_name(task, result.fit.method)
        plot_margins(result, path, task=task)
        written.append(path)
    return written


def write_json_document(document: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write a results document (``clip-state evaluate --json``) to ``path`` atomically."""
    try:
        return write_json_atomically(path, dict(document))
    except OSError as error:
        raise ClipStateError(f"{path}: cannot write the results: {error.strerror or error}") \
            from error
