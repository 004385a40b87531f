"""A real ``clip-state serve`` process on localhost for the Triton tests (no ROS, no network).

The server runs under the interpreter of ``make triton-venv`` (PyTriton needs numpy<2), named
by ``CLIP_STATE_TRITON_PYTHON`` (``make test-triton`` sets it) or found at
``.venv-triton/bin/python``; the tests that need it are skipped when neither exists.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

from clip_state_recognition.core.model_spec import FIXTURE_DIR
from clip_state_recognition.serving.triton_client import TritonEncoder
from clip_state_recognition.serving.triton_protocol import DEFAULT_TRITON_MODEL, text_model_name
from clip_state_recognition.errors import EncoderUnavailableError

REPO_ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 90.0


def triton_python() -> str:
    """The server's interpreter, or skip the test."""
    named = os.environ.get("CLIP_STATE_TRITON_PYTHON")
    candidate = Path(named) if named else REPO_ROOT / ".venv-triton" / "bin" / "python"
    if not candidate.exists():
        pytest.skip("no Triton server environment: run 'make test-triton' (or set "
                    "CLIP_STATE_TRITON_PYTHON to .venv-triton/bin/python)")
    return str(candidate)


def free_ports(count: int) -> list[int]:
    """``count`` TCP ports free on 127.0.0.1 right now (ephemeral range)."""
    sockets = []
    for _ in range(count):
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.bind(("127.0.0.1", 0))
        sockets.append(sock)
    ports = [sock.getsockname()[1] for sock in sockets]
    for sock in sockets:
        sock.close()
    return ports


class ServerProcess:
    """``clip-state serve`` on the fixture model in its own process group."""

    def __init__(self, log_path: Path, *, ports: list[int] | None = None,
                 extra: tuple[str, ...] = ()):
        self.http_port, self.grpc_port, self.metrics_port = ports or free_ports(3)
        self.log_path = log_path
        self.extra = extra
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        """The HTTP endpoint."""
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def metrics_url(self) -> str:
        """The Prometheus endpoint."""
        return f"http://127.0.0.1:{self.metrics_port}"

    def start(self) -> ServerProcess:
        """Start the server and wait until its image model (and text model, if served) answer."""
        command = [triton_python(), "-m", "clip_state_recognition.cli.main", "serve",
                   "--model", "fixture-clip", "--model-config", str(FIXTURE_DIR),
                   "--device", "cpu", "--http-port", str(self.http_port),
                   "--grpc-port", str(self.grpc_port), "--metrics-port",
                   str(self.metrics_port), *self.extra]
        env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), OMP_NUM_THREADS="1")
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                            env=env, cwd=REPO_ROOT, start_new_session=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise AssertionError(f"clip-state serve exited with {self.process.returncode}:"
                                     f"\n{self.log_path.read_text(errors='replace')[-3000:]}")
            try:
                TritonEncoder(self.url, timeout_s=2.0).close()
                if "--no-text-model" in self.extra or self._text_model_ready():
                    return self
            except EncoderUnavailableError:
                pass
            time.sleep(0.5)
        self.kill()
        raise AssertionError(f"clip-state serve not ready after {START_TIMEOUT_S} s:\n"
                             f"{self.log_path.read_text(errors='replace')[-3000:]}")

    def _text_model_ready(self) -> bool:
        """Whether the text model is loaded (it may come up after the image model)."""
        ready = f"{self.url}/v2/models/{text_model_name(DEFAULT_TRITON_MODEL)}/ready"
        try:
            with urllib.request.urlopen(ready, timeout=2.0) as answer:
                return bool(answer.status == 200)
        except OSError:
            return False

    def kill(self) -> None:
        """SIGKILL the server and its tritonserver child (a crash, not a clean stop)."""
        if self.process is None:
            return
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait(timeout=30)
        self.process = None
        time.sleep(0.5)

    def stop(self) -> None:
        """SIGTERM (a clean stop), then SIGKILL whatever is left."""
        if self.process is None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            pass
        self.kill()
