"""``evaluate --bag --plots DIR``: per state, ``DIR/<state>.png``, the margin over time, where
it holds shaded green, in-view intervals a grey band, wrong decisions red crosses."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from clip_state_recognition.bags.labels import GroundTruth
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.usecases.bag_evaluation import BagEvaluation


def plot_file_name(name: str) -> str:
    """``<state>.png`` (characters a file name should not hold become ``_``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name) + ".png"


def plot_state_margin(evaluation: BagEvaluation, truth: GroundTruth, name: str,
                      path: Path) -> Path:
    """Save state ``name``'s margin-over-time figure to ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    column = evaluation.names.index(name)
    threshold = evaluation.thresholds[column]
    frames = sorted(evaluation.frames, key=lambda item: item.bag_time_ns)
    seconds = np.array([truth.seconds(item.bag_time_ns) for item in frames])
    margins = np.array([item.scores[column] - threshold for item in frames])
    decided = np.array([item.states[column] for item in frames], dtype=bool)
    labels = [truth.label(name, item.bag_time_ns) for item in frames]
    wrong = np.array([label is not None and (label > 0) != state
                      for label, state in zip(labels, decided)], dtype=bool)
    state = truth.states[name]
    figure = Figure(figsize=(11, 3.2))
    FigureCanvasAgg(figure)
    axis = figure.add_subplot(1, 1, 1)
    scored = np.array([label is not None for label in labels], dtype=bool)
    shown = margins[scored] if scored.any() else margins
    low, high = (float(min(shown.min(), 0.0)), float(max(shown.max(), 0.0))) if shown.size \
        else (-1.0, 1.0)
    span = max(high - low, 1e-6)
    band = (low - 0.12 * span, low - 0.05 * span)
    in_view = state.in_view if state.in_view is not None else ()
    if state.in_view is None and seconds.size:
        axis.axhspan(*band, color="0.6", alpha=0.6, linewidth=0)
    for interval in in_view:
        axis.fill_between([interval.start, interval.end], *band, color="0.6", alpha=0.6,
                          linewidth=0)
        axis.axvspan(interval.start, interval.end, color="0.9", alpha=0.5, linewidth=0)
    for interval in state.holds:
        axis.axvspan(interval.start, interval.end, color="tab:green", alpha=0.25, linewidth=0)
    axis.axhline(0.0, color="black", linewidth=0.8)
    axis.plot(seconds, margins, color="tab:blue", linewidth=1.0, marker=".", markersize=3)
    axis.plot(seconds[wrong], margins[wrong], linestyle="none", marker="x", color="tab:red",
              markersize=6, label="decided wrong")
    accuracy = evaluation.per_state[name].accuracy
    count = evaluation.per_state[name].frames
    filtered = ("" if evaluation.stability.is_paper_behaviour else
                f", consecutive_frames {evaluation.stability.consecutive_frames}, hysteresis "
                f"{evaluation.stability.hysteresis:g}")
    axis.set_title(f"{name}: {'-' if accuracy is None else f'{100 * accuracy:.1f} %'} of "
                   f"{count} in-view frames right (C_thre {threshold:.4g}{filtered})",
                   fontsize=10)
    axis.set_xlabel(f"seconds after origin_ns {truth.origin_ns}")
    axis.set_ylabel("margin e - C_thre")
    axis.set_ylim(band[0] - 0.03 * span, high + 0.08 * span)  # the in-view frames' range
    axis.legend(handles=[Patch(color="tab:green", alpha=0.25, label="holds (truth)"),
                         Patch(color="0.6", alpha=0.6, label="in view (scored)"),
                         axis.lines[-1]], loc="upper left", bbox_to_anchor=(1.005, 1.0),
                fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    return path


def write_margin_plots(evaluation: BagEvaluation, truth: GroundTruth, folder: str | Path
                       ) -> list[Path]:
    """Write ``<state>.png`` into ``folder`` (created) for every scored state."""
    target = Path(folder)
    try:
        target.mkdir(parents=True, exist_ok=True)
        return [plot_state_margin(evaluation, truth, name, target / plot_file_name(name))
                for name in evaluation.per_state]
    except OSError as err:
        raise ClipStateError(f"{target}: cannot write the plots: {err.strerror or err}; "
                             "choose another --plots folder") from err
