"""The inference thread: take the cameras' newest frames, score them in one pass, publish.

One loop for one camera or several: :class:`InferenceLoop` waits on every camera at once
(:func:`~clip_state_recognition.ros.frame_source.take_frames`), embeds what it took in one
forward pass, publishes each camera's states on its own topics and answers ``~/recognize``.
A malformed frame is counted on its camera and logged (throttled), never fatal; frames the
encoder cannot take now (:class:`~clip_state_recognition.errors.EncoderUnavailableError`, an
encoder server down) are dropped, nothing queues. Shutdown ends the loop.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

from clip_state_recognition.core.image_decode import ImageFieldError
from clip_state_recognition.errors import EncoderUnavailableError, ImageDecodeError
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import (
    TAKE_TIMEOUT_S,
    Frame,
    FrameSource,
    take_frames,
)
from clip_state_recognition.ros.state_publishers import FrameWaiters, StatePublishers
from clip_state_recognition.usecases.scoring import FramePipeline


def decode_fault(error: ImageDecodeError) -> tuple[str, str]:
    """The ``(field, fault)`` a bad frame is counted and throttled under."""
    if isinstance(error, ImageFieldError):
        return error.field, error.fault
    return "data", "invalid"


WORKER_JOIN_S = 10.0
"""How long :meth:`InferenceLoop.stop` waits for the inference thread to finish its frames."""


class InferenceLoop:
    """Takes, scores and publishes the cameras' frames on the inference thread until stopped.

    Args:
        sources: the cameras.
        current: returns the pipeline and the state publishers now in use (either ``None``
            while unconfigured or waiting for the encoder server); called once per turn of
            the loop, on the inference thread.
        waiters: the pending ``~/recognize`` calls (answered with a batch's first camera).
        faults: the throttled fault log.
        context_ok: whether the ROS context still runs (a failure after shutdown ends the loop).
    """

    def __init__(self, sources: Sequence[FrameSource], *,
                 current: Callable[[], tuple[FramePipeline | None, StatePublishers | None]],
                 waiters: FrameWaiters, faults: FaultReporter, context_ok: Callable[[], bool]):
        self._sources = {source.camera: source for source in sources}
        self._topic = ", ".join(source.topic for source in sources)
        self._current = current
        self._waiters = waiters
        self._faults = faults
        self._context_ok = context_ok
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.sequence = 0
        """Batches of frames taken: ``~/recognize`` answers with a later one."""

    def start(self) -> None:
        """Start the inference thread (at activation)."""
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self.run, args=(self._stopping,),
                                        name="inference", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the inference thread; waits for its frames, up to :data:`WORKER_JOIN_S`."""
        self._stopping.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive() and threading.current_thread() is not thread:
            thread.join(timeout=WORKER_JOIN_S)

    def run(self, stopping: threading.Event) -> None:
        """Take and handle frames until ``stopping`` is set (the thread's target)."""
        report = self._faults.report
        while not stopping.is_set():
            try:
                frames = take_frames(list(self._sources.values()), stopping)
            except Exception as error:  # reported; shutdown ends the loop
                if stopping.is_set() or not self._context_ok():
                    break
                report("take", f"taking frames from {self._topic} failed: "
                       f"{type(error).__name__}: {error}", error=True)
                stopping.wait(TAKE_TIMEOUT_S)
                continue
            pipeline, outputs = self._current()
            if not frames:
                continue
            self.sequence += 1
            try:
                self.handle(self.sequence, frames, pipeline=pipeline, outputs=outputs)
            except Exception as error:  # one bad frame never stops the node
                if stopping.is_set() or not self._context_ok():
                    break
                for camera in frames:
                    self._sources[camera].stats.record_failed()
                report("processing", f"frames from {self._topic} failed in the model: "
                       f"{type(error).__name__}: {error}", error=True)

    def _drop(self, frames: dict[str, Frame]) -> None:
        for camera in frames:
            self._sources[camera].stats.record_dropped()

    def handle(self, sequence: int, frames: dict[str, Frame], *,
               pipeline: FramePipeline | None, outputs: StatePublishers | None) -> None:
        """Decode, embed together, score per camera, publish, answer ``~/recognize``."""
        if pipeline is None or outputs is None:
            self._drop(frames)
            return
        sources = self._sources
        try:
            batch = pipeline.process({camera: frame.message for camera, frame in frames.items()},
                                     sources={camera: sources[camera].topic for camera in frames})
        except EncoderUnavailableError as error:
            self._drop(frames)
            self._faults.report("encoder", f"frames dropped: {error}")
            return
        for camera, bad in batch.bad.items():
            field_name, fault = decode_fault(bad)
            sources[camera].stats.record_bad(field_name)
            self._faults.report(f"bad:{camera}:{field_name}/{fault}",
                                f"bad image skipped: {bad}")
        for camera, processed in batch.processed.items():
            frame = frames[camera]
            outputs.publish(camera, frame.message.header, processed)
            sources[camera].stats.record_processed(
                time.monotonic(), received_at=frame.received_at, compute_s=processed.compute_s,
                score_s=processed.score_s, results=processed.results, states=processed.states,
                views=processed.views, reused=processed.reused)
        if batch.processed:
            camera, processed = next(iter(batch.processed.items()))
            self._waiters.answer(sequence, frames[camera].message.header, processed.results,
                                 processed.states, views=processed.views,
                                 camera=camera or None)
