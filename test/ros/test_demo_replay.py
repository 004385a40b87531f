"""The demo loop: the patrol bag replayed through the installed node over real DDS.

Asserts what ``make demo`` shows a user: recognizers fitted on lap 1 of the bag are right on at
least 90 % of every state's in-view frames of lap 2 replayed through the live node (and the
stability filter costs at most two changes' worth there while publishing fewer changes); with
their view gates (fitted on lap 1 too) no state changes while out of view, in-view accuracy
is no lower than without the gates and every state is right within two frames of coming into
view; with
the shipped recognizers on the whole bag, replayed once with ``hysteresis`` and
``consecutive_frames: 3`` set, the node's unfiltered decisions (published beside the filtered
states) are right on most frames where the state is in view, and the node publishes what the
offline bag evaluation (``clip-state evaluate --bag``) computes for the same frames, matched by
header stamp: its scores and raw states equal the offline ones without filters, and its
published states and in-view decisions (the shipped recognizers carry render-fitted gates)
equal the offline ones with the same filters, frame by frame.
"""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from clip_state_recognition.demo.config import CONSECUTIVE_FRAMES as DEMO_CONSECUTIVE_FRAMES
from clip_state_recognition.demo.config import CHECK_LAP, GATE_FRAMES_TO_RIGHT, GOAL, DemoConfig
from clip_state_recognition.demo.files import DEFAULT_LABELS, DEFAULT_RECOGNIZERS
from clip_state_recognition.demo.loop import gate_goal_misses, run_loop
from clip_state_recognition.demo.replay import run_demo
from clip_state_recognition.demo.table import published_changes
from clip_state_recognition.core.model_spec import ModelSpec

ACCURACY_BOUND = 0.6
"""Lowest accuracy accepted for any one state on the demo bag (the fixture model is weak on
the kitchen, see its MODEL_CARD.md; chance is about 0.5)."""
MEAN_ACCURACY_BOUND = 0.8
"""Lowest mean over the five states."""
MIN_SCORED_FRAMES = 10
SCORE_TOLERANCE = 1e-4
"""Batch and single-frame embeddings differ by float rounding only."""
HYSTERESIS = 0.02
CONSECUTIVE_FRAMES = 3
"""The stability filter set on the node and on the offline evaluation alike."""
STABLE_RATE = 1.0
"""Replay speed of the stabilised run: every frame must reach the node, since a dropped frame
changes the vote counts."""

LOOP_RATE = 2.0
"""Replay speed of the fit-on-lap-1, replay-lap-2 loop."""

FIXTURE = ModelSpec.fixture()
RECOGNIZERS = DEFAULT_RECOGNIZERS
# Slow: three whole-bag replays through the node, about 3.5 min on an AVX2-only 2-core VM;
# `make test-slow` (which .ci/run runs) keeps them.
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    FIXTURE.weights_path() is None or not any(RECOGNIZERS.glob("*.yaml")),
    reason="the fixture model or recognizers/fixture/ is missing (make fixture-model)")]


@pytest.fixture(scope="module")
def stable_demo_run(ros_install):
    """``make demo`` on the whole bag with the node's stability filters on. Its raw (unfiltered)
    states and scores are what a node without filters publishes, so one run serves both
    comparisons with the offline evaluation."""
    config = DemoConfig(recognizers=RECOGNIZERS, rate=STABLE_RATE, live=False,
                             build=False, workspace=ros_install.prefix.parents[1],
                             node_parameters=(f"hysteresis:={HYSTERESIS}",
                                              f"consecutive_frames:={CONSECUTIVE_FRAMES}"))
    return run_demo(config, printer=lambda line: None)


@pytest.fixture(scope="module")
def loop_runs(ros_install, tmp_path_factory):
    """``make demo``'s loop without the shipped comparison: fit on lap 1, replay lap 2 with
    the filter off, then on, then with the view gates."""
    config = DemoConfig(recognizers=RECOGNIZERS, rate=LOOP_RATE, live=False, build=False,
                             workspace=ros_install.prefix.parents[1])
    fitted = tmp_path_factory.mktemp("fitted")
    return fitted, run_loop(config, printer=lambda line: None, fitted_dir=fitted,
                                 compare_shipped=False)


@pytest.fixture(scope="module")
def stable_offline():
    from clip_state_recognition.core.bank import StabilityConfig

    from ros_support import evaluate_demo_bag

    return evaluate_demo_bag(stability=StabilityConfig(
        hysteresis=HYSTERESIS, consecutive_frames=CONSECUTIVE_FRAMES))


def _check_accuracy(per_state):
    assert set(per_state) == {"door_open", "light_on", "water_running", "display_on",
                              "kitchen_clean"}
    for name, accuracy in per_state.items():
        assert accuracy.frames >= MIN_SCORED_FRAMES, f"{name}: only {accuracy.frames} frames"
        assert accuracy.accuracy >= ACCURACY_BOUND, (
            f"{name}: {accuracy.correct}/{accuracy.frames} correct "
            f"(FP {accuracy.false_positives}, FN {accuracy.false_negatives})")
    mean = sum(item.accuracy for item in per_state.values()) / len(per_state)
    assert mean >= MEAN_ACCURACY_BOUND, f"mean accuracy {mean:.3f}"


def test_recognizers_fitted_on_lap_1_are_right_on_every_state_of_lap_2_through_the_node(
        loop_runs):
    from clip_state_recognition.bags.labels import load_labels

    fitted, runs = loop_runs
    truth = load_labels(DEFAULT_LABELS)
    assert [run.key for run in runs] == ["fitted", "fitted+filter", "fitted+gate"]
    for name in truth.names:
        assert (fitted / name / f"{name}.yaml").is_file()
        assert (fitted / name / "report.md").is_file()
    unfiltered = runs[0].result
    assert {truth.lap_at(unfiltered.bag_time_of_stamp[frame.stamp_ns])
            for frame in unfiltered.frames} == {CHECK_LAP}, "only lap 2 was replayed"
    assert set(unfiltered.per_state) == set(truth.names)
    for name, accuracy in unfiltered.per_state.items():
        assert accuracy.frames >= MIN_SCORED_FRAMES, f"{name}: only {accuracy.frames} frames"
        assert accuracy.accuracy >= GOAL, (
            f"{name}: {accuracy.correct}/{accuracy.frames} correct on lap 2 "
            f"(FP {accuracy.false_positives}, FN {accuracy.false_negatives})")


def test_the_filter_costs_at_most_two_changes_on_lap_2_and_publishes_fewer_changes(
        loop_runs):
    _, (unfiltered, filtered, _) = loop_runs
    names = list(unfiltered.result.per_state)
    for name in names:
        before, after = unfiltered.result.per_state[name], filtered.result.per_state[name]
        cost = 2 * (DEMO_CONSECUTIVE_FRAMES - 1) / after.frames
        assert after.accuracy >= before.accuracy - cost - 1e-9, name
    assert published_changes(filtered.result, names) < \
        published_changes(unfiltered.result, names)


def test_with_view_gates_no_state_changes_out_of_view_and_each_is_right_soon_in_view(
        loop_runs):
    _, (plain, _, gated) = loop_runs
    names = list(plain.result.per_state)
    assert sum(plain.result.views[name].changes_out_of_view for name in names) > 0, (
        "without gates the states flip out of view: the comparison is vacuous")
    for name in names:
        view = gated.result.views[name]
        assert view.gate is not None, f"{name}: no gate on the fitted recognizer"
        assert view.changes_out_of_view == 0, name
        assert gated.result.per_state[name].accuracy >= plain.result.per_state[name].accuracy
        assert view.frames_to_right and view.worst_frames_to_right is not None
        assert view.worst_frames_to_right <= GATE_FRAMES_TO_RIGHT, (name, view)
    assert gate_goal_misses(plain, gated, names) == []


def test_the_node_s_unfiltered_decisions_are_accurate_on_every_state(stable_demo_run):
    from clip_state_recognition.bags.labels import load_labels
    from clip_state_recognition.usecases.bag_evaluation import score_decisions

    run = stable_demo_run
    _check_accuracy(score_decisions(
        ((run.bag_time_of_stamp.get(frame.stamp_ns, frame.stamp_ns), frame.raw_states)
         for frame in run.frames), load_labels(DEFAULT_LABELS), names=list(run.per_state)))


def test_node_publishes_the_scores_and_raw_states_the_offline_evaluation_computes(
        stable_demo_run, torch_offline):
    by_stamp = {frame.stamp_ns: frame for frame in torch_offline.frames}
    assert len(by_stamp) == stable_demo_run.bag_frames
    compared = 0
    for published in stable_demo_run.frames:
        assert published.stamp_ns in by_stamp, "the node published a stamp not in the bag"
        expected = by_stamp[published.stamp_ns]
        for index, name in enumerate(torch_offline.names):
            score, threshold = expected.scores[index], torch_offline.thresholds[index]
            assert published.scores[name] == pytest.approx(score, abs=SCORE_TOLERANCE)
            if abs(score - threshold) > SCORE_TOLERANCE:
                assert published.raw_states[name] == expected.raw_states[index], (
                    f"{name} at stamp {published.stamp_ns}")
            compared += 1
    assert compared >= len(torch_offline.names) * MIN_SCORED_FRAMES


def test_offline_accuracy_on_the_whole_bag_meets_the_same_bounds(torch_offline):
    _check_accuracy(torch_offline.per_state)


def test_node_and_offline_evaluation_stabilise_every_frame_alike(stable_demo_run,
                                                                 stable_offline):
    """``consecutive_frames: 3`` and ``hysteresis`` on both sides: identical per-frame states."""
    offline_frames = stable_offline.frames
    held = sum(state != raw for frame in offline_frames
               for state, raw in zip(frame.states, frame.raw_states))
    assert held > 0, "the filters held no state on the demo bag: the comparison is vacuous"
    published_stamps = [frame.stamp_ns for frame in stable_demo_run.frames]
    assert published_stamps == [frame.stamp_ns for frame in offline_frames], (
        f"the node processed {len(published_stamps)} of {len(offline_frames)} frames, or out "
        "of order; every frame must reach it for the vote counts to match")
    gated = 0
    for published, expected in zip(stable_demo_run.frames, offline_frames):
        offline_states = dict(zip(stable_offline.names, expected.states))
        assert published.states == offline_states, f"stamp {published.stamp_ns}"
        offline_views = {name: in_view for name, in_view, margin in zip(
            stable_offline.names, expected.in_view, expected.gate_margins)
            if margin is not None}
        assert published.in_view == offline_views, f"stamp {published.stamp_ns}"
        gated += len(offline_views)
    assert gated > 0, "the shipped recognizers carry no gates: the comparison is vacuous"
    assert {name: item.correct for name, item in stable_demo_run.per_state.items()} == {
        name: item.correct for name, item in stable_offline.per_state.items()
        if name in stable_demo_run.per_state}
