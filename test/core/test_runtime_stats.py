"""Frames lost in transport versus frames skipped while busy, in the ROS-free stats."""

from __future__ import annotations

import pytest

from clip_state_recognition.core.runtime_stats import RuntimeStats, SequenceGaps


def feed(stats: RuntimeStats, gaps: SequenceGaps, sequences: list[tuple[int, bool]],
         *, start: float = 0.0, period_s: float = 0.1) -> None:
    """Take the messages numbered ``sequences`` (``(number, waited)``) one period apart."""
    for index, (number, waited) in enumerate(sequences):
        stats.record_received(start + index * period_s, skipped=gaps.skipped(number),
                              waited=waited)


def test_gaps_while_waiting_are_transport_loss_and_gaps_while_busy_are_skips():
    stats, gaps = RuntimeStats(), SequenceGaps()
    # Idle consumer, best-effort camera: frames 3, 4 and 7 never arrived.
    feed(stats, gaps, [(1, True), (2, True), (5, True), (6, True), (8, True)])
    # Busy consumer: frame 12 was waiting when it came back; 9 to 11 were replaced.
    feed(stats, gaps, [(12, False), (13, True)], start=0.5)
    stats.record_dropped()  # a held frame replaced under the rate limit: busy too
    snapshot = stats.snapshot(0.7)
    assert snapshot.received == 13
    assert snapshot.lost_in_transport == 3
    assert snapshot.skipped_busy == 3 + 1
    assert snapshot.dropped == snapshot.lost_in_transport + snapshot.skipped_busy
    assert snapshot.recent_received == 13 and snapshot.recent_lost_in_transport == 3
    assert snapshot.recent_transport_loss == pytest.approx(3 / 13)


def test_the_recent_transport_loss_forgets_an_old_burst():
    stats, gaps = RuntimeStats(rate_window_s=5.0), SequenceGaps()
    feed(stats, gaps, [(1, True), (10, True)])  # 8 lost at 0.1 s
    feed(stats, gaps, [(number, True) for number in range(11, 31)], start=10.0)
    snapshot = stats.snapshot(12.0)
    assert snapshot.lost_in_transport == 8, "the total keeps them"
    assert snapshot.recent_lost_in_transport == 0
    assert snapshot.recent_received == 20 and snapshot.recent_transport_loss == 0.0


def test_no_frames_means_no_loss():
    snapshot = RuntimeStats().snapshot(3.0)
    assert snapshot.recent_transport_loss == 0.0
    assert snapshot.dropped == snapshot.skipped_busy == snapshot.lost_in_transport == 0


def test_a_fast_consumer_keeps_up_and_a_slow_one_does_not():
    from clip_state_recognition.core.runtime_stats import ConsumerPace

    pace = ConsumerPace(fraction=0.5)
    assert not pace.keeps_up(), "nothing measured yet"
    for index in range(10):  # 10 Hz camera, 5 ms per frame
        pace.arrived(index * 0.1)
        pace.finished(0.005)
    assert pace.interval_s == pytest.approx(0.1) and pace.keeps_up()
    pace.arrived(1.2, skipped=2)  # two frames missed since 0.9: still a 0.1 s interval
    assert pace.interval_s == pytest.approx(0.1)
    for _ in range(30):  # the model slows to 80 ms per frame
        pace.finished(0.08)
    assert not pace.keeps_up()
