"""The node's per-recognizer outputs: ``P/<name>`` (``Bool``) and ``P/<name>/score``.

Both are reliable and transient local with depth 1, so a late subscriber gets the current
state at once. :class:`StatePublishers` keeps one pair per loaded recognizer (made when a
recognizer appears, destroyed when a reload drops it) and publishes a processed frame on
them and on ``~/states`` (the message :func:`~clip_state_recognition.ros.diagnostics.
frame_states` builds).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float32

from clip_state_recognition.ros.diagnostics import frame_states
from clip_state_recognition.usecases.scoring import ProcessedFrame

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
AGGREGATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)


@dataclass
class _Outputs:
    state: Any
    score: Any | None


class StatePublishers:
    """The state and score publishers of every loaded recognizer, and ``~/states``.

    Args:
        node: The owning node.
        prefix: ``state_prefix`` without a trailing slash (with several cameras,
            ``<state_prefix>/<camera>``).
        publish_scores: Also publish each margin on ``<prefix>/<name>/score``.
        camera: The camera these states are of (several cameras): every ``~/states`` status
            then carries it as its ``camera`` value.
        aggregate: A ``~/states`` publisher to share (several cameras); ``None`` makes one,
            destroyed with the others.
    """

    def __init__(self, node: Node, *, prefix: str, publish_scores: bool,
                 camera: str | None = None, aggregate: Any | None = None):
        self._node = node
        self._prefix = prefix
        self._publish_scores = publish_scores
        self._camera = camera
        self._lock = threading.Lock()
        self._outputs: dict[str, _Outputs] = {}
        self._owns_aggregate = aggregate is None
        self._aggregate = aggregate if aggregate is not None else node.create_publisher(
            DiagnosticArray, "~/states", AGGREGATE_QOS)

    @property
    def aggregate(self) -> Any:
        """The ``~/states`` publisher (to share with the other cameras' publishers)."""
        return self._aggregate

    def keep(self, names: Sequence[str]) -> None:
        """Publishers for exactly ``names``: new ones made, dropped ones destroyed."""
        with self._lock:
            self._keep(names)

    def destroy(self) -> None:
        """Destroy every publisher, ``~/states`` too (the node's cleanup)."""
        with self._lock:
            self._keep(())
            if self._owns_aggregate:
                self._node.destroy_publisher(self._aggregate)

    def _keep(self, names: Sequence[str]) -> None:
        for name in list(self._outputs):
            if name not in names:
                outputs = self._outputs.pop(name)
                self._node.destroy_publisher(outputs.state)
                if outputs.score is not None:
                    self._node.destroy_publisher(outputs.score)
        for name in names:
            if name not in self._outputs:
                topic = f"{self._prefix}/{name}"
                self._outputs[name] = _Outputs(
                    state=self._node.create_publisher(Bool, topic, STATE_QOS),
                    score=self._node.create_publisher(Float32, f"{topic}/score",
                                                      STATE_QOS)
                    if self._publish_scores else None)

    def publish(self, header: Any, processed: ProcessedFrame) -> None:
        """Publish one frame's states and margins, then its ``~/states`` message."""
        with self._lock:
            for result, state in zip(processed.results, processed.states):
                outputs = self._outputs.get(result.name)
                if outputs is None:
                    continue
                outputs.state.publish(Bool(data=bool(state)))
                if outputs.score is not None:
                    outputs.score.publish(Float32(data=float(result.margin)))
            aggregate = frame_states(header, processed.results, processed.states,
                                     names=set(self._outputs), camera=self._camera)
        self._aggregate.publish(aggregate)
