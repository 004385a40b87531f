"""The demo loop (:func:`run_loop`), its comparison tables and goals."""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from clip_state_recognition.bags.labels import GroundTruth, load_labels
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.usecases.bag_evaluation import format_accuracy_table
from clip_state_recognition.usecases.view_scoring import ViewScore
from clip_state_recognition.demo.files import PACKAGE, PROMPT_SPECS, SOURCE
from clip_state_recognition.demo.config import (
    CHECK_LAP, CONSECUTIVE_FRAMES, DemoConfig, DemoResult, FIT_LAP, GATE_FRAMES_TO_RIGHT, GOAL,
    IMAGE_TOPIC, check_inputs)
from clip_state_recognition.demo.processes import build_workspace
from clip_state_recognition.demo.table import bag_stamps, published_changes
from clip_state_recognition.demo.replay import run_demo


@dataclass(frozen=True)
class LoopRun:
    """One replay of the check lap: what ran, its column in the summary, its result."""

    title: str
    key: str
    result: DemoResult


def lap_window(truth: GroundTruth, bag: Path, lap: int) -> tuple[float, float]:
    """``(start_s, stop_s)`` of lap ``lap`` (from 0) in seconds after the bag's first frame."""
    if lap >= len(truth.laps):
        raise ClipStateError(f"{truth.source}: the demo replays lap {lap + 1}, the labels give "
                             f"{len(truth.laps)} laps; add them ('laps', data/demo_patrol/"
                             "README.md)")
    offset = (truth.origin_ns - min(bag_stamps(bag).values())) / 1e9
    interval = truth.laps[lap]
    return max(0.0, interval.start + offset), interval.end + offset


def fit_demo_recognizers(config: DemoConfig, out: Path, *, printer: Callable[[str], None],
                         fit_lap: int = FIT_LAP) -> tuple[Path, ...]:
    """Fit a recognizer and view gate per labelled state on lap ``fit_lap`` (from 0), as
    ``clip-state embed --bag --gates`` and ``optimize --gate`` would; returns their files."""
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.usecases.bag_fitting import fit_bag_recognizers
    from clip_state_recognition.usecases.bag_selection import DEFAULT_MAX_PER_CLASS, parse_split

    truth = load_labels(config.labels)
    rule = parse_split(f"lap:{fit_lap + 1}")
    printer(f"fitting a recognizer per labelled state on lap {fit_lap + 1} of {config.bag} "
            f"(--split {rule.text}, at most {DEFAULT_MAX_PER_CLASS} frames per class; prompt "
            f"specs in {PROMPT_SPECS}) ...")
    embedder = ClipEmbedder(config.model, device="cpu")
    fitted = fit_bag_recognizers(config.bag, truth, prompt_specs=PROMPT_SPECS, out=out,
                                 embedder=embedder, rule=rule, topic=IMAGE_TOPIC,
                                 max_per_class=DEFAULT_MAX_PER_CLASS, gates=True)
    for item in fitted:
        check = item.result.eval
        checked = ("" if check is None else f", {100 * check.accuracy:.0f} % of "
                   f"{len(item.selection.eval)} frames of the other laps")
        printer(f"  {item.name}: {item.selection.y_opt.count(1)} true + "
                f"{item.selection.y_opt.count(-1)} false lap-{fit_lap + 1} frames, "
                f"{item.result.fit.method}, right on {100 * item.result.opt.accuracy:.0f} % of "
                f"them{checked} -> {item.recognizer_file}")
        if item.gate is not None and item.gate_selection is not None:
            gate = item.gate.default.result
            gate_check = ("" if gate.eval is None else f", {100 * gate.eval.accuracy:.0f} % "
                          f"of {len(item.gate_selection.eval)} frames of the other laps")
            printer(f"    view gate: {item.gate_selection.y_opt.count(1)} in-view + "
                    f"{item.gate_selection.y_opt.count(-1)} out-of-view frames, "
                    f"{gate.fit.method}, right on {100 * gate.opt.accuracy:.0f} %{gate_check}")
    printer(f"recognizers and their reports (report.md) in {out}")
    return tuple(item.recognizer_file for item in fitted)


def without_gates(paths: Sequence[Path], out: Path) -> tuple[tuple[Path, ...], bool]:
    """Gate-free copies of the recognizers in ``paths``, in ``out``; whether any has a gate."""
    from clip_state_recognition.core.recognizer_file import load_recognizers, save_recognizer
    from clip_state_recognition.usecases.gate_fitting import with_gate

    recognizers, errors = load_recognizers(list(paths))
    if errors:
        raise ClipStateError(str(errors[0]))
    out.mkdir(parents=True, exist_ok=True)
    for recognizer in recognizers:
        save_recognizer(with_gate(recognizer, None), out / f"{recognizer.name}.yaml")
    return (tuple(out / f"{recognizer.name}.yaml" for recognizer in recognizers),
            any(recognizer.gate is not None for recognizer in recognizers))


def format_comparison(runs: Sequence[LoopRun], names: Sequence[str]) -> str:
    """Per state, the accuracy (%) of every run, one column each, the mean at the bottom."""
    width = max([len("state"), *(len(name) for name in names)])
    widths = [max(len(run.key), 7) for run in runs]
    lines = [f"{'state':<{width}}  " + "  ".join(f"{run.key:>{w}}"
                                                 for run, w in zip(runs, widths))]
    means: list[list[float]] = [[] for _ in runs]
    for name in names:
        cells = []
        for index, (run, w) in enumerate(zip(runs, widths)):
            item = run.result.per_state.get(name)
            if item is None or item.accuracy is None:
                cells.append(f"{'-':>{w}}")
                continue
            means[index].append(item.accuracy)
            cells.append(f"{100 * item.accuracy:>{w - 1}.1f}%")
        lines.append(f"{name:<{width}}  " + "  ".join(cells))
    lines.append(f"{'mean':<{width}}  " + "  ".join(
        f"{100 * sum(values) / len(values):>{w - 1}.1f}%" if values else f"{'-':>{w}}"
        for values, w in zip(means, widths)))
    lines.append(f"{'changes':<{width}}  " + "  ".join(
        f"{published_changes(run.result, names):>{w}d}" for run, w in zip(runs, widths)))
    return "\n".join(lines)


def run_loop(config: DemoConfig, *, printer: Callable[[str], None] = print,
             fitted_dir: Path | None = None, fit_lap: int = FIT_LAP,
             check_lap: int = CHECK_LAP, compare_shipped: bool = True) -> list[LoopRun]:
    """Fit on lap ``fit_lap``, replay lap ``check_lap`` through the node with the filter off, on
    and with the gates (also with ``config.recognizers`` if ``compare_shipped``); one run each."""
    check_inputs(config)
    truth = load_labels(config.labels)
    start_s, stop_s = lap_window(truth, Path(config.bag), check_lap)
    build = config.build
    if build and SOURCE is not None:
        printer(f"building {PACKAGE} into {config.workspace} ...")
        build_workspace(Path(config.workspace), source=SOURCE)
        build = False
    out = fitted_dir or Path(tempfile.mkdtemp(prefix=f"{PACKAGE}_demo_fitted_"))
    fitted = fit_demo_recognizers(config, out, printer=printer, fit_lap=fit_lap)
    sets = [("fitted", f"fitted on lap {fit_lap + 1}", fitted)]
    if compare_shipped:
        sets.append(("shipped", f"shipped in {config.recognizer_paths[0]}",
                     config.recognizer_paths))
    plan: list[tuple[str, str, tuple[Path, ...], bool, bool]] = []
    for key, what, recognizers in sets:
        ungated, gates = without_gates(recognizers, out / "without_gates" / key)
        plan += [(key, what, ungated, False, False), (key, what, ungated, True, False)]
        if gates:
            plan.append((key, what, tuple(recognizers), False, True))
    runs: list[LoopRun] = []
    for key, what, recognizers, filtered, gated in plan:
        parameters = ((f"consecutive_frames:={CONSECUTIVE_FRAMES}",) if filtered else ())
        title = (f"recognizers {what}, {'with' if gated else 'without'} view gates, "
                 "stability filter "
                 f"{f'on (consecutive_frames {CONSECUTIVE_FRAMES})' if filtered else 'off'}")
        printer("")
        printer(f"== {len(runs) + 1}/{len(plan)}: lap {check_lap + 1} through the node, "
                f"{title} ==")
        run_config = replace(config, recognizers=tuple(recognizers), build=build,
                             node_parameters=(*config.node_parameters, *parameters),
                             start_s=start_s, stop_s=stop_s)
        result = run_demo(run_config, printer=printer)
        build = False
        printer(f"the node processed {len(result.frames)} of {result.bag_frames} lap-"
                f"{check_lap + 1} frames; accuracy of its published states against the "
                "ground truth (frames where the state is in view):")
        printer(format_accuracy_table(result.per_state))
        suffix = "+filter" if filtered else "+gate" if gated else ""
        runs.append(LoopRun(title, f"{key}{suffix}", result))
    return runs


def format_gate_comparison(plain: LoopRun, gated: LoopRun, names: Sequence[str]) -> str:
    """Per state, what the view gate changes between two runs of the same recognizers."""
    width = max([len("state"), *(len(name) for name in names)])
    header = (f"{'state':<{width}}  in-view right      changes out of view  changes in view  "
              "frames to right  gate right")
    lines = [header, f"{'':<{width}}  no gate   gate    no gate   gate       no gate   gate"
                     "     no gate  gate"]

    def percent(run: LoopRun, name: str) -> str:
        item = run.result.per_state.get(name)
        return "     -" if item is None or item.accuracy is None \
            else f"{100 * item.accuracy:5.1f}%"

    def worst(view: ViewScore | None) -> str:
        if view is None:
            return "-"
        return "never" if view.worst_frames_to_right is None else str(view.worst_frames_to_right)

    for name in names:
        before, after = plain.result.views.get(name), gated.result.views.get(name)
        gate = None if after is None or after.gate is None else after.gate.accuracy
        lines.append(
            f"{name:<{width}}  {percent(plain, name)}  {percent(gated, name)}   "
            f"{'-' if before is None else before.changes_out_of_view:>7}  "
            f"{'-' if after is None else after.changes_out_of_view:>5}      "
            f"{'-' if before is None else before.changes_in_view:>7}  "
            f"{'-' if after is None else after.changes_in_view:>5}     {worst(before):>7}  "
            f"{worst(after):>4}  {'-' if gate is None else f'{100 * gate:5.1f}%':>10}")
    return "\n".join(lines)


def gate_goal_misses(plain: LoopRun, gated: LoopRun, names: Sequence[str]) -> list[str]:
    """What keeps the gated run from the gate's goal, one phrase per state that misses."""
    misses = []
    for name in names:
        view = gated.result.views.get(name)
        before, after = plain.result.per_state.get(name), gated.result.per_state.get(name)
        if view is None or before is None or after is None:
            continue
        if view.changes_out_of_view:
            misses.append(f"{name}: {view.changes_out_of_view} changes out of view")
        if (after.accuracy or 0.0) < (before.accuracy or 0.0):
            misses.append(f"{name}: in-view accuracy below the run without the gate")
        worst = view.worst_frames_to_right
        if worst is None or worst > GATE_FRAMES_TO_RIGHT:
            misses.append(f"{name}: {'never' if worst is None else worst} frames to the "
                          "right value after coming into view")
    return misses


def summary_lines(runs: Sequence[LoopRun], names: Sequence[str], *, check_lap: int = CHECK_LAP
                  ) -> list[str]:
    """The closing summary: the comparison table, the goal, what the filter did."""
    lines = ["", f"lap {check_lap + 1}, through the live node: % of in-view frames right per "
             f"state (+filter: consecutive_frames {CONSECUTIVE_FRAMES})",
             format_comparison(runs, names)]
    fitted = runs[0].result.per_state
    missed = [name for name in names if name in fitted and (fitted[name].accuracy or 0.0) < GOAL]
    lines.append(f"goal (every state >= {100 * GOAL:.0f} % with the recognizers fitted on lap "
                 f"1, filter off): {'missed for ' + ', '.join(missed) if missed else 'met'}")
    by_key = {run.key: run for run in runs}
    for key, what in (("fitted", "fitted on lap 1, gates fitted on lap 1"),
                      ("shipped", "shipped (render-fitted), gates fitted on renders of the "
                                  "other scene families")):
        if key in by_key and f"{key}+gate" in by_key:
            plain, gated = by_key[key], by_key[f"{key}+gate"]
            lines += ["", f"lap {check_lap + 1}, through the live node, the view gate per "
                      f"state: recognizers {what} (filter off)",
                      format_gate_comparison(plain, gated, names)]
            if key == "fitted":
                misses = gate_goal_misses(plain, gated, names)
                lines.append(
                    "goal (every state: 0 changes out of view, in-view accuracy no lower than "
                    f"without the gate, right within {GATE_FRAMES_TO_RIGHT} frames of coming "
                    f"into view): {'missed: ' + '; '.join(misses) if misses else 'met'}")
    lines.append(
        f"the stability filter: a published state changes only after {CONSECUTIVE_FRAMES} frames "
        "in a row agree. On this patrol the in-view frames are clean, so in view it buys nothing "
        f"and costs up to {CONSECUTIVE_FRAMES - 1} frames at each change, also when a state comes "
        "into view still holding what it showed while the camera looked elsewhere. What it buys "
        "is fewer flips where the recognizers guess (out of view, between scenes): 'changes' "
        "counts every change of the labelled states the node published, in view or not.")
    return lines
