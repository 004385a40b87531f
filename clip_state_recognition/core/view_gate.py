"""Whether a recognizer's object is in view, and what its state is while it is not.

A recognizer may carry a *view gate* (:class:`~clip_state_recognition.core.recognizer_file.
Gate`): a second weighted sum, fitted on in-view frames against out-of-view ones, whose margin
says whether the camera sees the object at all. The rule the node and ``clip-state evaluate
--bag`` share:

* a frame is **in view** for a recognizer when its gate margin is ``> 0``; a recognizer without
  a gate (margin NaN) is always in view, so it behaves as it did before gates existed;
* on an in-view frame the state's margin goes through its stability filter as usual and the
  frame's time becomes the **last in-view** time;
* on an out-of-view frame the filter is not fed: the state **holds** its last in-view value
  (``None`` before any in-view frame: never seen since start-up, nothing to publish).

:class:`ViewState` is what one frame says about one recognizer's view. Nothing here imports
ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def in_view_of(gate_margin: float) -> bool:
    """Whether a gate margin says the object is in view (NaN: no gate, always in view)."""
    return math.isnan(gate_margin) or gate_margin > 0


@dataclass(frozen=True)
class ViewState:
    """One recognizer's view on one frame.

    Attributes:
        in_view: Whether the object is in view on this frame (always, without a gate).
        gate_margin: The gate's ``score - threshold``, or ``None`` without a gate.
        last_in_view_s: The time of the last in-view frame (this one when in view), in the
            clock the frames were scored with; ``None`` if none yet since start-up.
    """

    in_view: bool
    gate_margin: float | None
    last_in_view_s: float | None

    @property
    def gated(self) -> bool:
        """Whether the recognizer has a view gate."""
        return self.gate_margin is not None

    @property
    def seen(self) -> bool:
        """Whether the object was in view on some frame since start-up."""
        return self.last_in_view_s is not None

    def age_s(self, now_s: float) -> float | None:
        """Seconds since the last in-view decision (``0`` on an in-view frame), or ``None``."""
        if self.last_in_view_s is None:
            return None
        return max(0.0, now_s - self.last_in_view_s)

    @classmethod
    def of(cls, gate_margin: float, *, last_in_view_s: float | None) -> ViewState:
        """The view for a gate margin (NaN: no gate) and the last in-view time."""
        return cls(in_view=in_view_of(gate_margin),
                   gate_margin=None if math.isnan(gate_margin) else float(gate_margin),
                   last_in_view_s=last_in_view_s)
