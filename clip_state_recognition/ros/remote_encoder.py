"""The encoder server (``backend`` triton) as an image embedder that is sometimes unavailable."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from clip_state_recognition.serving.encoder_retry import RetryGate
from clip_state_recognition.errors import (
    ClipStateError, EncoderServerError, EncoderUnavailableError)
from clip_state_recognition.ros.diagnostics import EncoderHealth
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.usecases.encoder_setup import EncoderOptions, connect_remote


class RemoteEncoder:
    """The encoder server's frames embedder: its client, retry gate, fatal cause and health
    (``install``: loads the recognizers for a connected client and starts scoring)."""

    def __init__(self, options: EncoderOptions, *, install: Callable[[Any], None],
                 logger: Any, faults: FaultReporter):
        self.options = options
        self._install = install
        self._logger = logger
        self._faults = faults
        self.last_progress = time.monotonic()  # the last connection (or start-up): for staleness
        self.reset()

    def reset(self) -> None:
        """Forget the last connection."""
        self.gate = RetryGate()
        self.fatal = ""  # why the encoder server cannot be used at all ("": it can, or is local)
        self.was_connected = False
        self._client: Any | None = None

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Embed frames on the server (``(B, D)``, L2-normalised); raises
        :class:`EncoderUnavailableError` while not connected, gate closed, or no answer now."""
        client, gate = self._client, self.gate
        if client is None or not gate.ready():
            raise EncoderUnavailableError(f"encoder server not answering: {gate.describe()}",
                                          url=self.options.triton_url)
        try:
            rows: np.ndarray = client.embed_images(images)
        except EncoderUnavailableError as error:
            gate.failed(error)
            raise EncoderUnavailableError(f"encoder server unreachable: {gate.describe()}",
                                          url=self.options.triton_url) from error
        gate.succeeded()
        return rows

    def embed_image(self, image: np.ndarray) -> np.ndarray:
        """Embed one frame on the server: ``(D,)``, L2-normalised."""
        return self.embed_images([image])[0]

    def connected(self, client: Any) -> None:
        """The server answered and the recognizers were built for it: embed with ``client``."""
        self._client = client
        self.was_connected = True
        self.last_progress = time.monotonic()

    def connect(self) -> None:
        """Try the encoder server once if the retry gate allows (an unusable one: never again)."""
        if not self.options.remote or self.fatal or not self.gate.ready():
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

    def health(self, *, configured: bool,
               last_processed: float | None = None) -> EncoderHealth | None:
        """What ``/diagnostics`` says of the server (``None``: local, or unconfigured)."""
        options = self.options
        if not options.remote or not configured:
            return None
        return EncoderHealth(
            backend=options.backend, url=options.triton_url,
            problem=self.fatal or (self.gate.describe() if self.gate.last_error else ""),
            fatal=bool(self.fatal), was_connected=self.was_connected,
            unprocessed_s=time.monotonic() - max(self.last_progress, last_processed or 0.0))
