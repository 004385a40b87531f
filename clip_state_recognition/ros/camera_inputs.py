"""The cameras of a multi-camera node (``image_topics``): one source, counters, outputs each.

Each :class:`CameraInput` has its own
:class:`~clip_state_recognition.ros.frame_source.FrameSource` (newest frame, type and
reliability followed, its own ``max_rate_hz`` slot), its own
:class:`~clip_state_recognition.core.runtime_stats.RuntimeStats` (rates, dropped, bad, stale
in ``/diagnostics``) and, once configured, its own
:class:`~clip_state_recognition.ros.state_publishers.StatePublishers` on
``<state_prefix>/<camera>/<name>``. :func:`take_batch` is what the inference thread waits
on: the newest frame of every camera that has one, as soon as one camera has.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy

from clip_state_recognition.core.runtime_stats import RuntimeStats
from clip_state_recognition.ros.diagnostics import CameraReport
from clip_state_recognition.ros.frame_source import TAKE_TIMEOUT_S, Frame, FrameSource
from clip_state_recognition.ros.pulled_subscription import wait_for_any
from clip_state_recognition.ros.state_publishers import StatePublishers
from clip_state_recognition.usecases.cameras import CameraTopic
from clip_state_recognition.usecases.scoring import RateLimiter


@dataclass
class CameraInput:
    """One camera of the node.

    Attributes:
        camera: Its name (``<state_prefix>/<camera>/<name>``).
        topic: Its resolved image topic.
        frames: Where its frames come from.
        stats: Its counters (``/diagnostics``).
        limiter: Its ``max_rate_hz`` slot.
        outputs: Its state publishers, while configured.
    """

    camera: str
    topic: str
    frames: FrameSource
    stats: RuntimeStats
    limiter: RateLimiter
    outputs: StatePublishers | None = field(default=None)


def camera_inputs(node: Node, cameras: Sequence[CameraTopic], *,
                  reliability: ReliabilityPolicy, compressed: bool, max_rate_hz: float
                  ) -> tuple[CameraInput, ...]:
    """One :class:`CameraInput` per camera (subscribed only once their sources open)."""
    inputs: list[CameraInput] = []
    for camera in cameras:
        topic = node.resolve_topic_name(camera.topic)
        stats, limiter = RuntimeStats(), RateLimiter(max_rate_hz)
        inputs.append(CameraInput(
            camera=camera.camera, topic=topic, stats=stats, limiter=limiter,
            frames=FrameSource(node, topic, reliability=reliability, compressed=compressed,
                               stats=stats, limiter=limiter)))
    return tuple(inputs)


def take_batch(inputs: Sequence[CameraInput], stopping: threading.Event
               ) -> dict[str, Frame]:
    """The newest frame of every camera that has one; waits until one has (or a moment).

    Waits at most about :data:`~clip_state_recognition.ros.frame_source.TAKE_TIMEOUT_S`
    (less while a camera's rate limit holds a frame back), so the caller can check for
    shutdown; empty when nothing came. Frames the consumer had no time for were replaced by
    newer ones in each camera's source, counted there as dropped.
    """
    frames = _poll(inputs, stopping)
    if frames or stopping.is_set():
        return frames
    now = time.monotonic()
    timeout = min([TAKE_TIMEOUT_S] + [item.limiter.delay(now) for item in inputs
                                      if item.frames.waiting])
    subscriptions = [item.frames.subscription for item in inputs]
    open_ones = [subscription for subscription in subscriptions if subscription is not None]
    if not open_ones:
        stopping.wait(timeout)
        return {}
    wait_for_any(open_ones, max(timeout, 0.001))
    return _poll(inputs, stopping, idle=True)


def _poll(inputs: Sequence[CameraInput], stopping: threading.Event, *, idle: bool = False
          ) -> dict[str, Frame]:
    """Each camera's frame, if one is there; ``idle``: every camera was found empty before."""
    frames: dict[str, Frame] = {}
    for item in inputs:
        frame = item.frames.next_frame(stopping, wait=False, idle=idle)
        if frame is not None:
            frames[item.camera] = frame
    return frames


def open_outputs(node: Node, inputs: Sequence[CameraInput], *, prefix: str,
                 publish_scores: bool) -> StatePublishers:
    """Give every camera its ``<prefix>/<camera>/<name>`` publishers; the shared ``~/states``.

    Returns:
        The node's publishers: no state topics of their own, only the ``~/states`` every
        camera publishes to.
    """
    shared = StatePublishers(node, prefix=prefix, publish_scores=False)
    for camera in inputs:
        camera.outputs = StatePublishers(
            node, prefix=f"{prefix}/{camera.camera}", publish_scores=publish_scores,
            camera=camera.camera, aggregate=shared.aggregate)
    return shared


def keep_recognizers(inputs: Sequence[CameraInput], names: Sequence[str], *,
                     gated: Collection[str] = ()) -> None:
    """After a (re)load: every camera publishes and counts exactly the recognizers ``names``
    (with ``in_view`` for those in ``gated``)."""
    for camera in inputs:
        if camera.outputs is not None:
            camera.outputs.keep(names, gated=gated)
        camera.stats.forget_recognizers_except(names)


def close_outputs(inputs: Sequence[CameraInput]) -> None:
    """Destroy every camera's state publishers and forget its recognizers (cleanup)."""
    for camera in inputs:
        if camera.outputs is not None:
            camera.outputs.destroy()
        camera.outputs = None
        camera.stats.forget_recognizers_except(())


def camera_reports(inputs: Sequence[CameraInput], now: float) -> list[CameraReport]:
    """Every camera's input, counters and subscription now, for ``/diagnostics``."""
    return [CameraReport(camera=camera.camera, topic=camera.topic,
                         snapshot=camera.stats.snapshot(now),
                         message_type=camera.frames.message_type,
                         reliability=camera.frames.reliability) for camera in inputs]
