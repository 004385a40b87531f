"""What a ``state_recognizer`` published for one frame, as plain data (ROS-free).

:class:`~clip_state_recognition.ros.states_monitor.StatesMonitor` makes one from each
``~/states`` message; the demo and the tests compare them with the ground truth and the
offline evaluation without importing rclpy themselves.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class NodeFrame:
    """What the node published for one frame on ``~/states``.

    Attributes:
        stamp_ns: The image header stamp the node copied.
        states: Published state per recognizer (after its view gate and stability filter;
            ``None``: its object never in view yet).
        raw_states: ``score > threshold`` per recognizer.
        scores: ``e`` per recognizer.
        in_view: Per recognizer with a view gate, whether its object was in view.
    """

    stamp_ns: int
    states: dict[str, bool | None]
    raw_states: dict[str, bool]
    scores: dict[str, float]
    in_view: dict[str, bool] = field(default_factory=dict)
