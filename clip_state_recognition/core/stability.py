"""Temporal stability of published states: a hysteresis band and N agreeing frames.

The paper decides every frame on its own: a state is true when ``margin = e - C_thre > 0``.
On a moving robot that flickers near the threshold. :class:`StateFilter` optionally holds a
published state until the evidence for a change is clear:

* **hysteresis** ``h >= 0``: a false state becomes true only when ``margin > h``; a true
  state becomes false only when ``margin <= -h``. Frames inside the band vote to keep it.
* **consecutive frames** ``n >= 1``: a change is published only after ``n`` frames in a
  row voted for it.

``h = 0`` and ``n = 1`` (the defaults) give exactly the paper's per-frame decision. The first
frame is never held: it publishes ``margin > 0`` at once.

With a view gate (:mod:`~clip_state_recognition.core.view_gate`) the filter runs on in-view
frames only (:meth:`StateFilterBank.update_in_view`): an out-of-view frame leaves the state as
the last in-view frame left it, ``None`` while the object was never in view. Nothing here
imports ROS.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from clip_state_recognition.core.view_gate import ViewState, in_view_of


@dataclass(frozen=True)
class StabilityConfig:
    """How one recognizer's state is stabilised over time.

    Attributes:
        hysteresis: Half-width of the band around the threshold, in margin units (the
            same units as ``e``, a cosine similarity); ``0`` disables it.
        consecutive_frames: Frames in a row that must agree before a change is published;
            ``1`` disables it.
    """

    hysteresis: float = 0.0
    consecutive_frames: int = 1

    def __post_init__(self) -> None:
        if not math.isfinite(self.hysteresis) or self.hysteresis < 0:
            raise ValueError(f"hysteresis must be a finite number >= 0, got {self.hysteresis}")
        if isinstance(self.consecutive_frames, bool) or self.consecutive_frames < 1:
            raise ValueError("consecutive_frames must be an integer >= 1, got "
                             f"{self.consecutive_frames}")

    @property
    def is_paper_behaviour(self) -> bool:
        """Whether this filter passes every per-frame decision through unchanged."""
        return self.hysteresis == 0.0 and self.consecutive_frames == 1


class StateFilter:
    """The stabilised state of one recognizer, updated frame by frame.

    Attributes:
        state: The published state, ``None`` before the first (in-view) frame.
        config: The current :class:`StabilityConfig`.
        last_in_view_s: The time of the last in-view frame fed, ``None`` before one.
    """

    def __init__(self, config: StabilityConfig | None = None):
        self.config = config or StabilityConfig()
        self.state: bool | None = None
        self.last_in_view_s: float | None = None
        self._votes_for_change = 0

    def reconfigure(self, config: StabilityConfig) -> None:
        """Use ``config`` from the next frame on; the published state is kept."""
        self.config = config
        self._votes_for_change = 0

    def vote(self, margin: float) -> bool:
        """What one frame with ``margin`` says the state should be, given the current state."""
        if self.state is None:
            return bool(margin > 0)
        if math.isnan(margin):
            return self.state
        if self.state:
            return not margin <= -self.config.hysteresis
        return bool(margin > self.config.hysteresis)

    def update_in_view(self, margin: float, *, in_view: bool, time_s: float) -> bool | None:
        """Feed one frame when in view; hold the state when not.

        Returns:
            The state to publish: the filter's output on an in-view frame, else the last
            in-view one (``None`` if the object was never in view).
        """
        if not in_view:
            return self.state
        self.last_in_view_s = time_s
        return self.update(margin)

    def update(self, margin: float) -> bool:
        """Feed one frame's margin ``e - C_thre``; returns the state to publish."""
        wanted = self.vote(margin)
        if self.state is None:
            self.state = wanted
        elif wanted == self.state:
            self._votes_for_change = 0
        else:
            self._votes_for_change += 1
            if self._votes_for_change >= self.config.consecutive_frames:
                self.state = wanted
                self._votes_for_change = 0
        return self.state


class StateFilterBank:
    """One :class:`StateFilter` per recognizer name, surviving reloads of the recognizers."""

    def __init__(self, default: StabilityConfig | None = None):
        self.default = default or StabilityConfig()
        self._overrides: dict[str, StabilityConfig] = {}
        self._filters: dict[str, StateFilter] = {}

    def config_for(self, name: str) -> StabilityConfig:
        """The configuration recognizer ``name`` uses (its override, else the default)."""
        return self._overrides.get(name, self.default)

    def configure(self, default: StabilityConfig,
                  overrides: Mapping[str, StabilityConfig] | None = None) -> None:
        """Set the default and the per-recognizer overrides; published states are kept."""
        self.default = default
        self._overrides = dict(overrides or {})
        for name, state_filter in self._filters.items():
            state_filter.reconfigure(self.config_for(name))

    def keep_only(self, names: Iterable[str]) -> None:
        """Forget the filters of recognizers no longer loaded (after a reload)."""
        wanted = set(names)
        for name in list(self._filters):
            if name not in wanted:
                del self._filters[name]

    def update(self, name: str, margin: float) -> bool:
        """Feed recognizer ``name``'s margin for one frame; returns the state to publish."""
        return self._filter(name).update(margin)

    def update_in_view(self, name: str, margin: float, *, gate_margin: float, time_s: float
                       ) -> tuple[bool | None, ViewState]:
        """Feed one frame of recognizer ``name`` through its view gate and filter.

        Args:
            name: The recognizer.
            margin: Its ``e - C_thre`` on the frame.
            gate_margin: Its gate's margin on the frame (NaN: no gate, always in view).
            time_s: The frame's time (recorded as the last in-view time when in view).

        Returns:
            ``(state to publish or None if never in view, the frame's view)``.
        """
        state_filter = self._filter(name)
        in_view = in_view_of(gate_margin)
        state = state_filter.update_in_view(margin, in_view=in_view, time_s=time_s)
        return state, ViewState.of(gate_margin, last_in_view_s=state_filter.last_in_view_s)

    def _filter(self, name: str) -> StateFilter:
        state_filter = self._filters.get(name)
        if state_filter is None:
            state_filter = self._filters[name] = StateFilter(self.config_for(name))
        return state_filter


INHERIT_HYSTERESIS = -1.0
"""A recognizer's own ``hysteresis`` below 0: use the default (the node's parameter value)."""
INHERIT_FRAMES = 0
"""A recognizer's own ``consecutive_frames`` below 1: use the default."""


def own_config(default: StabilityConfig, *, hysteresis: float = INHERIT_HYSTERESIS,
               consecutive_frames: int = INHERIT_FRAMES) -> StabilityConfig:
    """One recognizer's filter: its own values where given, else ``default``'s.

    The rule of the node's ``stability.<name>.hysteresis`` and
    ``stability.<name>.consecutive_frames`` parameters (and of ``clip-state evaluate --bag
    --stability``): a hysteresis below 0 or a frame count below 1 inherits the default.
    """
    return StabilityConfig(
        hysteresis=default.hysteresis if hysteresis < 0 else hysteresis,
        consecutive_frames=default.consecutive_frames if consecutive_frames < 1
        else consecutive_frames)
