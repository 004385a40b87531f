"""The node's per-recognizer outputs: ``P/<name>`` (``Bool``), ``P/<name>/score`` and, for a
recognizer with a view gate, ``P/<name>/in_view`` (``Bool``).

``P`` is ``state_prefix``, with several cameras ``<state_prefix>/<camera>``. All are reliable
and transient local with depth 1, so a late subscriber gets the current state at once.
:class:`StatePublishers` keeps them per camera and loaded recognizer (made when a recognizer
appears, destroyed when a reload drops it) and publishes a processed frame on
them and on ``~/states`` (the message :func:`~clip_state_recognition.ros.diagnostics.
frame_states` builds). A state (and its score) is published only on frames where its object
is in view: out of view the latched value is the last in-view one, not republished, and a
state never in view since start-up publishes nothing; ``in_view`` is published every frame.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Collection, Sequence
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
    in_view: Any | None = None


class StatePublishers:
    """The state and score publishers of every loaded recognizer on every camera, and
    ``~/states``.

    Args:
        node: The owning node.
        prefix: ``state_prefix`` without a trailing slash.
        publish_scores: Also publish each margin on ``.../<name>/score``.
        cameras: The camera names: a named camera's topics are ``<prefix>/<camera>/<name>``
            and its ``~/states`` statuses carry a ``camera`` value; the unnamed one (``""``)
            publishes ``<prefix>/<name>``, naming no camera.
    """

    def __init__(self, node: Node, *, prefix: str, publish_scores: bool,
                 cameras: Sequence[str]):
        self._node = node
        self._prefixes = {camera: f"{prefix}/{camera}" if camera else prefix
                          for camera in cameras}
        self._publish_scores = publish_scores
        self._lock = threading.Lock()
        self._outputs: dict[str, dict[str, _Outputs]] = {camera: {} for camera in cameras}
        self._aggregate = node.create_publisher(DiagnosticArray, "~/states", AGGREGATE_QOS)

    def keep(self, names: Sequence[str], *, gated: Collection[str] = ()) -> None:
        """Publishers for exactly ``names`` on every camera: new ones made, dropped ones
        destroyed; an ``in_view`` publisher for exactly those in ``gated`` (with a gate)."""
        with self._lock:
            for camera in self._outputs:
                self._keep(camera, names)
                for name, outputs in self._outputs[camera].items():
                    if name in gated and outputs.in_view is None:
                        outputs.in_view = self._node.create_publisher(
                            Bool, f"{self._prefixes[camera]}/{name}/in_view", STATE_QOS)
                    elif name not in gated and outputs.in_view is not None:
                        self._node.destroy_publisher(outputs.in_view)
                        outputs.in_view = None

    def destroy(self) -> None:
        """Destroy every publisher, ``~/states`` too (the node's cleanup)."""
        with self._lock:
            for camera in self._outputs:
                self._keep(camera, ())
            self._node.destroy_publisher(self._aggregate)

    def _keep(self, camera: str, names: Sequence[str]) -> None:
        kept = self._outputs[camera]
        for name in list(kept):
            if name not in names:
                outputs = kept.pop(name)
                for publisher in (outputs.state, outputs.score, outputs.in_view):
                    if publisher is not None:
                        self._node.destroy_publisher(publisher)
        for name in names:
            if name not in kept:
                topic = f"{self._prefixes[camera]}/{name}"
                kept[name] = _Outputs(
                    state=self._node.create_publisher(Bool, topic, STATE_QOS),
                    score=self._node.create_publisher(Float32, f"{topic}/score", STATE_QOS)
                    if self._publish_scores else None)

    def publish(self, camera: str, header: Any, processed: ProcessedFrame) -> None:
        """Publish one frame of ``camera``: its in-view states and margins and every gate's
        ``in_view``, then its ``~/states`` message."""
        with self._lock:
            kept = self._outputs[camera]
            for result, state, view in zip(processed.results, processed.states,
                                           processed.views):
                outputs = kept.get(result.name)
                if outputs is None:
                    continue
                if outputs.in_view is not None:
                    outputs.in_view.publish(Bool(data=view.in_view))
                if not view.in_view or state is None:
                    continue
                outputs.state.publish(Bool(data=bool(state)))
                if outputs.score is not None:
                    outputs.score.publish(Float32(data=float(result.margin)))
            aggregate = frame_states(header, processed.results, processed.states,
                                     views=processed.views, names=set(kept),
                                     camera=camera or None, now_s=time.monotonic())
        self._aggregate.publish(aggregate)
