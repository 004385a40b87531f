"""A subscription that the consuming thread takes from when it is ready, not the executor.

An executor takes every message as it arrives. For a camera publishing faster than the model
runs, that converts frames into Python objects only to throw them away, and rclpy's
multi-threaded executor then competes with the model for the interpreter and the cores: with
1080p frames at 30 Hz the node ran at 0.82 of the bare encoder's rate that way, and at 0.96
with this (``doc/PERFORMANCE.md`` has the current measurement). A :class:`PulledSubscription`
is never run by an executor: its entity sits in a callback group that executors skip, and
:meth:`PulledSubscription.take` waits for and takes the newest message on the calling thread.
With history depth 1 the middleware keeps only the newest sample, so a busy consumer never
builds a backlog and never pays for frames it skips.

Waiting and taking use the same rclpy calls as ``rclpy.wait_for_message`` (a wait set on the
subscription's handle, then ``take_message``), which rclpy exposes through its
implementation module rather than a public class.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile


class NeverExecutedGroup(CallbackGroup):
    """A callback group no executor runs: the owner of its entities takes from them itself."""

    def can_execute(self, entity: Any) -> bool:  # the executor's question
        """Never: executors leave this group's entities out of their wait sets."""
        return False

    def beginning_execution(self, entity: Any) -> bool:
        """Never starts a callback."""
        return False

    def ending_execution(self, entity: Any) -> None:
        """Nothing to release: no callback ever started."""


def _ignore(message: Any) -> None:
    """The callback rclpy requires; never called (the group is never executed)."""


class PulledSubscription:
    """Subscribe ``topic`` on ``node``; :meth:`take` returns its newest message on demand.

    Args:
        node: The owning node (entities are destroyed with it or by :meth:`destroy`).
        message_type: The message class, e.g. ``sensor_msgs.msg.Image``.
        topic: The topic name (resolved like any subscription of ``node``).
        qos: The subscription's QoS; history depth 1 keeps only the newest message.
    """

    def __init__(self, node: Node, message_type: Any, topic: str, qos: QoSProfile):
        self._node = node
        self.message_type = message_type
        self.subscription = node.create_subscription(
            message_type, topic, _ignore, qos, callback_group=NeverExecutedGroup())
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)

    def take(self, timeout_s: float) -> tuple[Any, dict[str, Any]] | None:
        """The newest message and its info (``rclpy`` message-info dict), or ``None``.

        Returns at once when a message is waiting, else waits up to ``timeout_s`` seconds
        for one (the interpreter lock is released meanwhile).
        """
        handle = self.subscription.handle
        with handle:
            taken = handle.take_message(self.message_type, False)
            if taken is not None:
                return taken
            self._wait_set.clear_entities()
            self._wait_set.add_subscription(handle)
            self._wait_set.wait(int(timeout_s * 1e9))
            if handle.pointer not in self._wait_set.get_ready_entities("subscription"):
                return None
            return handle.take_message(self.message_type, False)

    def publisher_count(self) -> int:
        """How many publishers the subscription is matched with."""
        return self.subscription.get_publisher_count()

    def destroy(self) -> None:
        """Destroy the subscription (the caller must not be inside :meth:`take`)."""
        self._node.destroy_subscription(self.subscription)


def wait_for_any(subscriptions: Sequence[PulledSubscription], timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` until one of ``subscriptions`` has a message; whether one has.

    One wait set over all of them (the interpreter lock is released meanwhile), so a consumer
    of several cameras sleeps until any frame comes instead of polling. Takes nothing.
    """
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
