"""The labelling page's HTTP server (``http.server``). Routes (anything else is a 404; a bad
request never writes anything):

- ``GET /`` the page; ``GET /static/<file>`` its CSS and JavaScript;
- ``GET /api/session`` the bag's frame times, the labels in the file and recognizer margins;
- ``GET /api/frame/<i>``, ``GET /api/thumb/<i>`` frame ``i`` as JPEG, full size or small;
- ``POST /api/labels`` the page's label JSON (:mod:`.label_json`), validated and saved.

Errors are ``{"error": message}`` with a 4xx status. On loopback, requests whose ``Host`` is
not a loopback name are refused (DNS rebinding).
"""

from __future__ import annotations

import ipaddress
import json
import socket
import sys
import threading
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import unquote, urlsplit

from clip_state_recognition.core.safe_documents import load_json
from clip_state_recognition.errors import (ClipStateError, DatasetError, DocumentError,
                                           LabelRequestError)
from clip_state_recognition.labeler.frame_images import FrameImages
from clip_state_recognition.labeler.label_json import (LabelsFile, laps_from_bag_start,
                                                       page_labels, truth_from_page)
from clip_state_recognition.labeler.sources import BagFrames, RecognizerTrack

STATIC_TYPES = {".html": "text/html; charset=utf-8", ".css": "text/css; charset=utf-8",
                ".js": "text/javascript; charset=utf-8", ".png": "image/png"}
MAX_BODY_BYTES = 8 * 1024 * 1024
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is this machine only."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


@dataclass
class LabelerApp:
    """What the server serves: a bag's frames, its labels file and the recognizer tracks."""

    frames: BagFrames
    labels: LabelsFile
    tracks: Sequence[RecognizerTrack] = ()
    model: str = ""
    images: FrameImages = field(init=False)
    static: dict[str, bytes] = field(init=False)
    save_lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.images = FrameImages(self.frames)
        folder = resources.files("clip_state_recognition.labeler") / "static"
        self.static = {entry.name: entry.read_bytes() for entry in folder.iterdir()
                       if entry.is_file() and "." + entry.name.rsplit(".", 1)[-1] in STATIC_TYPES}

    @property
    def bag_name(self) -> str:
        """The bag folder's name (written as ``bag`` in the labels)."""
        return self.frames.bag.name

    def session(self) -> dict[str, Any]:
        """The ``/api/session`` document."""
        start = self.frames.start_ns
        try:
            truth, labels_error = self.labels.read(), ""
        except DatasetError as err:
            truth, labels_error = None, str(err)
        return {
            "bag": self.bag_name, "bag_path": str(self.frames.bag), "topic": self.frames.topic,
            "start_ns": str(start),
            "offsets_ns": [stamp - start for stamp in self.frames.bag_times_ns],
            "times": [(stamp - start) / 1e9 for stamp in self.frames.bag_times_ns],
            "labels_path": str(self.labels.path), "labels_exists": self.labels.path.exists(),
            "labels_error": labels_error, "labels": page_labels(truth, start_ns=start),
            "model": self.model, "recognizers": [asdict(track) for track in self.tracks],
        }

    def save(self, body: Any) -> dict[str, Any]:
        """The ``POST /api/labels`` answer: validate and write the page's labels, keeping laps."""
        start = self.frames.start_ns
        with self.save_lock:
            try:
                earlier = self.labels.read()
            except DatasetError:
                earlier = None
            truth = truth_from_page(body, start_ns=start, bag_name=self.bag_name,
                                    laps=laps_from_bag_start(earlier, start_ns=start))
            try:
                backup = self.labels.save(truth)
            except DatasetError as err:
                raise LabelRequestError(str(err), status=409) from err
        return {"path": str(self.labels.path), "backup": None if backup is None else str(backup),
                "states": list(truth.states)}


def _json_answer(document: Any, status: int = HTTPStatus.OK) -> tuple[int, bytes, str]:
    return status, json.dumps(document).encode("utf-8"), "application/json"


def _frame_index(text: str) -> int:
    if not text.isdecimal() or len(text) > 12:
        raise LabelRequestError(f"frame index '{text}' is not a non-negative integer")
    return int(text)


class LabelerHandler(BaseHTTPRequestHandler):
    """Answers the page's requests from the server's :class:`LabelerApp`."""

    server: LabelerServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # base signature
        """Quiet: errors are answered, not logged."""

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store" if "json" in content_type else "max-age=3600")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _route(self) -> tuple[int, bytes, str]:
        app = self.server.app
        raw_path = urlsplit(self.path).path
        path = unquote(raw_path)
        if ".." in path.split("/") or "\\" in path or "\x00" in path:
            raise LabelRequestError(f"path '{raw_path}' leaves the page; only /, /static/... "
                                    "and /api/... are served", status=404)
        if self.command == "POST":
            if path != "/api/labels":
                raise LabelRequestError(f"POST {path}: only /api/labels takes a POST", status=405)
            return _json_answer(app.save(self._read_json()))
        if path in ("/", "/index.html"):
            return HTTPStatus.OK, app.static["index.html"], STATIC_TYPES[".html"]
        if path.startswith("/static/"):
            name = path[len("/static/"):]
            if name not in app.static:
                raise LabelRequestError(f"no static file '{name}'; the page has "
                                        f"{', '.join(sorted(app.static))}", status=404)
            return (HTTPStatus.OK, app.static[name], STATIC_TYPES["." + name.rsplit(".", 1)[-1]])
        if path == "/api/session":
            return _json_answer(app.session())
        for prefix, reader in (("/api/frame/", app.images.full),
                               ("/api/thumb/", app.images.thumbnail)):
            if path.startswith(prefix):
                return HTTPStatus.OK, reader(_frame_index(path[len(prefix):])), "image/jpeg"
        raise LabelRequestError(f"nothing at '{path}'; the page is at /", status=404)

    def _read_json(self) -> Any:
        if "application/json" not in self.headers.get("Content-Type", ""):
            raise LabelRequestError("POST /api/labels needs Content-Type: application/json",
                                    status=415)
        length_text = self.headers.get("Content-Length")
        if length_text is None or not length_text.isdecimal():
            raise LabelRequestError("POST /api/labels needs a Content-Length", status=411)
        length = int(length_text)
        if length > MAX_BODY_BYTES:
            raise LabelRequestError(f"label JSON of {length} bytes is larger than "
                                    f"{MAX_BODY_BYTES}", status=413)
        try:
            return load_json(self.rfile.read(length), max_chars=MAX_BODY_BYTES)
        except DocumentError as err:
            raise LabelRequestError(f"label JSON does not parse: {err.problem}") from err

    def _host_allowed(self) -> bool:
        if not self.server.loopback_only:
            return True
        host = self.headers.get("Host", "")
        name = host.rsplit(":", 1)[0] if not host.startswith("[") else host[1:host.find("]")]
        return name in LOOPBACK_NAMES

    def _answer(self) -> tuple[int, bytes, str]:
        try:
            if not self._host_allowed():
                raise LabelRequestError(f"Host '{self.headers.get('Host')}' is not this machine; "
                                        "open the page at the printed URL", status=403)
            return self._route()
        except LabelRequestError as err:
            status, message = err.status, str(err)
        except ClipStateError as err:
            status, message = HTTPStatus.UNPROCESSABLE_ENTITY, str(err)
        except Exception as err:  # the server answers; it never hands a traceback out
            print(f"clip-state label: {self.command} {self.path}: {type(err).__name__}: {err}",
                  file=sys.stderr)
            status = HTTPStatus.INTERNAL_SERVER_ERROR
            message = (f"internal error ({type(err).__name__}); see the terminal running "
                       "clip-state label")
        return _json_answer({"error": message}, status)

    def _handle(self) -> None:
        """Answer a GET, a HEAD (like a GET, without the body) or a POST (``/api/labels``)."""
        status, body, content_type = self._answer()
        try:
            self._send(status, body, content_type)
        except ConnectionError:
            self.close_connection = True  # the page moved on (a newer frame was asked for)

    do_GET = do_HEAD = do_POST = _handle  # http.server's naming

    def _refuse(self) -> None:
        self._send(*_json_answer({"error": f"{self.command} is not served; use GET, or POST "
                                           "/api/labels"}, HTTPStatus.METHOD_NOT_ALLOWED))

    do_PUT = do_DELETE = do_PATCH = _refuse  # http.server's naming


class LabelerServer(ThreadingHTTPServer):
    """A threading HTTP server holding the :class:`LabelerApp` its handlers answer from."""

    daemon_threads = True

    def __init__(self, app: LabelerApp, *, host: str, port: int):
        self.app = app
        self.loopback_only = is_loopback(host)
        if ":" in host:
            self.address_family = socket.AF_INET6
        super().__init__((host, port), LabelerHandler)

    @property
    def url(self) -> str:
        """The page's address."""
        address, port = self.server_address[:2]
        host = address.decode() if isinstance(address, bytes) else str(address)
        return f"http://{f'[{host}]' if ':' in host else host}:{port}/"

