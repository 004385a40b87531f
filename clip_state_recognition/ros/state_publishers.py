"""Every output of a processed frame: the state topics, ``~/states`` and ``~/recognize``.

Per camera and recognizer ``P/<name>`` (``Bool``, only while in view), ``P/<name>/score`` and,
with a view gate, ``P/<name>/in_view`` (``P``: ``state_prefix``[``/<camera>``]), reliable and
latched; ``~/recognize`` calls wait in :class:`FrameWaiters` for the next frame's JSON states.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float32

from clip_state_recognition.core.bank import StateResult, ViewState
from clip_state_recognition.usecases.scoring import ProcessedFrame, results_table

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
AGGREGATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)


def key_value(key: str, value: Any) -> KeyValue:
    """A diagnostic value as text: ``n/a`` for ``None``, ``true``/``false``, full floats."""
    if value is None:
        text = "n/a"
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, bool):
        text = "true" if value else "false"
    else:
        text = str(value)
    return KeyValue(key=key, value=text)


def state_text(state: bool | None) -> str:
    """``true``, ``false``, or ``unknown`` (an object never in view since start-up)."""
    return "unknown" if state is None else ("true" if state else "false")


def decision_values(*, state: bool | None, raw_state: bool, score: float, threshold: float,
                     margin: float) -> list[KeyValue]:
    """A decision's values, as ``~/states`` and the recognizer statuses show them."""
    return [key_value("state", None if state is None else bool(state)),
            key_value("raw_state", raw_state), key_value("score", score),
            key_value("threshold", threshold), key_value("margin", margin)]


def view_values(*, in_view: bool, in_view_age_s: float | None, gate_margin: float | None
                 ) -> list[KeyValue]:
    """A view's values, ``in_view_age_s`` rounded to ms."""
    age = None if in_view_age_s is None else round(in_view_age_s, 3)
    return [key_value("in_view", in_view), key_value("in_view_age_s", age),
            key_value("gate_margin", gate_margin)]


def frame_states(header: Any, results: Sequence[StateResult], states: Sequence[bool | None],
                 *, views: Sequence[ViewState] | None = None, names: Collection[str] | None = None,
                 camera: str | None = None, now_s: float | None = None) -> DiagnosticArray:
    """The ``~/states`` message of one frame: the image's header, a status per recognizer (of
    ``names``, default all), with its view at ``now_s`` (monotonic) and ``camera`` if given."""
    array = DiagnosticArray()
    array.header = header
    for index, (result, state) in enumerate(zip(results, states)):
        if names is not None and result.name not in names:
            continue
        values = decision_values(state=state, raw_state=result.state, score=result.score,
                                  threshold=result.threshold, margin=result.margin)
        if views is not None:
            view = views[index]
            values += view_values(
                in_view=view.in_view, gate_margin=view.gate_margin,
                in_view_age_s=view.age_s(time.monotonic() if now_s is None else now_s))
        array.status.append(DiagnosticStatus(
            level=DiagnosticStatus.OK, name=result.name, message=state_text(state),
            hardware_id=header.frame_id,
            values=values + ([key_value("camera", camera)] if camera is not None else [])))
    return array


@dataclass
class _Outputs:
    state: Any
    score: Any | None
    in_view: Any | None = None


class StatePublishers:
    """The state publishers of every loaded recognizer on every camera, and ``~/states``
    (``prefix``: ``state_prefix`` without a trailing slash)."""

    def __init__(self, node: Node, *, prefix: str, publish_scores: bool, cameras: Sequence[str]):
        self._node = node
        self._prefixes = {camera: f"{prefix}/{camera}" if camera else prefix for camera in cameras}
        self._publish_scores = publish_scores
        self._lock = threading.Lock()
        self._outputs: dict[str, dict[str, _Outputs]] = {camera: {} for camera in cameras}
        self._aggregate = node.create_publisher(DiagnosticArray, "~/states", AGGREGATE_QOS)

    def keep(self, names: Sequence[str], *, gated: Collection[str] = ()) -> None:
        """Publishers for exactly ``names`` on every camera, ``in_view`` for those in ``gated``."""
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
        """Destroy every publisher, ``~/states`` too."""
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
        """Publish one frame of ``camera`` on its topics, then its ``~/states`` message."""
        with self._lock:
            kept = self._outputs[camera]
            for result, state, view in zip(processed.results, processed.states, processed.views):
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


@dataclass
class _Waiter:
    after_sequence: int
    event: threading.Event = field(default_factory=threading.Event)
    answer: str | None = None


def states_answer(header: Any, results: Sequence[StateResult], states: Sequence[bool | None],
                  *, views: Sequence[ViewState] | None = None, camera: str | None = None) -> str:
    """The ``~/recognize`` answer: the image's stamp and ``frame_id``, ``camera`` if named,
    every state (:func:`~clip_state_recognition.usecases.scoring.results_table`)."""
    answer: dict[str, Any] = {"stamp": {"sec": header.stamp.sec, "nanosec": header.stamp.nanosec},
                              "frame_id": header.frame_id}
    if camera is not None:
        answer["camera"] = camera
    answer["states"] = results_table(results, states, views)
    return json.dumps(answer)


class FrameWaiters:
    """Service calls waiting for a frame taken after they came in (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._waiters: list[_Waiter] = []

    def wait(self, *, after_sequence: int, timeout_s: float) -> str | None:
        """The answer for a frame after ``after_sequence``; ``None`` on timeout or release."""
        waiter = _Waiter(after_sequence=after_sequence)
        with self._lock:
            self._waiters.append(waiter)
        if waiter.event.wait(timeout_s):
            return waiter.answer
        with self._lock:
            if waiter in self._waiters:
                self._waiters.remove(waiter)
        return waiter.answer

    def answer(self, sequence: int, header: Any, results: Sequence[StateResult],
               states: Sequence[bool | None], *, views: Sequence[ViewState] | None = None,
               camera: str | None = None) -> None:
        """Answer every call waiting for a frame up to ``sequence`` with this frame's states."""
        with self._lock:
            ready = [waiter for waiter in self._waiters if waiter.after_sequence < sequence]
            self._waiters = [waiter for waiter in self._waiters if waiter not in ready]
        if not ready:
            return
        answer = states_answer(header, results, states, views=views, camera=camera)
        for waiter in ready:
            waiter.answer = answer
            waiter.event.set()

    def release_all(self) -> None:
        """Wake every waiting call without an answer."""
        with self._lock:
            for waiter in self._waiters:
                waiter.event.set()
