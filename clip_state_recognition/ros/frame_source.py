"""Where the node's inference thread gets its frames: newest image, right type, rate-limited.

:class:`FrameSource` owns the image subscription, a
:class:`~clip_state_recognition.ros.pulled_subscription.PulledSubscription` (history depth 1:
frames the model has no time for are never converted to Python), and hands out one
:class:`Frame` at a time:

* **following the topic's type**: unless ``compressed`` was set, an idle source looks every
  :data:`TOPIC_TYPE_CHECK_S` at what the topic's publishers advertise and re-subscribes as
  ``sensor_msgs/Image`` or ``CompressedImage`` to match;
* **counting**: every taken message and every one the publisher sent but the source never
  took (publication sequence gaps, while the topic has one publisher) go into the node's
  :class:`~clip_state_recognition.core.runtime_stats.RuntimeStats`;
* **the rate limit**: with ``max_rate_hz`` set, :meth:`FrameSource.next_frame` waits until
  the next frame may start; while it is held back for longer than :data:`RATE_PROBE_S`, it
  keeps looking at the topic (so stale-input diagnostics see the camera alive) and holds only
  the newest frame, counting the one it replaces as dropped.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image

from clip_state_recognition.core.runtime_stats import RuntimeStats, SequenceGaps
from clip_state_recognition.ros.pulled_subscription import PulledSubscription
from clip_state_recognition.usecases.scoring import RateLimiter

COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_TYPE = "sensor_msgs/msg/Image"
TAKE_TIMEOUT_S = 0.2
"""How long the inference thread waits for a frame before it checks for shutdown."""
RATE_PROBE_S = 0.5
"""While max_rate_hz holds frames back longer than this, the topic is looked at this often."""
TOPIC_TYPE_CHECK_S = 2.0
"""How often an idle source checks which message type its image topic carries."""


@dataclass
class Frame:
    """One image message taken from the topic.

    Attributes:
        sequence: 1 for the first frame taken, then counting up.
        message: The ``sensor_msgs/Image`` or ``CompressedImage``.
        received_at: ``time.monotonic()`` when the middleware received it.
    """

    sequence: int
    message: Any
    received_at: float


def image_qos(reliability: ReliabilityPolicy) -> QoSProfile:
    """The image subscription's QoS: keep-last 1, the sensor-data durability."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=reliability,
                      durability=qos_profile_sensor_data.durability)


def takes_compressed(topic: str, *, compressed: bool) -> bool:
    """Whether to subscribe CompressedImage first: when asked, or the topic ends so."""
    return compressed or topic.rstrip("/").endswith("/compressed")


def _age_s(received_ns: int | None) -> float:
    """Seconds since the middleware received a message (0 when it gave no time)."""
    if not received_ns:
        return 0.0
    return max(0.0, (time.time_ns() - received_ns) / 1e9)


class FrameSource:
    """The newest image of ``topic`` whenever the consumer asks (see the module docstring).

    Args:
        node: The node owning the subscription.
        topic: The image topic.
        reliability: The subscription's QoS reliability.
        compressed: The ``compressed`` parameter: take CompressedImage and never switch.
        stats: Where received and dropped frames are counted.
        limiter: The ``max_rate_hz`` limit (its rate may change at run time).
    """

    def __init__(self, node: Node, topic: str, *, reliability: ReliabilityPolicy,
                 compressed: bool, stats: RuntimeStats, limiter: RateLimiter):
        self._node = node
        self.topic = topic
        self._qos = image_qos(reliability)
        self._stats = stats
        self._limiter = limiter
        self._gaps = SequenceGaps()
        self.compressed = takes_compressed(topic, compressed=compressed)
        self._follow_type = not compressed
        self._type_checked_at = time.monotonic()
        self._held: Frame | None = None
        self.sequence = 0
        """The sequence number of the last frame taken (0 before the first)."""
        self._images = self._subscribe(self.compressed)

    @property
    def message_type(self) -> str:
        """The message type subscribed now."""
        return COMPRESSED_TYPE if self.compressed else RAW_TYPE

    def _subscribe(self, compressed: bool) -> PulledSubscription:
        message_type = CompressedImage if compressed else Image
        return PulledSubscription(self._node, message_type, self.topic, self._qos)

    def next_frame(self, stopping: threading.Event) -> Frame | None:
        """The next frame to process, as soon as the rate limit allows; ``None`` when none.

        Waits at most about :data:`TAKE_TIMEOUT_S` (or :data:`RATE_PROBE_S` while held back),
        so the caller can check for shutdown; returns ``None`` at once once ``stopping`` is
        set. The caller processes the frame it gets before asking again.
        """
        delay = self._limiter.delay(time.monotonic())
        if delay > RATE_PROBE_S:
            if not stopping.wait(RATE_PROBE_S):
                self._held = self._newer(self._held, self._take(0.0))
            return None
        if delay > 0 and stopping.wait(delay):
            return None
        frame = self._newer(self._held, self._take(
            0.0 if self._held is not None else TAKE_TIMEOUT_S))
        self._held = None
        if frame is not None:
            self._limiter.started(time.monotonic())
        return frame

    def _newer(self, held: Frame | None, taken: Frame | None) -> Frame | None:
        """``taken`` if there is one (``held`` is then dropped), else ``held``."""
        if taken is None:
            return held
        if held is not None:
            self._stats.record_dropped()
        return taken

    def _take(self, timeout_s: float) -> Frame | None:
        """Take the newest image (waiting up to ``timeout_s``), count what was skipped."""
        taken = self._images.take(timeout_s)
        now = time.monotonic()
        if taken is None:
            if self._follow_type and now - self._type_checked_at >= TOPIC_TYPE_CHECK_S:
                self._type_checked_at = now
                self._follow_topic_type()
            return None
        message, info = taken
        if self._images.publisher_count() == 1:
            skipped = self._gaps.skipped(info.get("publication_sequence_number"))
        else:
            self._gaps.reset()
            skipped = 0
        self.sequence += 1
        self._stats.record_received(now, skipped=skipped)
        return Frame(self.sequence, message, now - _age_s(info.get("received_timestamp")))

    def _follow_topic_type(self) -> None:
        """Switch between Image and CompressedImage to match what the topic carries."""
        if self._images.publisher_count() > 0:
            return
        types = {info.topic_type for info in self._node.get_publishers_info_by_topic(self.topic)}
        wanted = {COMPRESSED_TYPE: True, RAW_TYPE: False}
        if len(types) == 1 and (kind := next(iter(types))) in wanted \
                and wanted[kind] != self.compressed:
            self._images.destroy()
            self.compressed = wanted[kind]
            self._images = self._subscribe(self.compressed)
            self._node.get_logger().info(f"{self.topic} carries {kind}: subscribed to that type")
