"""Faults of the inference thread, logged at most once per kind and period."""

from __future__ import annotations

import time
from typing import Any

from clip_state_recognition.core.runtime_stats import FaultThrottle

FAULT_REPORT_PERIOD_S = 5.0


class FaultReporter:
    """Logs a fault, then holds back the same kind for ``period_s`` (and counts what it held)."""

    def __init__(self, logger: Any, *, period_s: float = FAULT_REPORT_PERIOD_S):
        self._logger = logger
        self._period_s = period_s
        self._throttle = FaultThrottle(period_s)

    def report(self, kind: str, text: str, *, error: bool = False) -> None:
        """Log ``text`` (a warning, or an error) unless ``kind`` was logged within the period."""
        report, held = self._throttle.should_report(kind, time.monotonic())
        if not report:
            return
        if held:
            text += f" ({held} more like it in the last {self._period_s:g} s)"
        (self._logger.error if error else self._logger.warning)(text)
