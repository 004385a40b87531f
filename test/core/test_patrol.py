"""The demo patrol: its ground truth describes exactly the frames it renders."""

from __future__ import annotations

from clip_state_recognition.fixture import patrol
from clip_state_recognition.bags.labels import load_labels


def test_ground_truth_matches_every_frame_and_each_state_changes():
    truth = patrol.patrol_ground_truth()
    frames = list(patrol.patrol_frames(width=64, height=48))
    assert len(frames) == len(patrol.ROUTE) * 24 + (len(patrol.ROUTE) - 1) * 4
    seen: dict[str, set[bool]] = {scene.state: set() for scene in patrol.SCENES}
    for frame in frames:
        labels = truth.labels_at(frame.timestamp_ns)
        for index, scene in enumerate(patrol.SCENES):
            if frame.scene == index:
                assert labels[scene.state] == (1 if frame.state else -1)
                seen[scene.state].add(bool(frame.state))
            else:
                assert labels[scene.state] is None, "a state is labelled while out of view"
    assert all(values == {True, False} for values in seen.values()), seen


def test_every_lap_shows_every_state_both_ways_and_the_laps_cover_the_bag():
    truth = patrol.patrol_ground_truth()
    frames = list(patrol.patrol_frames(width=64, height=48))
    assert len(truth.laps) == len(patrol.LAPS) == 3
    assert truth.laps[0].start == 0.0
    assert all(before.end == after.start for before, after in zip(truth.laps, truth.laps[1:]))
    shown: dict[tuple[int, str], set[int]] = {}
    for frame in frames:
        lap = truth.lap_at(frame.timestamp_ns)
        assert lap is not None, f"frame at {truth.seconds(frame.timestamp_ns)} s is in no lap"
        for name, label in truth.labels_at(frame.timestamp_ns).items():
            if label is not None:
                shown.setdefault((lap, name), set()).add(label)
    for lap in range(len(truth.laps)):
        for scene in patrol.SCENES:
            assert shown.get((lap, scene.state)) == {1, -1}, (lap, scene.state)
    last = frames[-1].timestamp_ns
    assert truth.lap_at(last) == len(truth.laps) - 1
    assert truth.lap_at(last + 10**9 // int(patrol.RATE_HZ)) is None


def test_patrol_is_deterministic_and_the_camera_sways():
    first = [frame.image for frame in patrol.patrol_frames(width=64, height=48)][:30]
    again = [frame.image for frame in patrol.patrol_frames(width=64, height=48)][:30]
    assert all((a == b).all() for a, b in zip(first, again))
    assert any((first[0] != frame).any() for frame in first[1:24])  # the camera sways


def test_committed_labels_are_the_generators():
    from clip_state_recognition.demo import DEFAULT_LABELS

    committed = load_labels(DEFAULT_LABELS)
    assert committed.states == patrol.patrol_ground_truth().states
    assert committed.laps == patrol.patrol_ground_truth().laps
    assert committed.origin_ns == patrol.ORIGIN_NS
    assert f"origin_ns: {patrol.ORIGIN_NS}" in DEFAULT_LABELS.read_text()
