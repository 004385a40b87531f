"""What a running recognizer reports about itself: rates, drops, faults, latency, last states
(thread-safe, ROS-free; times are ``time.monotonic()`` seconds)."""

from __future__ import annotations

import threading
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from clip_state_recognition.core.bank import StateResult, ViewState

RATE_WINDOW_S = 5.0
LATENCY_WINDOW = 200  # frames the latency percentiles are taken over


class RateMeter:
    """Events per second over a sliding window."""

    def __init__(self, window_s: float = RATE_WINDOW_S):
        self.window_s = window_s
        self._events: deque[tuple[float, int]] = deque()
        self._count = 0

    def record(self, now: float, count: int = 1) -> None:
        """Count ``count`` events at ``now``."""
        self._events.append((now, count))
        self._count += count
        self._trim(now)

    def total(self, now: float) -> int:
        """Events counted in the window ending at ``now``."""
        self._trim(now)
        return self._count

    def rate(self, now: float) -> float:
        """Events per second in the window ending at ``now`` (those after the first one)."""
        self._trim(now)
        if not self._events:
            return 0.0
        (first, first_count), (last, _) = self._events[0], self._events[-1]
        span = max(now - first, last - first)
        return (self._count - first_count) / span if span > 0 else 0.0

    def _trim(self, now: float) -> None:
        while self._events and self._events[0][0] < now - self.window_s:
            self._count -= self._events.popleft()[1]


class SequenceGaps:
    """Messages a publisher sent between two taken ones (while the topic has one publisher)."""

    UNSUPPORTED = 2**64 - 1
    """``RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED``."""

    def __init__(self) -> None:
        self._last: int | None = None

    def skipped(self, sequence: int | None) -> int:
        """Messages published since the previous ``sequence`` and never taken (0: unknown)."""
        if sequence is None or not 0 < sequence < self.UNSUPPORTED:
            self._last = None
            return 0
        previous, self._last = self._last, sequence
        return sequence - previous - 1 if previous is not None and sequence > previous else 0

    def reset(self) -> None:
        """Forget the last number (the publishers on the topic changed)."""
        self._last = None


class FaultThrottle:
    """Report each kind of fault at most once per period, counting the ones held back."""

    def __init__(self, period_s: float = 5.0):
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()

    def should_report(self, kind: str, now: float) -> tuple[bool, int]:
        """Whether to report a fault of ``kind`` now, and how many were held back before it."""
        last = self._last.get(kind)
        if last is not None and now - last < self.period_s:
            self._held[kind] += 1
            return False, 0
        self._last[kind] = now
        return True, self._held.pop(kind, 0)


@dataclass(frozen=True)
class RecognizerSnapshot:
    """The last decision of one recognizer (``state``: ``None`` while never in view)."""

    name: str
    state: bool | None
    raw_state: bool
    score: float
    threshold: float
    margin: float
    age_s: float
    in_view: bool = True
    gated: bool = False
    in_view_age_s: float | None = None
    gate_margin: float | None = None


@dataclass(frozen=True)
class StatsSnapshot:
    """A consistent copy of every counter (``dropped``: ``skipped_busy``, replaced by a newer frame
    while busy, plus ``lost_in_transport``, sequence gaps opened while idle; ``*_ms``: over recent
    frames, ``latency`` from receipt to publication, ``compute`` decode + embed + score)."""

    received: int
    processed: int
    dropped: int
    bad: int
    bad_by_field: dict[str, int]
    failed: int
    input_rate_hz: float
    processed_rate_hz: float
    latency_median_ms: float | None
    latency_p95_ms: float | None
    compute_median_ms: float | None
    score_median_ms: float | None
    last_input_age_s: float | None
    recognizers: tuple[RecognizerSnapshot, ...] = field(default=())
    skipped_busy: int = 0
    lost_in_transport: int = 0
    recent_received: int = 0
    recent_lost_in_transport: int = 0
    reused: int = 0

    @property
    def recent_transport_loss(self) -> float:
        """The fraction of the recent window's frames lost in transport (0 without frames)."""
        return (self.recent_lost_in_transport / self.recent_received
                if self.recent_received else 0.0)


class RuntimeStats:
    """Counters and recent history of one running recognizer (thread-safe)."""

    def __init__(self, *, rate_window_s: float = RATE_WINDOW_S,
                 latency_window: int = LATENCY_WINDOW):
        self._lock = threading.Lock()
        self._input = RateMeter(rate_window_s)
        self._lost = RateMeter(rate_window_s)
        self._output = RateMeter(rate_window_s)
        self._latencies: deque[float] = deque(maxlen=latency_window)
        self._compute: deque[float] = deque(maxlen=latency_window)
        self._score: deque[float] = deque(maxlen=latency_window)
        self._received = self._processed = self._reused = self._failed = 0
        self._skipped_busy = self._lost_in_transport = 0
        self._bad: Counter[str] = Counter()
        self._last_input: float | None = None
        self.last_processed: float | None = None
        """When the last frame was published (``record_processed``'s ``now``)."""
        self._last: dict[str, tuple[StateResult, bool | None, float, ViewState | None]] = {}

    def record_received(self, now: float, *, skipped: int = 0, waited: bool = False) -> None:
        """One message was taken, ``skipped`` before it never were: lost in transport if the
        consumer ``waited`` idle for it, else replaced while it was busy."""
        with self._lock:
            self._received += 1 + skipped
            if waited:
                self._lost_in_transport += skipped
                self._lost.record(now, skipped)
            else:
                self._skipped_busy += skipped
            self._last_input = now
            self._input.record(now, 1 + skipped)

    def record_dropped(self) -> None:
        """One taken message was replaced by a newer one before it was processed."""
        with self._lock:
            self._skipped_busy += 1

    def record_bad(self, fault_field: str) -> None:
        """One message could not be decoded because of ``fault_field``."""
        with self._lock:
            self._bad[fault_field] += 1

    def record_failed(self) -> None:
        """One frame decoded but the model or the bank failed on it."""
        with self._lock:
            self._failed += 1

    def record_processed(self, now: float, *, received_at: float, compute_s: float,
                         results: Sequence[StateResult], states: Sequence[bool | None],
                         views: Sequence[ViewState] | None = None, score_s: float = 0.0,
                         reused: bool = False) -> None:
        """One frame was published: its results, published states, views and timings."""
        with self._lock:
            self.last_processed = now
            self._processed += 1
            self._reused += int(reused)
            self._output.record(now)
            self._latencies.append(now - received_at)
            self._compute.append(compute_s)
            self._score.append(score_s)
            for index, (result, state) in enumerate(zip(results, states)):
                view = views[index] if views is not None else None
                self._last[result.name] = (result, state, now, view)

    def forget_recognizers_except(self, names: Sequence[str]) -> None:
        """Drop the last decisions of recognizers no longer loaded."""
        with self._lock:
            self._last = {name: last for name, last in self._last.items() if name in names}

    def snapshot(self, now: float) -> StatsSnapshot:
        """Every counter at ``now``."""
        with self._lock:
            latencies = np.array(self._latencies) * 1e3 if self._latencies else None
            recognizers = tuple(
                RecognizerSnapshot(
                    name=name, state=state, raw_state=result.state, score=result.score,
                    threshold=result.threshold, margin=result.margin, age_s=now - when,
                    in_view=True if view is None else view.in_view,
                    gated=view is not None and view.gated,
                    in_view_age_s=(now - when) if view is None else view.age_s(now),
                    gate_margin=None if view is None else view.gate_margin)
                for name, (result, state, when, view) in self._last.items())
            return StatsSnapshot(
                received=self._received, processed=self._processed, reused=self._reused,
                dropped=self._skipped_busy + self._lost_in_transport,
                bad=sum(self._bad.values()), bad_by_field=dict(self._bad), failed=self._failed,
                input_rate_hz=self._input.rate(now), processed_rate_hz=self._output.rate(now),
                latency_median_ms=_median_ms(self._latencies),
                latency_p95_ms=None if latencies is None else float(np.percentile(latencies, 95)),
                compute_median_ms=_median_ms(self._compute),
                score_median_ms=_median_ms(self._score),
                last_input_age_s=None if self._last_input is None else now - self._last_input,
                recognizers=recognizers, skipped_busy=self._skipped_busy,
                lost_in_transport=self._lost_in_transport, recent_received=self._input.total(now),
                recent_lost_in_transport=self._lost.total(now))


def _median_ms(seconds: deque[float]) -> float | None:
    return float(np.median(np.array(seconds) * 1e3)) if seconds else None


class ConsumerPace:
    """Whether a consumer keeps up: busy for less than ``fraction`` of the frame interval."""

    def __init__(self, *, fraction: float = 0.5, smoothing: float = 0.2):
        self.fraction = fraction
        self.smoothing = smoothing
        self.busy_s: float | None = None
        self.interval_s: float | None = None
        self._last_arrival: float | None = None

    def _average(self, old: float | None, new: float) -> float:
        return new if old is None else old + self.smoothing * (new - old)

    def arrived(self, received_at: float, *, skipped: int = 0) -> None:
        """A frame received at ``received_at``, ``skipped`` published since the previous."""
        if self._last_arrival is not None and received_at > self._last_arrival:
            self.interval_s = self._average(
                self.interval_s, (received_at - self._last_arrival) / (1 + skipped))
        self._last_arrival = received_at

    def finished(self, busy_s: float) -> None:
        """The consumer was busy ``busy_s`` with its last frame."""
        self.busy_s = self._average(self.busy_s, max(0.0, busy_s))

    def keeps_up(self) -> bool:
        """Whether the consumer is busy for less than ``fraction`` of a frame interval."""
        return (self.busy_s is not None and self.interval_s is not None
                and self.busy_s < self.fraction * self.interval_s)
