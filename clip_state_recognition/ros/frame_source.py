"""Where the node's inference thread gets its frames: newest image, right type, rate-limited
(a :class:`FrameSource` per camera; a :class:`PulledSubscription` no executor runs, so frames
the model has no time for are never converted to Python)."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from clip_state_recognition.core.image_decode import read_serialized_image
from clip_state_recognition.core.runtime_stats import ConsumerPace, RuntimeStats, SequenceGaps
from clip_state_recognition.usecases.scoring import RateLimiter

COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_TYPE = "sensor_msgs/msg/Image"
IMAGE_QUEUE_DEPTH = 2  # the newest frame and one behind it, for a consumer that catches up
TAKE_TIMEOUT_S = 0.2
RATE_PROBE_S = 0.5  # while max_rate_hz holds frames back, the topic is looked at this often
TOPIC_TYPE_CHECK_S = 2.0  # how often the topic's type (when idle) and reliability are checked
RELIABILITY_NAMES = {ReliabilityPolicy.RELIABLE: "reliable",
                     ReliabilityPolicy.BEST_EFFORT: "best_effort"}


@dataclass
class Frame:
    """One image message taken from the topic (``received_at``: monotonic receive time)."""

    message: Any
    received_at: float


class NeverExecutedGroup(CallbackGroup):
    """A callback group no executor runs: the owner of its entities takes from them itself."""

    def can_execute(self, entity: Any) -> bool:
        """Never: executors leave this group's entities out of their wait sets."""
        return False

    def beginning_execution(self, entity: Any) -> bool:
        """Never starts a callback."""
        return False

    def ending_execution(self, entity: Any) -> None:
        """Nothing to release."""


def _ignore(message: Any) -> None:
    """The callback rclpy requires; never called."""


class PulledSubscription:
    """Subscribe ``topic``; :meth:`take` returns its messages on demand (``serialized``: bytes)."""

    def __init__(self, node: Node, message_type: Any, topic: str, qos: QoSProfile, *,
                 serialized: bool = False):
        self._node = node
        self.message_type = message_type
        self._serialized = serialized
        self.subscription = node.create_subscription(
            message_type, topic, _ignore, qos, callback_group=NeverExecutedGroup())
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)

    def take(self, timeout_s: float) -> tuple[Any, dict[str, Any]] | None:
        """The oldest message still kept and its info dict, waiting up to ``timeout_s``."""
        handle = self.subscription.handle
        with handle:
            taken = handle.take_message(self.message_type, self._serialized)
            if taken is not None:
                return taken
            self._wait_set.clear_entities()
            self._wait_set.add_subscription(handle)
            self._wait_set.wait(int(timeout_s * 1e9))
            if handle.pointer not in self._wait_set.get_ready_entities("subscription"):
                return None
            return handle.take_message(self.message_type, self._serialized)

    def publisher_count(self) -> int:
        """How many publishers the subscription is matched with."""
        return self.subscription.get_publisher_count()

    def destroy(self) -> None:
        """Destroy the subscription (the caller must not be inside :meth:`take`)."""
        self._node.destroy_subscription(self.subscription)


def _header(sec: int, nanosec: int, frame_id: str) -> Header:
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def serialized_image(raw: bytes) -> Any:
    """A serialized ``sensor_msgs/Image`` viewed in place, else deserialized by rclpy."""
    image = read_serialized_image(raw, _header)
    return image if image is not None else deserialize_message(raw, Image)


def wait_for_any(subscriptions: Sequence[PulledSubscription], timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` until one of ``subscriptions`` has a message; whether one has."""
    if not subscriptions:
        return False
    context = subscriptions[0]._node.context  # same node for every camera
    wait_set = _rclpy.WaitSet(len(subscriptions), 0, 0, 0, 0, 0, context.handle)
    with ExitStack() as handles:
        for subscription in subscriptions:
            handles.enter_context(subscription.subscription.handle)
            wait_set.add_subscription(subscription.subscription.handle)
        wait_set.wait(int(timeout_s * 1e9))
        return bool(wait_set.get_ready_entities("subscription"))


def image_qos(reliability: ReliabilityPolicy) -> QoSProfile:
    """The image subscription's QoS: keep-last :data:`IMAGE_QUEUE_DEPTH`, volatile."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMAGE_QUEUE_DEPTH,
                      reliability=reliability, durability=qos_profile_sensor_data.durability)


def takes_compressed(topic: str, *, compressed: bool) -> bool:
    """Whether to subscribe CompressedImage first: when asked, or the topic ends so."""
    return compressed or topic.rstrip("/").endswith("/compressed")


def wanted_reliability(publishers: list[ReliabilityPolicy]) -> ReliabilityPolicy | None:
    """What ``best_available`` resolves to for these publishers (``None``: no publisher)."""
    if not publishers:
        return None
    return (ReliabilityPolicy.RELIABLE if all(
        policy == ReliabilityPolicy.RELIABLE for policy in publishers)
        else ReliabilityPolicy.BEST_EFFORT)


def _age_s(received_ns: int | None) -> float:
    if not received_ns:
        return 0.0
    return max(0.0, (time.time_ns() - received_ns) / 1e9)


class FrameSource:
    """One camera (``""``: the one of ``image_topic``): hands out every queued frame while the
    consumer keeps up, else the newest; follows the topic's type and (``best_available``) the
    publishers' reliability; counts frames skipped while busy or lost in transport."""

    def __init__(self, node: Node, *, camera: str, topic: str, reliability: ReliabilityPolicy,
                 compressed: bool, max_rate_hz: float):
        self._node = node
        self.camera = camera
        self.topic = topic
        self._follow_reliability = reliability == ReliabilityPolicy.BEST_AVAILABLE
        self._qos = image_qos(reliability)
        self.reliability = "" if self._follow_reliability else RELIABILITY_NAMES.get(
            reliability, str(reliability))  # resolved; "" until known
        self.stats = RuntimeStats()
        self.limiter = RateLimiter(max_rate_hz)
        self._gaps = SequenceGaps()
        self.compressed = takes_compressed(topic, compressed=compressed)
        self._follow_type = not compressed
        self._checked_at = self._looked_at = time.monotonic()
        self._held: Frame | None = None
        self._pace = ConsumerPace()
        self._handed_at: float | None = None
        self._images: PulledSubscription | None = None

    def open(self) -> None:
        """Subscribe the topic."""
        if self._images is None:
            self._gaps.reset()
            self._held = None
            self._images = self._subscribe(self.compressed)

    def close(self) -> None:
        """Destroy the subscription (the consumer must be stopped first)."""
        images, self._images = self._images, None
        self._held = None
        if self._follow_reliability:
            self.reliability = ""
        if images is not None:
            images.destroy()

    @property
    def message_type(self) -> str:
        """The message type subscribed now."""
        return COMPRESSED_TYPE if self.compressed else RAW_TYPE

    def _subscribe(self, compressed: bool) -> PulledSubscription:
        message_type = CompressedImage if compressed else Image
        self._checked_at = time.monotonic()
        return PulledSubscription(self._node, message_type, self.topic, self._qos,
                                  serialized=not compressed)

    def next_frame(self, stopping: threading.Event, *, idle: bool = False) -> Frame | None:
        """The newest frame already there, if the rate limit allows; never waits (``idle``: the
        consumer waited for it, so missing frames were lost in transport)."""
        if self._handed_at is not None:
            self._pace.finished(time.monotonic() - self._handed_at)
            self._handed_at = None
        if self._images is None or stopping.is_set():
            return None
        now = time.monotonic()
        if self.limiter.delay(now) > 0:
            if now - self._looked_at >= RATE_PROBE_S:
                self._held = self._newer(self._held, self._take(idle=idle))
            return None
        frame = self._newer(self._held, self._take(idle=idle))
        self._held = None
        if frame is not None:
            self._handed_at = time.monotonic()
            self.limiter.started(self._handed_at)
        return frame

    def sleep_s(self, now: float) -> float | None:
        """How long the consumer may sleep before looking again (``None``: not held back)."""
        delay = self.limiter.delay(now)
        if delay <= 0:
            return None
        return max(0.0, min(delay, self._looked_at + RATE_PROBE_S - now))

    @property
    def subscription(self) -> PulledSubscription | None:
        """The image subscription while open."""
        return self._images

    def _newer(self, held: Frame | None, taken: Frame | None) -> Frame | None:
        if taken is None:
            return held
        if held is not None:
            self.stats.record_dropped()
        return taken

    def _take(self, *, idle: bool) -> Frame | None:
        images = self._images
        if images is None:
            return None
        taken = images.take(0.0)
        now = self._looked_at = time.monotonic()
        if now - self._checked_at >= TOPIC_TYPE_CHECK_S:
            self._checked_at = now
            if taken is None and self._follow_type:
                self._follow_topic_type()
            if self._follow_reliability:
                self._follow_publishers_reliability()
        if taken is None:
            return None
        frame = self._frame(images, taken, now, waited=idle)
        catch_up = self.limiter.max_rate_hz <= 0 and self._pace.keeps_up()
        while not catch_up and (newer := images.take(0.0)) is not None:
            self.stats.record_dropped()
            frame = self._frame(images, newer, time.monotonic(), waited=False)
        return frame

    def _frame(self, images: PulledSubscription, taken: tuple[Any, dict[str, Any]],
               now: float, *, waited: bool) -> Frame:
        message, info = taken
        if isinstance(message, bytes):
            message = serialized_image(message)
        if images.publisher_count() == 1:
            skipped = self._gaps.skipped(info.get("publication_sequence_number"))
        else:
            self._gaps.reset()
            skipped = 0
        self.stats.record_received(now, skipped=skipped, waited=waited)
        received_at = now - _age_s(info.get("received_timestamp"))
        self._pace.arrived(received_at, skipped=skipped)
        return Frame(message, received_at)

    def _resubscribe(self, *, compressed: bool, why: str) -> None:
        if self._images is not None:
            self._images.destroy()
        self.compressed = compressed
        self._gaps.reset()
        self._images = self._subscribe(compressed)
        self._node.get_logger().info(f"{self.topic} {why}")

    def _follow_topic_type(self) -> None:
        if self._images is None or self._images.publisher_count() > 0:
            return
        types = {info.topic_type for info in self._node.get_publishers_info_by_topic(self.topic)}
        wanted = {COMPRESSED_TYPE: True, RAW_TYPE: False}
        if len(types) == 1 and (kind := next(iter(types))) in wanted \
                and wanted[kind] != self.compressed:
            self._resubscribe(compressed=wanted[kind],
                              why=f"carries {kind}: subscribed to that type")

    def _follow_publishers_reliability(self) -> None:
        node = self._node
        own = [info.qos_profile.reliability
               for info in node.get_subscriptions_info_by_topic(self.topic)
               if info.node_name == node.get_name()
               and info.node_namespace == node.get_namespace()
               and info.topic_type == self.message_type]
        if len(own) != 1:
            return
        self.reliability = RELIABILITY_NAMES.get(own[0], str(own[0]))
        wanted = wanted_reliability([info.qos_profile.reliability
                                     for info in node.get_publishers_info_by_topic(self.topic)
                                     if info.topic_type == self.message_type])
        if wanted is None or wanted == own[0]:
            return
        self.reliability = RELIABILITY_NAMES[wanted]
        publishers = "only reliable" if wanted == ReliabilityPolicy.RELIABLE else "a best-effort"
        self._resubscribe(compressed=self.compressed,
                          why=f"has {publishers} publisher(s): subscribed {self.reliability} "
                          "(image_reliability best_available)")


def take_frames(sources: Sequence[FrameSource], stopping: threading.Event) -> dict[str, Frame]:
    """Camera name to the newest frame of every camera that has one; waits at most about
    :data:`TAKE_TIMEOUT_S` for one, so the caller can check for shutdown."""
    frames = _poll(sources, stopping, idle=())
    if frames or stopping.is_set():
        return frames
    now = time.monotonic()
    sleeps = [source.sleep_s(now) for source in sources]
    listening = [source for source, sleep in zip(sources, sleeps)
                 if sleep is None and source.subscription is not None]
    timeout = min([TAKE_TIMEOUT_S] + [sleep for sleep in sleeps if sleep is not None])
    if listening:
        wait_for_any([source.subscription for source in listening
                      if source.subscription is not None], max(timeout, 0.001))
    else:
        stopping.wait(timeout)
    return _poll(sources, stopping, idle=listening)


def _poll(sources: Sequence[FrameSource], stopping: threading.Event, *,
          idle: Sequence[FrameSource]) -> dict[str, Frame]:
    frames: dict[str, Frame] = {}
    for source in sources:
        frame = source.next_frame(stopping, idle=source in idle)
        if frame is not None:
            frames[source.camera] = frame
    return frames
