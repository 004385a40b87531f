"""The encoder server's connection state (``backend`` triton): retry gate, fatal cause, health.

The inference thread calls :meth:`RemoteEncoder.connect` while no pipeline runs; each frame
asks :meth:`RemoteEncoder.ready` first and tells the outcome with :meth:`RemoteEncoder.failed`
or :meth:`RemoteEncoder.succeeded`. With a local encoder (``enabled`` false) the gate stays
open and no connection is made.

A server down is a warning, retried with backoff; an unusable server (no encoder, or a model no
recognizer was made for) is an error, not retried. While the gate is closed or the server
does not answer, frames are dropped (nothing queues) and ``/diagnostics`` turns to ERROR once
no frame was recognised for ``stale_input_s``; the same client recovers by itself.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from clip_state_recognition.serving.encoder_retry import RetryGate
from clip_state_recognition.errors import (
    ClipStateError,
    EncoderServerError,
    EncoderUnavailableError,
)
from clip_state_recognition.ros.diagnostics import EncoderHealth
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.usecases.encoder_setup import EncoderOptions, connect_remote


class RemoteEncoder:
    """When the encoder server may be tried next, why it cannot be used, when frames last passed.

    Args:
        options: the node's encoder options (``remote`` says whether a server is used).
        install: called with a connected client: loads the recognizers for the model the
            server serves and starts scoring (takes the node's lock itself; may raise
            :class:`EncoderUnavailableError` or :class:`ClipStateError`).
        logger: the node's logger.
        faults: the node's fault reporter.
    """

    def __init__(self, options: EncoderOptions, *, install: Callable[[Any], None],
                 logger: Any, faults: FaultReporter):
        self.options = options
        self._install = install
        self._logger = logger
        self._faults = faults
        self.gate = RetryGate()
        """When the next attempt at the encoder server may start."""
        self.fatal = ""
        """Why the encoder server cannot be used at all (``""``: it can, or is local)."""
        self.was_connected = False
        self.last_progress = time.monotonic()
        """When a frame was last recognised (or the server connected), for staleness."""

    @property
    def enabled(self) -> bool:
        """Whether the node encodes through a server (``backend`` triton)."""
        return bool(self.options.remote)

    def reset(self) -> None:
        """Forget the last connection (at configuration)."""
        self.gate = RetryGate()
        self.fatal = ""
        self.was_connected = False

    def ready(self) -> bool:
        """Whether a frame may go to the encoder now (always, with a local encoder)."""
        return not self.enabled or self.gate.ready()

    def failed(self, error: EncoderUnavailableError) -> None:
        """The server did not answer a frame: back off."""
        self.gate.failed(error)

    def succeeded(self) -> None:
        """A frame was recognised (the gate resets when remote)."""
        if self.enabled:
            self.gate.succeeded()
        self.last_progress = time.monotonic()

    def connected(self) -> None:
        """The server answered and the recognizers were built for it."""
        self.was_connected = True
        self.last_progress = time.monotonic()

    def connect(self) -> None:
        """One attempt at the encoder server, when the retry gate allows (inference thread).

        On success the recognizers are loaded for the model the server serves; a server down
        or still loading is retried with backoff (a warning in ``/diagnostics``); a server
        that is no usable encoder, or serves a model no recognizer was made for, is a
        configuration error: reported once, not retried.
        """
        if self.fatal or not self.gate.ready():
            return
        options = self.options
        try:
            client = self.gate.attempt(lambda: connect_remote(options))
        except EncoderServerError as error:
            self.fatal = str(error)
            self._logger.error(f"encoder server unusable, not retrying: {error}")
            return
        if client is None:
            self._faults.report("encoder", f"encoder server not reachable, retrying: "
                                f"{self.gate.describe()}")
            return
        try:
            self._install(client)
        except EncoderUnavailableError as error:
            self.gate.failed(error)
            self._faults.report("encoder", f"encoder server lost while encoding the prompts, "
                                f"retrying: {self.gate.describe()}")
        except ClipStateError as error:
            self.fatal = str(error)
            self._logger.error(f"cannot recognise with the encoder server: {error}")

    def health(self, *, configured: bool) -> EncoderHealth | None:
        """What ``/diagnostics`` says of the server (``None``: local, or unconfigured)."""
        options = self.options
        if not options.remote or not configured:
            return None
        gate = self.gate
        return EncoderHealth(
            backend=options.backend, url=options.triton_url,
            problem=self.fatal or (gate.describe() if gate.last_error else ""),
            fatal=bool(self.fatal), was_connected=self.was_connected,
            unprocessed_s=time.monotonic() - self.last_progress)
