"""What a ``state_recognizer`` published for one frame, as plain data (ROS-free)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class NodeFrame:
    """What the node published for one frame on ``~/states``, per recognizer (a state
    ``None``: never in view yet; ``in_view``: gated recognizers only)."""

    stamp_ns: int
    states: dict[str, bool | None]
    raw_states: dict[str, bool]
    scores: dict[str, float]
    in_view: dict[str, bool] = field(default_factory=dict)
