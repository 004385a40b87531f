"""Frames from a labelled bag: the split rules, the spread, and the failures that exit 2."""

from __future__ import annotations

import numpy as np
import pytest

from clip_state_recognition.bags.labels import load_labels, parse_labels
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.usecases import bag_selection
from clip_state_recognition.usecases.bag_selection import (
    frame_id,
    parse_split,
    select_state_frames,
    split_of,
    spread_selection,
)


@pytest.fixture(scope="module")
def truth():
    from clip_state_recognition.demo.files import DEFAULT_LABELS

    return load_labels(DEFAULT_LABELS)


@pytest.fixture(scope="module")
def bag_times(truth):
    """A frame every 0.25 s over the demo patrol's 104 s (as the demo bag has)."""
    return [truth.origin_ns + index * 250_000_000 for index in range(416)]


def test_spread_selection_keeps_the_first_and_last_and_spaces_the_rest():
    candidates = np.arange(100, 124)
    assert spread_selection(candidates, 5).tolist() == [100, 106, 112, 117, 123]
    assert spread_selection(candidates[:3], 5).tolist() == [100, 101, 102]


def test_split_rules_parse_and_bad_ones_say_what_is_allowed():
    assert parse_split("lap").value == 1 and parse_split("lap:3").value == 3
    assert parse_split("blocks").value is None and parse_split("blocks:7.5").value == 7.5
    assert parse_split("time:35").value == 35 and parse_split("none").kind == "none"
    for text in ("random", "lap:0", "lap:1.5", "blocks:0", "time", "time:x"):
        with pytest.raises(DatasetError, match="--split"):
            parse_split(text)


@pytest.mark.parametrize("rule", ["lap", "lap:2", "blocks", "blocks:10", "time:50"])
def test_no_lap_block_or_side_of_the_time_is_split_between_opt_and_eval(truth, bag_times,
                                                                        rule):
    split = parse_split(rule)
    for name in truth.names:
        chosen = select_state_frames(bag_times, truth, name, rule=split, max_per_class=100)
        assert chosen.opt and chosen.eval, f"{name} {rule}: a side is empty"
        assert set(chosen.y_opt) == {1, -1}
        opt_seconds = [truth.seconds(bag_times[i]) for i in chosen.opt]
        eval_seconds = [truth.seconds(bag_times[i]) for i in chosen.eval]

        def group(seconds: float, rule: str = rule, name: str = name) -> int:
            if rule.startswith("lap"):
                return truth.lap_at(int(truth.origin_ns + seconds * 1e9))
            if rule == "blocks":
                return next(i for i, item in enumerate(truth.states[name].in_view)
                            if item.contains(seconds))
            if rule.startswith("blocks:"):
                return int(seconds // 10)
            return int(seconds >= 50)

        opt_groups = {group(t) for t in opt_seconds}
        eval_groups = {group(t) for t in eval_seconds}
        assert not opt_groups & eval_groups, f"{name} {rule}: {opt_groups} {eval_groups}"
        if rule.startswith("lap"):
            assert opt_groups == {split.value - 1}
        if rule == "time:50":
            assert max(opt_seconds) < 50 <= min(eval_seconds)


def test_max_per_class_spreads_the_frames_over_every_interval(truth, bag_times):
    chosen = select_state_frames(bag_times, truth, "light_on", rule=parse_split("lap:2"),
                                 max_per_class=4)
    assert chosen.y_opt.count(1) == 4 and chosen.y_opt.count(-1) == 4
    assert chosen.y_eval.count(1) == 4 and chosen.y_eval.count(-1) == 4
    eval_laps = {truth.lap_at(bag_times[i]) for i in chosen.eval}
    assert eval_laps == {0, 2}, "the check frames of laps 1 and 3 are both represented"
    assert all(truth.label("light_on", bag_times[i]) == label
               for i, label in zip(chosen.opt, chosen.y_opt))


def test_frame_ids_name_the_bag_time_exactly(truth):
    bag_time = truth.origin_ns + 12_250_000_000
    assert frame_id(bag_time, truth) == f"t0012.250s@{bag_time}"
    assert int(frame_id(bag_time, truth).rpartition("@")[2]) == bag_time


def test_labels_without_origin_ns_miss_the_bag_in_one_line_that_says_what_to_do(truth,
                                                                                 bag_times):
    document = truth.to_document()
    document.pop("origin_ns")
    no_origin = parse_labels(document, source="labels.yaml")
    with pytest.raises(DatasetError) as caught:
        select_state_frames(bag_times, no_origin, "light_on", rule=parse_split("lap"),
                            bag="patrol_bag")
    message = str(caught.value)
    assert "\n" not in message
    assert "state 'light_on' is in view on no frame" in message
    assert "the labels give none, so t = 0 is the Unix epoch" in message
    assert f"set origin_ns to the bag's start ({bag_times[0]})" in message


def test_rules_the_labels_cannot_serve_are_errors(truth, bag_times):
    document = truth.to_document()
    document.pop("laps")
    no_laps = parse_labels(document, source="labels.yaml")
    with pytest.raises(DatasetError, match="needs two or more 'laps'"):
        select_state_frames(bag_times, no_laps, "light_on", rule=parse_split("lap"))
    with pytest.raises(DatasetError, match="only 3 laps"):
        select_state_frames(bag_times, truth, "light_on", rule=parse_split("lap:4"))
    with pytest.raises(DatasetError, match="holds on no frame of before 8 s"):
        select_state_frames(bag_times, truth, "light_on", rule=parse_split("time:8"))
    with pytest.raises(DatasetError, match="no state 'door'"):
        select_state_frames(bag_times, truth, "door", rule=parse_split("lap"))


def test_split_of_leaves_frames_outside_every_lap_out(truth):
    after = truth.origin_ns + int(200e9)
    assert split_of(after, rule=parse_split("lap"), truth=truth, name="light_on") is None
    assert bag_selection.DEFAULT_SPLIT == "lap"
