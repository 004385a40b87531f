"""The inference thread of several cameras: every waiting frame in one forward pass.

Each camera is scored through its own stability filters and publishes to its own topics; a
bad frame is its camera's fault only; a batch the encoder server cannot take is dropped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from clip_state_recognition.errors import EncoderUnavailableError
from clip_state_recognition.ros.camera_inputs import CameraInput, take_batch
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.ros.frame_source import Frame
from clip_state_recognition.ros.frame_waiters import FrameWaiters
from clip_state_recognition.ros.inference_loop import FrameLoop, decode_fault
from clip_state_recognition.ros.remote_encoder import RemoteEncoder
from clip_state_recognition.usecases.cameras import CameraBatchPipeline


class CameraLoop(FrameLoop):
    """Scores the newest frames of several cameras together on the inference thread.

    Args:
        cameras: the cameras of ``image_topics``.
        topic: every camera topic, for log lines.
        current: returns the pipeline now in use (``None`` while unconfigured or waiting for
            the encoder server).
        waiters: the pending ``~/recognize`` calls (answered with the batch's first camera).
        remote, faults, context_ok: as for
            :class:`~clip_state_recognition.ros.inference_loop.FrameLoop`.
    """

    def __init__(self, cameras: Sequence[CameraInput], *, topic: str,
                 current: Callable[[], Any], waiters: FrameWaiters, remote: RemoteEncoder,
                 faults: FaultReporter, context_ok: Callable[[], bool]):
        super().__init__(topic=topic, remote=remote, faults=faults, context_ok=context_ok)
        self._cameras = tuple(cameras)
        self._current = current
        self._waiters = waiters
        self.batches = 0
        """Batches processed (``~/recognize`` waits for the next)."""

    @property
    def sequence(self) -> int:
        return self.batches

    def running(self) -> bool:
        return self._current() is not None

    def take(self, stopping: threading.Event) -> dict[str, Frame]:
        return take_batch(self._cameras, stopping)

    def record_failed(self, taken: dict[str, Frame]) -> None:
        for camera in self._cameras:
            if camera.camera in taken:
                camera.stats.record_failed()

    def handle(self, frames: dict[str, Frame]) -> None:
        """Decode, embed together, score per camera and publish each camera's states."""
        pipeline = self._current()
        if not isinstance(pipeline, CameraBatchPipeline):
            return
        cameras = {camera.camera: camera for camera in self._cameras}
        remote = self._remote
        if not remote.ready():
            for name in frames:
                cameras[name].stats.record_dropped()
            return
        try:
            batch = pipeline.process({name: frame.message for name, frame in frames.items()},
                                     sources={name: cameras[name].topic for name in frames})
        except EncoderUnavailableError as unavailable:
            remote.failed(unavailable)
            for name in frames:
                cameras[name].stats.record_dropped()
            self._faults.report("encoder", f"frames dropped, encoder server unreachable: "
                                f"{remote.gate.describe()}")
            return
        remote.succeeded()
        for name, error in batch.bad.items():
            field_name, fault = decode_fault(error)
            cameras[name].stats.record_bad(field_name)
            self._faults.report(f"bad:{name}:{field_name}/{fault}",
                                f"bad image skipped: {error}")
        if not batch.processed:
            return
        self.batches += 1
        for name, processed in batch.processed.items():
            camera, frame = cameras[name], frames[name]
            if camera.outputs is not None:
                camera.outputs.publish(frame.message.header, processed)
            camera.stats.record_processed(time.monotonic(), received_at=frame.received_at,
                                          compute_s=processed.compute_s,
                                          score_s=processed.score_s,
                                          results=processed.results, states=processed.states,
                                          views=processed.views,
                                          reused=processed.reused)
        name, processed = next(iter(batch.processed.items()))
        self._waiters.answer(self.batches, frames[name].message.header, processed.results,
                             processed.states, views=processed.views, camera=name)
