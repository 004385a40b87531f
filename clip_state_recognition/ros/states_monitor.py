"""Listen to a ``state_recognizer``'s ``~/states`` (the demo's and the tests' window on it)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from clip_state_recognition.bags.bag_files import header_stamp_ns
from clip_state_recognition.ros.node_frame import NodeFrame


def parse_states_message(message: Any) -> NodeFrame:
    """A :class:`NodeFrame` from one ``~/states`` message (a state ``n/a``: never in view)."""
    states: dict[str, bool | None] = {}
    raw_states: dict[str, bool] = {}
    scores: dict[str, float] = {}
    in_view: dict[str, bool] = {}
    for status in message.status:
        values = {item.key: item.value for item in status.values}
        state = values.get("state", status.message)
        states[status.name] = None if state in ("n/a", "unknown") else state == "true"
        if values.get("gate_margin", "n/a") != "n/a":
            in_view[status.name] = values.get("in_view") == "true"
        raw_states[status.name] = values.get("raw_state", status.message) == "true"
        try:
            scores[status.name] = float(values.get("score", "nan"))
        except ValueError:
            scores[status.name] = float("nan")
    return NodeFrame(header_stamp_ns(message), states, raw_states, scores, in_view)


class StatesMonitor:
    """Subscribes ``topic`` in a private rclpy context; call :meth:`spin_once` to receive."""

    def __init__(self, topic: str, on_frame: Callable[[NodeFrame], None], *,
                 domain_id: int | None = None):
        self._topic = topic
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=domain_id)
        self._node = rclpy.create_node("states_monitor", context=self._context)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._node.create_subscription(
            DiagnosticArray, topic, lambda message: on_frame(parse_states_message(message)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def publisher_count(self) -> int:
        """How many publishers ``topic`` has (1 once the node is up)."""
        return self._node.count_publishers(self._topic)

    def spin_once(self, timeout_s: float) -> None:
        """Handle what arrived, waiting at most ``timeout_s``."""
        self._executor.spin_once(timeout_sec=timeout_s)

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self._node.destroy_node()
        rclpy.try_shutdown(context=self._context)
