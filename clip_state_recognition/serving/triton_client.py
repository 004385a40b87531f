"""A CLIP encoder on a Triton Inference Server (HTTP/REST, binary tensors, stdlib only).

Faults (:mod:`.encoder_retry`): server or model down, :class:`EncoderUnavailableError`, or no
answer in ``timeout_s``, :class:`EncoderTimeoutError` (both retryable); not a clip-state
encoder, ``EncoderServerError``."""

from __future__ import annotations

import http.client
import json
import ssl
import threading
import urllib.parse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.core.embedders import (ClipLikeEmbedder, EncoderIdentity,
                                                   IdentifiedEncoder, unit_rows)
from clip_state_recognition.core.preprocess import check_image, crop_resized
from clip_state_recognition.core.safe_documents import load_json, one_line
from clip_state_recognition.core.text_cache import TextEmbeddingCache
from clip_state_recognition.serving.triton_protocol import (DEFAULT_TRITON_MODEL, EMBEDDING_OUTPUT,
                                                          IMAGE_INPUT, TEXT_INPUT,
                                                          image_model_name,
                                                          parse_identity_parameters,
                                                          text_model_name)
from clip_state_recognition.errors import (DocumentError, EncoderServerError,
                                           EncoderTimeoutError, EncoderUnavailableError,
                                           ModelLoadError)

DEFAULT_TIMEOUT_S = 2.0
MAX_ANSWER_JSON = 16 * 1024 * 1024
HEADER_LENGTH = "Inference-Header-Content-Length"
DEFAULT_PORTS = {"http": 8000, "https": 443}


@dataclass(frozen=True)
class _Answer:
    """One HTTP answer: status, JSON header and binary tail."""

    status: int
    document: dict[str, Any]
    binary: bytes

    @property
    def error(self) -> str:
        return one_line(str(self.document.get("error", f"HTTP status {self.status}")), 200)


class _HttpTransport:
    """Keep-alive HTTP(S) connections to one server, one per calling thread."""

    def __init__(self, url: str, *, timeout_s: float, ca_file: Path | None):
        parsed = urllib.parse.urlparse(url if "://" in url else f"http://{url}")
        if parsed.scheme not in DEFAULT_PORTS or not parsed.hostname:
            raise EncoderServerError(
                f"triton_url '{url}': expected http://HOST:PORT or https://HOST:PORT (Triton's "
                f"HTTP endpoint, 8000 by default)", url=url)
        self.url = url
        self._host = parsed.hostname
        self._port = parsed.port or DEFAULT_PORTS[parsed.scheme]
        self._prefix = parsed.path.rstrip("/")
        self._timeout_s = timeout_s
        self._ssl_context: ssl.SSLContext | None = None
        if parsed.scheme == "https":
            self._ssl_context = ssl.create_default_context(
                cafile=str(ca_file) if ca_file is not None else None)
        self._local = threading.local()

    def _connection(self) -> tuple[http.client.HTTPConnection, bool]:
        connection = getattr(self._local, "connection", None)
        if connection is not None:
            return connection, True
        if self._ssl_context is not None:
            connection = http.client.HTTPSConnection(
                self._host, self._port, timeout=self._timeout_s, context=self._ssl_context)
        else:
            connection = http.client.HTTPConnection(self._host, self._port,
                                                    timeout=self._timeout_s)
        self._local.connection = connection
        return connection, False

    def close(self) -> None:
        """Close this thread's connection (the next request opens a new one)."""
        connection = getattr(self._local, "connection", None)
        self._local.connection = None
        if connection is not None:
            connection.close()

    def request(self, method: str, path: str, *, document: dict[str, Any] | None = None,
                binary: bytes = b"") -> _Answer:
        """Send one request and read its answer (one retry if a kept-alive socket is stale)."""
        for attempt in range(2):
            connection, reused = self._connection()
            try:
                return self._exchange(connection, method, path, document, binary)
            except TimeoutError as err:
                self.close()
                raise EncoderTimeoutError(
                    f"Triton server {self.url}: no answer to {method} {path} within "
                    f"{self._timeout_s:g} s (server slow or overloaded); the request was "
                    f"dropped, later ones retry", url=self.url) from err
            except (ConnectionError, http.client.HTTPException, OSError) as err:
                self.close()
                stale_socket = reused and isinstance(
                    err, (ConnectionResetError, BrokenPipeError, http.client.RemoteDisconnected))
                if attempt == 0 and stale_socket:
                    continue
                raise EncoderUnavailableError(
                    f"Triton server {self.url}: cannot reach it ({type(err).__name__}: {err}); "
                    f"start it with 'clip-state serve' or check triton_url; later calls "
                    f"reconnect by themselves", url=self.url) from err
        raise AssertionError("unreachable")

    def _exchange(self, connection: http.client.HTTPConnection, method: str, path: str,
                  document: dict[str, Any] | None, binary: bytes) -> _Answer:
        headers: dict[str, str] = {}
        body: bytes | None = None
        if document is not None:
            header = json.dumps(document).encode("utf-8")
            body = header + binary
            headers["Content-Type"] = "application/octet-stream"
            headers[HEADER_LENGTH] = str(len(header))
        connection.request(method, self._prefix + path, body=body, headers=headers)
        response = connection.getresponse()
        payload = response.read()
        json_length = response.getheader(HEADER_LENGTH)
        split = len(payload)
        if json_length is not None and json_length.isdecimal():
            split = min(int(json_length), len(payload))
        try:
            parsed = load_json(payload[:split] or b"{}", max_chars=MAX_ANSWER_JSON)
        except DocumentError:
            text = payload[:200].decode("utf-8", "replace")
            return _Answer(response.status, {"error": text}, payload)
        if not isinstance(parsed, dict):
            parsed = {"value": parsed}
        return _Answer(response.status, parsed, payload[split:])


def _bytes_tensor(texts: Sequence[str]) -> bytes:
    """Triton's BYTES serialisation: each element as a 4-byte little-endian length + data."""
    encoded = [text.encode("utf-8") for text in texts]
    return b"".join(len(data).to_bytes(4, "little") + data for data in encoded)


class TritonEncoder(IdentifiedEncoder):
    """L2-normalised ``float32`` CLIP embeddings from the Triton server at ``url``
    (``http(s)://HOST:PORT``) serving ``<model>_image`` and optionally ``<model>_text``.

    Args:
        version: ``""`` for the server's newest.
        ca_file: The CAs an ``https://`` server is verified against (default: the system's).
        text_embedder: Encodes prompts when the server has no text model (same weights).
    """

    def __init__(self, url: str, *, model: str = DEFAULT_TRITON_MODEL, version: str = "",
                 timeout_s: float = DEFAULT_TIMEOUT_S, ca_file: Path | None = None,
                 text_embedder: ClipLikeEmbedder | None = None):
        if timeout_s <= 0:
            raise EncoderServerError(f"triton timeout {timeout_s} s: must be positive", url=url)
        self._transport = _HttpTransport(url, timeout_s=timeout_s, ca_file=ca_file)
        self._url = url
        self._model = model
        self._version = str(version)
        self._timeout_s = timeout_s
        self._text_embedder = text_embedder
        self._text_on_server: bool | None = None
        config = self._model_config(image_model_name(model))
        where = f"Triton server {url}, model '{image_model_name(model)}'"
        try:
            self._identity = parse_identity_parameters(config.get("parameters", {}), where=where)
        except ValueError as err:
            raise EncoderServerError(str(err), url=url) from err
        batch = config.get("max_batch_size", 1)
        self._max_batch = max(1, batch if isinstance(batch, int) else 1)
        self._texts = TextEmbeddingCache(self._encode_texts,
                                         embedding_dim=self._identity.embedding_dim)

    def _path(self, model: str, suffix: str) -> str:
        version = f"/versions/{self._version}" if self._version else ""
        return f"/v2/models/{urllib.parse.quote(model)}{version}{suffix}"

    def _model_config(self, model: str) -> dict[str, Any]:
        answer = self._transport.request("GET", self._path(model, "/config"))
        if answer.status != 200:
            raise EncoderUnavailableError(
                f"Triton server {self._url}: no model '{model}' ready ({answer.error}); if the "
                f"server is starting this clears by itself, otherwise check triton_model "
                f"(served: 'clip-state serve --triton-model NAME')", url=self._url)
        return answer.document

    @property
    def url(self) -> str:
        """The server's address, as given."""
        return self._url

    @property
    def identity(self) -> EncoderIdentity:
        """What the server said it serves."""
        return self._identity

    @property
    def device(self) -> str:
        """Where the embeddings are computed, e.g. ``triton:cuda``."""
        return f"triton:{self._identity.device}"

    @property
    def timeout_s(self) -> float:
        """The request timeout."""
        return self._timeout_s

    def crops(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """``(B, H, W, 3)`` ``uint8``: what is sent for ``images`` (resized, centre-cropped)."""
        size = self._identity.preprocess.size
        batch = np.empty((len(images), size[0], size[1], 3), dtype=np.uint8)
        for index, image in enumerate(images):
            batch[index] = crop_resized(check_image(image, index=index), self._identity.preprocess)
        return batch

    def _infer(self, model: str, input_name: str, shape: list[int], datatype: str,
               binary: bytes) -> np.ndarray:
        document = {
            "inputs": [{"name": input_name, "shape": shape, "datatype": datatype,
                        "parameters": {"binary_data_size": len(binary)}}],
            "outputs": [{"name": EMBEDDING_OUTPUT, "parameters": {"binary_data": True}}],
        }
        answer = self._transport.request("POST", self._path(model, "/infer"),
                                         document=document, binary=binary)
        if answer.status != 200:
            message = (f"Triton server {self._url}: model '{model}' refused the request "
                       f"({answer.error})")
            if answer.status in (429, 503) or "unavailable" in answer.error.lower() \
                    or "not found" in answer.error.lower() or "queue" in answer.error.lower():
                raise EncoderUnavailableError(message + "; retrying later is safe", url=self._url)
            raise EncoderServerError(message, url=self._url)
        return self._embedding_output(answer, model, shape[0])

    def _embedding_output(self, answer: _Answer, model: str, rows: int) -> np.ndarray:
        outputs = {entry.get("name"): entry for entry in answer.document.get("outputs", [])}
        entry = outputs.get(EMBEDDING_OUTPUT)
        expected = (rows, self._identity.embedding_dim)
        if entry is None or entry.get("datatype") != "FP32" \
                or tuple(entry.get("shape", ())) != expected:
            raise EncoderServerError(
                f"Triton server {self._url}: model '{model}' answered "
                f"{entry and (entry.get('datatype'), entry.get('shape'))} for output "
                f"'{EMBEDDING_OUTPUT}', expected FP32 {list(expected)}", url=self._url)
        size = int(entry.get("parameters", {}).get("binary_data_size", -1))
        if size != rows * self._identity.embedding_dim * 4 or size > len(answer.binary):
            raise EncoderServerError(f"Triton server {self._url}: model '{model}' sent "
                                     f"{size} bytes of embeddings, expected "
                                     f"{rows * self._identity.embedding_dim * 4}", url=self._url)
        values = np.frombuffer(answer.binary[:size], dtype="<f4").reshape(expected)
        return unit_rows(values)

    def _embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        model = image_model_name(self._model)
        return self._in_batches(self.crops(images), lambda chunk: self._infer(
            model, IMAGE_INPUT, list(chunk.shape), "UINT8",
            np.ascontiguousarray(chunk).tobytes()))

    def _in_batches(self, items: Any, infer: Callable[[Any], np.ndarray]) -> np.ndarray:
        """``infer`` on at most the server's ``max_batch_size`` items at a time, rows joined."""
        return np.concatenate([infer(items[start:start + self._max_batch])
                               for start in range(0, len(items), self._max_batch)], axis=0)

    def _server_has_text_model(self) -> bool:
        if self._text_on_server is None:
            try:
                self._model_config(text_model_name(self._model))
                self._text_on_server = True
            except EncoderUnavailableError:
                if self._text_embedder is None:
                    raise
                self._text_on_server = False
        return self._text_on_server

    def _encode_texts(self, prompts: list[str]) -> np.ndarray:
        if self._server_has_text_model():
            return self._in_batches(prompts, lambda chunk: self._infer(
                text_model_name(self._model), TEXT_INPUT, [len(chunk), 1], "BYTES",
                _bytes_tensor(chunk)))
        embedder = self._text_embedder
        assert embedder is not None
        if not embedder.model_ref.matches(self.model_ref):
            raise ModelLoadError(f"local text encoder runs {embedder.model_ref.describe()} but "
                                 f"Triton server {self._url} serves {self.model_ref.describe()}; "
                                 f"load the same weights locally")
        return unit_rows(embedder.embed_texts(prompts))

    def close(self) -> None:
        """Close the calling thread's connection (a later call reconnects)."""
        self._transport.close()

    def __repr__(self) -> str:
        return f"TritonEncoder({self._identity.model_ref.describe()} at {self._url})"


def server_batch_metrics(metrics_url: str, model: str, *, timeout_s: float = DEFAULT_TIMEOUT_S
                         ) -> dict[str, float]:
    """One model's counters from Triton's metrics endpoint (``http://HOST:8002``) since it
    started: requests, inferences, executions, ``mean_batch``, ``queue_ms``, ``compute_ms``."""
    transport = _HttpTransport(metrics_url, timeout_s=timeout_s, ca_file=None)
    try:
        answer = transport.request("GET", "/metrics")
    finally:
        transport.close()
    text = answer.binary.decode("utf-8", "replace") or str(answer.document.get("error", ""))
    totals: dict[str, float] = {}
    label = f'model="{model}"'
    for line in text.splitlines():
        if line.startswith("nv_inference_") and label in line:
            name = line.split("{", 1)[0]
            totals[name] = totals.get(name, 0.0) + float(line.rsplit(" ", 1)[1])
    requests = totals.get("nv_inference_request_success", 0.0)
    inferences = totals.get("nv_inference_count", 0.0)
    executions = totals.get("nv_inference_exec_count", 0.0)
    per_request = 1e3 * requests if requests else float("inf")
    return {"requests": requests, "inferences": inferences, "executions": executions,
            "mean_batch": inferences / executions if executions else 0.0,
            "queue_ms": totals.get("nv_inference_queue_duration_us", 0.0) / per_request,
            "compute_ms": totals.get("nv_inference_compute_infer_duration_us", 0.0)
            / per_request}
