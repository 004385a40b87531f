"""Which frames and prompts a view gate is fitted on (``usecases/gate_fitting``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from clip_state_recognition.bags.labels import parse_labels
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.usecases.bag_selection import parse_split
from clip_state_recognition.usecases.gate_fitting import (
    gate_prompts,
    select_gate_frames,
)

SPECS = sorted((Path(__file__).resolve().parents[2] / "recognizers" / "prompt_specs")
               .glob("*.yaml"))
NAMES = ["door_open", "light_on"]
# two laps of 10 s, one frame a second; the door in view 0-3 s of each lap
LABELS = parse_labels({"version": 1, "origin_ns": 0, "laps": [[0.0, 10.0], [10.0, 20.0]],
                       "states": {"door_open": {"in_view": [[0.0, 3.0], [10.0, 13.0]],
                                                "holds": [[0.0, 1.5]]},
                                  "light_on": {"holds": [[0.0, 20.0]]}}})
TIMES = [int(second * 1e9) for second in range(20)] + [int(25e9)]   # the last: after the laps


def test_gate_frames_are_in_view_against_out_of_view_by_lap_and_only_on_the_patrol() -> None:
    selection = select_gate_frames(TIMES, LABELS, "door_open", rule=parse_split("lap:1"),
                                   max_per_class=20)
    assert selection.name == "door_open_gate"
    assert selection.opt == tuple(range(10)) and selection.eval == tuple(range(10, 20))
    assert selection.y_opt == (1,) * 3 + (-1,) * 7   # in view [0, 3) s, either door state
    assert 20 not in selection.eval, "a frame outside every lap is not the patrol's"


def test_with_blocks_an_out_of_view_frame_goes_with_the_visit_before_it() -> None:
    selection = select_gate_frames(TIMES, LABELS, "door_open", rule=parse_split("blocks"),
                                   max_per_class=20)
    assert selection.opt == tuple(range(10)) and selection.eval == tuple(range(10, 20))


def test_a_state_always_in_view_has_no_gate_to_fit() -> None:
    with pytest.raises(DatasetError, match="always in view"):
        select_gate_frames(TIMES, LABELS, "light_on", rule=parse_split("lap:1"))


def test_gate_prompt_sources() -> None:
    texts, polarity = gate_prompts("door_open", spec_files=SPECS, names=NAMES, source="state")
    assert "an open door" in texts and "a closed door" in texts and set(polarity) == {1}
    texts, polarity = gate_prompts("door_open", spec_files=SPECS, names=NAMES,
                                   source="subject")
    assert texts[:2] == ["a door", "a photo of a door"] and set(polarity) == {1}
    texts, polarity = gate_prompts("door_open", spec_files=SPECS, names=NAMES,
                                   source="contrast")
    assert "a light" in texts and polarity[texts.index("a light")] == -1
    assert polarity[texts.index("a door")] == 1
    with pytest.raises(DatasetError, match="--gate-prompts"):
        gate_prompts("door_open", spec_files=SPECS, names=NAMES, source="nearby")
