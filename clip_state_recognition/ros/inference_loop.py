"""The inference thread of one camera: take a frame, score it, publish, answer ``~/recognize``.

A malformed frame is counted and logged (throttled), never fatal; a frame the encoder server
cannot take is dropped (nothing queues). Shutdown ends the loop.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from clip_state_recognition.core.image_decode import ImageFieldError
from clip_state_recognition.core.runtime_stats import RuntimeStats
from clip_state_recognition.errors import EncoderUnavailableError, ImageDecodeError
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import TAKE_TIMEOUT_S, Frame, FrameSource
from clip_state_recognition.ros.frame_waiters import FrameWaiters
from clip_state_recognition.ros.remote_encoder import RemoteEncoder
from clip_state_recognition.ros.state_publishers import StatePublishers
from clip_state_recognition.usecases.scoring import FramePipeline


def decode_fault(error: ImageDecodeError) -> tuple[str, str]:
    """The ``(field, fault)`` a bad frame is counted and throttled under."""
    if isinstance(error, ImageFieldError):
        return error.field, error.fault
    return "data", "invalid"


class InferenceLoop:
    """Scores the frames of one :class:`FrameSource` on the inference thread.

    Args:
        frames: the camera's frame source.
        topic: the camera topic, for log lines.
        current: returns the pipeline and the state publishers now in use (either ``None``
            while unconfigured or waiting for the encoder server).
        stats: the node's counters.
        waiters: the pending ``~/recognize`` calls.
        remote: the encoder server's state (connects while no pipeline runs).
        faults: the throttled fault log.
        context_ok: whether the ROS context still runs (a failure after shutdown ends the loop).
    """

    def __init__(self, frames: FrameSource, *, topic: str,
                 current: Callable[[], tuple[Any, StatePublishers | None]],
                 stats: RuntimeStats, waiters: FrameWaiters, remote: RemoteEncoder,
                 faults: FaultReporter, context_ok: Callable[[], bool]):
        self._frames = frames
        self._topic = topic
        self._current = current
        self._stats = stats
        self._waiters = waiters
        self._remote = remote
        self._faults = faults
        self._context_ok = context_ok

    def run(self, stopping: threading.Event) -> None:
        """Take and handle frames until ``stopping`` is set (the thread's target)."""
        report = self._faults.report
        while not stopping.is_set():
            if self._remote.enabled and self._current()[0] is None:
                self._remote.connect()
            try:
                frame = self._frames.next_frame(stopping)
            except Exception as error:  # noqa: BLE001 - reported; shutdown ends the loop
                if stopping.is_set() or not self._context_ok():
                    break
                report("take", f"taking a frame from {self._topic} failed: "
                       f"{type(error).__name__}: {error}", error=True)
                stopping.wait(TAKE_TIMEOUT_S)
                continue
            if frame is None:
                continue
            try:
                self.handle(frame)
            except Exception as error:  # noqa: BLE001 - one bad frame never stops the node
                if stopping.is_set() or not self._context_ok():
                    break
                self._stats.record_failed()
                report("processing", f"frame from {self._topic} failed in the "
                       f"model: {type(error).__name__}: {error}", error=True)

    def handle(self, frame: Frame) -> None:
        """Score one frame, publish its states and answer the waiting ``~/recognize`` calls."""
        pipeline, outputs = self._current()
        if not isinstance(pipeline, FramePipeline) or outputs is None:
            self._stats.record_dropped()
            return
        remote = self._remote
        if not remote.ready():
            self._stats.record_dropped()
            return
        try:
            processed = pipeline.process(frame.message, source=self._topic)
        except EncoderUnavailableError as error:
            remote.failed(error)
            self._stats.record_dropped()
            self._faults.report("encoder", f"frame dropped, encoder server unreachable: "
                                f"{remote.gate.describe()}")
            return
        except ImageDecodeError as error:
            field_name, fault = decode_fault(error)
            self._stats.record_bad(field_name)
            self._faults.report(f"bad:{field_name}/{fault}", f"bad image skipped: {error}")
            return
        remote.succeeded()
        outputs.publish(frame.message.header, processed)
        self._stats.record_processed(time.monotonic(), received_at=frame.received_at,
                                     compute_s=processed.compute_s,
                                     score_s=processed.score_s,
                                     results=processed.results, states=processed.states)
        self._waiters.answer(frame.sequence, frame.message.header, processed.results,
                             processed.states)
