"""Retrying a remote encoder with exponential backoff, without blocking or queueing (ROS-free).

The caller (``ros/remote_encoder.RemoteEncoder``) connects through :meth:`RetryGate.attempt` (a
non-retryable ``EncoderServerError`` stands until the parameters change), embeds only the newest
frame, and on ``EncoderUnavailableError`` drops it and sends none until the gate is ready."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from clip_state_recognition.errors import EncoderServerError

Result = TypeVar("Result")


@dataclass
class RetryGate:
    """When the next attempt at a remote encoder may start: delays grow by ``factor`` per
    failure from ``initial_s`` up to ``max_s``; a success resets them."""

    initial_s: float = 0.5
    max_s: float = 10.0
    factor: float = 2.0
    clock: Callable[[], float] = time.monotonic
    failures: int = field(default=0, init=False)
    last_error: EncoderServerError | None = field(default=None, init=False)
    _next_try: float = field(default=0.0, init=False)

    def ready(self) -> bool:
        """Whether an attempt may start now."""
        return self.clock() >= self._next_try

    def delay_s(self) -> float:
        """Seconds until the next attempt may start (0 when it may start now)."""
        return max(0.0, self._next_try - self.clock())

    def failed(self, error: EncoderServerError) -> float:
        """Record a failed attempt; returns the delay before the next one."""
        self.failures += 1
        self.last_error = error
        delay = min(self.max_s, self.initial_s * self.factor ** (self.failures - 1))
        self._next_try = self.clock() + delay
        return delay

    def succeeded(self) -> None:
        """Record a success: the next failure starts the backoff again."""
        self.failures = 0
        self.last_error = None
        self._next_try = 0.0

    def describe(self) -> str:
        """One line for diagnostics: the last error and when the next try is."""
        if self.last_error is None:
            return "encoder server reachable"
        return (f"{self.last_error} (failure {self.failures}, next try in "
                f"{self.delay_s():.1f} s)")

    def attempt(self, action: Callable[[], Result]) -> Result | None:
        """Run ``action`` if the gate is open; ``None`` if closed or it failed retryably (a
        non-retryable ``EncoderServerError`` and other exceptions pass through)."""
        if not self.ready():
            return None
        try:
            result = action()
        except EncoderServerError as error:
            if not error.retryable:
                raise
            self.failed(error)
            return None
        self.succeeded()
        return result
