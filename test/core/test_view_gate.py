"""View gates: a state is decided where its object is in view and held where it is not.

The rule lives in the core (``core/view_gate``, ``StateFilterBank.update_in_view``) and the
shared scoring step (``usecases/scoring.score_embeddings``); the node and ``evaluate --bag``
only publish or count what it returns.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from clip_state_recognition.bags.labels import parse_labels
from clip_state_recognition.core.bank import (
    RecognizerBank,
    StabilityConfig,
    StateFilterBank,
    ViewState,
    in_view_of,
)
from clip_state_recognition.core.recognizer_file import (
    Gate,
    ModelRef,
    Provenance,
    Recognizer,
)
from clip_state_recognition.usecases.scoring import results_table, score_embeddings
from clip_state_recognition.usecases.view_scoring import score_views

MODEL = ModelRef("ViT-B-32", "openai")
FITTED = Provenance(method="FISHER", fitted=True)
# Three orthogonal directions: the door open, the door closed, and "a door at all".
OPEN, CLOSED, DOOR = np.eye(3)


def door(*, gated: bool = True) -> Recognizer:
    gate = Gate.from_arrays(texts=["a door"], polarity=[1], weights=[1.0], threshold=0.3,
                            provenance=FITTED) if gated else None
    state = Recognizer.from_arrays(name="door_open", texts=["open", "closed"],
                                   polarity=[1, -1], weights=[1.0, -1.0], threshold=0.0,
                                   model=MODEL, provenance=FITTED)
    return dataclasses.replace(state, gate=gate)


def bank_of(*recognizers: Recognizer) -> RecognizerBank:
    return RecognizerBank(list(recognizers), {"open": OPEN, "closed": CLOSED, "a door": DOOR})


def frame(direction: np.ndarray, *, seen: bool) -> np.ndarray:
    vector = direction + (DOOR if seen else 0.0)
    return vector / np.linalg.norm(vector)


def test_no_gate_means_always_in_view_and_a_nan_margin() -> None:
    assert in_view_of(math.nan) and in_view_of(0.1) and not in_view_of(0.0)
    view = ViewState.of(math.nan, last_in_view_s=3.0)
    assert view.in_view and not view.gated and view.age_s(5.0) == 2.0


def test_the_bank_scores_states_and_gates_in_one_product() -> None:
    bank = bank_of(door())
    scores, gates = bank.evaluate_gated(np.array([frame(OPEN, seen=True),
                                                  frame(OPEN, seen=False)]))
    assert bank.gated == (True,)
    assert np.all(scores[:, 0] > 0) and gates[0, 0] > 0 > gates[1, 0]
    np.testing.assert_allclose(bank.evaluate_batch(np.array([frame(OPEN, seen=True)])),
                               scores[:1])
    _, none = bank_of(door(gated=False)).evaluate_gated(np.array([frame(OPEN, seen=True)]))
    assert math.isnan(none[0, 0])


def test_out_of_view_frames_hold_the_last_in_view_state_and_never_seen_is_none() -> None:
    bank = bank_of(door())
    filters = StateFilterBank()
    sequence = [frame(OPEN, seen=False), frame(OPEN, seen=True), frame(CLOSED, seen=False),
                frame(CLOSED, seen=True)]
    scored = score_embeddings(np.array(sequence), bank=bank, filters=filters,
                              times_s=[1.0, 2.0, 3.0, 4.0])
    assert [item.states[0] for item in scored] == [None, True, True, False]
    assert [item.views[0].in_view for item in scored] == [False, True, False, True]
    assert [item.views[0].last_in_view_s for item in scored] == [None, 2.0, 2.0, 4.0]
    # the per-frame decision is still reported, in view or not
    assert scored[2].results[0].state is False
    table = results_table(scored[2].results, scored[2].states, scored[2].views, now_s=3.5)
    assert table["door_open"]["state"] is True and table["door_open"]["in_view"] is False
    assert table["door_open"]["in_view_age_s"] == 1.5


def test_the_stability_filter_counts_in_view_frames_only() -> None:
    bank = bank_of(door())
    filters = StateFilterBank(StabilityConfig(consecutive_frames=2))
    sequence = [frame(OPEN, seen=True), frame(CLOSED, seen=True), frame(CLOSED, seen=False),
                frame(CLOSED, seen=False), frame(CLOSED, seen=True)]
    states = [item.states[0] for item in score_embeddings(np.array(sequence), bank=bank,
                                                          filters=filters,
                                                          times_s=range(5))]
    # two out-of-view frames in between do not make up the second vote
    assert states == [True, True, True, True, False]


def test_a_recognizer_without_a_gate_decides_every_frame_as_before() -> None:
    bank = bank_of(door(gated=False))
    sequence = [frame(OPEN, seen=False), frame(CLOSED, seen=False)]
    scored = score_embeddings(np.array(sequence), bank=bank, filters=StateFilterBank())
    assert [item.states[0] for item in scored] == [True, False]
    assert all(item.views[0].in_view and not item.views[0].gated for item in scored)


LABELS = parse_labels({"version": 1, "origin_ns": 0, "states": {"door_open": {
    "in_view": [[2.0, 4.0], [6.0, 8.0]], "holds": [[2.0, 4.0]]}}})


def test_view_scores_count_changes_in_and_out_of_view_and_frames_to_the_right_value() -> None:
    seconds = [1, 2, 3, 5, 6, 7, 9]
    states = [True, True, True, False, True, False, True]   # what a subscriber saw
    in_view = [False, True, True, False, True, True, False]
    frames = [(int(t * 1e9), {"door_open": state}, {"door_open": seen})
              for t, state, seen in zip(seconds, states, in_view)]
    score = score_views(frames, LABELS, names=["door_open"])["door_open"]
    assert score.gate is not None and score.gate.accuracy == 1.0
    assert (score.changes_in_view, score.changes_out_of_view) == (2, 2)
    # visit 1 right at once; visit 2 (door closed) right on its second frame
    assert score.frames_to_right == (0, 1) and score.worst_frames_to_right == 1
