"""The ``~/recognize`` service's waiters: calls that wait for the next processed frame.

A call registers a :class:`FrameWaiters` wait with the sequence number of the last frame
taken; the inference thread answers every wait whose frame has come (a frame taken after
the call) with the states of that frame as JSON. ROS-free: the node only connects it to the
service and to its inference thread.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from clip_state_recognition.core.bank import StateResult
from clip_state_recognition.core.view_gate import ViewState
from clip_state_recognition.usecases.scoring import results_table


@dataclass
class _Waiter:
    after_sequence: int
    event: threading.Event = field(default_factory=threading.Event)
    answer: str | None = None


def states_answer(header: Any, results: Sequence[StateResult], states: Sequence[bool | None],
                  *, views: Sequence[ViewState] | None = None, camera: str | None = None
                  ) -> str:
    """The ``~/recognize`` answer: the image's stamp and ``frame_id``, every state.

    With ``views`` each state also says ``in_view``, ``in_view_age_s`` and ``gate_margin``
    (:func:`~clip_state_recognition.usecases.scoring.results_table`). A multi-camera node's
    answer also names the ``camera`` the frame came from.
    """
    answer: dict[str, Any] = {
        "stamp": {"sec": header.stamp.sec, "nanosec": header.stamp.nanosec},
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
        """Block until a frame numbered above ``after_sequence`` is answered, or time out.

        Returns:
            The answer (see :func:`states_answer`), or ``None`` after ``timeout_s`` or on
            :meth:`release_all`.
        """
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
        """Answer every call waiting for a frame up to ``sequence`` with this frame's states.

        ``camera`` (a multi-camera node) is named in the answer.
        """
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
        """Wake every waiting call without an answer (the node is stopping)."""
        with self._lock:
            for waiter in self._waiters:
                waiter.event.set()
