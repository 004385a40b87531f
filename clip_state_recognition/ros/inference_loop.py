"""The inference thread: take a frame, score it, publish, answer ``~/recognize``.

:class:`FrameLoop` is the thread and its loop, shared with the several-camera
:class:`~clip_state_recognition.ros.camera_loop.CameraLoop`; :class:`InferenceLoop` scores the
frames of one camera. A malformed frame is counted and logged (throttled), never fatal; a
frame the encoder server cannot take is dropped (nothing queues). Shutdown ends the loop.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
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


WORKER_JOIN_S = 10.0
"""How long :meth:`FrameLoop.stop` waits for the inference thread to finish its frame."""


class FrameLoop(ABC):
    """The inference thread: take, handle, count and report failures, until stopped.

    Args:
        topic: the camera topic(s), for log lines.
        remote: the encoder server's state (connects while no pipeline runs).
        faults: the throttled fault log.
        context_ok: whether the ROS context still runs (a failure after shutdown ends the loop).
    """

    def __init__(self, *, topic: str, remote: RemoteEncoder, faults: FaultReporter,
                 context_ok: Callable[[], bool]):
        self._topic = topic
        self._remote = remote
        self._faults = faults
        self._context_ok = context_ok
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the inference thread (at activation)."""
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self.run, args=(self._stopping,),
                                        name="inference", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the inference thread; waits for its frame, up to :data:`WORKER_JOIN_S`."""
        self._stopping.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive() and threading.current_thread() is not thread:
            thread.join(timeout=WORKER_JOIN_S)

    @property
    @abstractmethod
    def sequence(self) -> int:
        """The last frame (or batch) taken: ``~/recognize`` answers with a later one."""

    @abstractmethod
    def running(self) -> bool:
        """Whether a pipeline is installed (else a remote encoder is connected first)."""

    @abstractmethod
    def take(self, stopping: threading.Event) -> Any:
        """The next frame or frames (empty or ``None``: nothing came within a moment)."""

    @abstractmethod
    def handle(self, taken: Any) -> None:
        """Score what :meth:`take` returned and publish it."""

    @abstractmethod
    def record_failed(self, taken: Any) -> None:
        """Count a failure of :meth:`handle` against the cameras concerned."""

    def run(self, stopping: threading.Event) -> None:
        """Take and handle frames until ``stopping`` is set (the thread's target)."""
        report = self._faults.report
        while not stopping.is_set():
            if self._remote.enabled and not self.running():
                self._remote.connect()
            try:
                taken = self.take(stopping)
            except Exception as error:  # reported; shutdown ends the loop
                if stopping.is_set() or not self._context_ok():
                    break
                report("take", f"taking frames from {self._topic} failed: "
                       f"{type(error).__name__}: {error}", error=True)
                stopping.wait(TAKE_TIMEOUT_S)
                continue
            if not taken:
                continue
            try:
                self.handle(taken)
            except Exception as error:  # one bad frame never stops the node
                if stopping.is_set() or not self._context_ok():
                    break
                self.record_failed(taken)
                report("processing", f"frames from {self._topic} failed in the model: "
                       f"{type(error).__name__}: {error}", error=True)


class InferenceLoop(FrameLoop):
    """Scores the frames of one :class:`FrameSource` on the inference thread.

    Args:
        frames: the camera's frame source.
        topic: the camera topic, for log lines.
        current: returns the pipeline and the state publishers now in use (either ``None``
            while unconfigured or waiting for the encoder server).
        stats: the node's counters.
        waiters: the pending ``~/recognize`` calls.
        remote, faults, context_ok: as for :class:`FrameLoop`.
    """

    def __init__(self, frames: FrameSource, *, topic: str,
                 current: Callable[[], tuple[Any, StatePublishers | None]],
                 stats: RuntimeStats, waiters: FrameWaiters, remote: RemoteEncoder,
                 faults: FaultReporter, context_ok: Callable[[], bool]):
        super().__init__(topic=topic, remote=remote, faults=faults, context_ok=context_ok)
        self._frames = frames
        self._current = current
        self._stats = stats
        self._waiters = waiters

    @property
    def sequence(self) -> int:
        return self._frames.sequence

    def running(self) -> bool:
        return self._current()[0] is not None

    def take(self, stopping: threading.Event) -> Frame | None:
        return self._frames.next_frame(stopping)

    def record_failed(self, taken: Frame) -> None:
        self._stats.record_failed()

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
                                     results=processed.results, states=processed.states,
                                     views=processed.views, reused=processed.reused)
        self._waiters.answer(frame.sequence, frame.message.header, processed.results,
                             processed.states, views=processed.views)
