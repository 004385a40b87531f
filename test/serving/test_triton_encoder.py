"""The Triton encoder over real processes: ``clip-state serve`` on localhost, the HTTP client.

Tests marked ``triton`` start a real PyTriton server (about 10 s each start) and run with
``make test-triton``; the others (server down, slow server, retry gate, model repository)
need no server and run with ``make test``.
"""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from clip_state_recognition.fixture.demo_patrol import DEMO_BAG
from clip_state_recognition.bags.bag_files import iter_image_messages
from clip_state_recognition.cli.main import main
from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.serving.encoder_retry import RetryGate
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.core.model_spec import FIXTURE_DIR, ModelRef, ModelSpec
from clip_state_recognition.core.recognizer_file import load_recognizers
from clip_state_recognition.serving.triton_client import TritonEncoder, server_batch_metrics
from clip_state_recognition.serving.triton_repository import write_triton_repository
from clip_state_recognition.errors import (EncoderServerError, EncoderTimeoutError,
                                           EncoderUnavailableError, ModelLoadError)
from triton_support import REPO_ROOT, ServerProcess, free_ports, triton_python

FIXTURE_RECOGNIZERS = REPO_ROOT / "recognizers" / "fixture"
PROMPTS = ["a photo of an open door", "a photo of a closed door", "a lit ceiling light"]


@pytest.fixture(scope="module")
def local() -> ClipEmbedder:
    return ClipEmbedder(ModelSpec.fixture(), device="cpu")


@pytest.fixture(scope="module")
def demo_frames() -> list[np.ndarray]:
    """Every frame of the demo patrol bag, decoded (640x480)."""
    return [decode_image_message(message) for _, _, message in iter_image_messages(DEMO_BAG)]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> ServerProcess:
    triton_python()
    process = ServerProcess(tmp_path_factory.mktemp("triton") / "serve.log").start()
    yield process
    process.stop()


def _cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(np.asarray(a, np.float64) * np.asarray(b, np.float64), axis=1)


@pytest.mark.triton
def test_server_embeddings_and_decisions_equal_local_torch(server: ServerProcess,
                                                           local: ClipEmbedder,
                                                           demo_frames: list[np.ndarray]
                                                           ) -> None:
    client = TritonEncoder(server.url, timeout_s=10.0)
    assert client.model_ref == local.model_ref
    assert client.logit_scale == pytest.approx(local.logit_scale)
    assert client.embedding_dim == local.embedding_dim
    remote = np.concatenate([client.embed_images(demo_frames[start:start + 32])
                             for start in range(0, len(demo_frames), 32)])
    here = np.concatenate([local.embed_images(demo_frames[start:start + 32])
                           for start in range(0, len(demo_frames), 32)])
    assert remote.shape == here.shape == (len(demo_frames), local.embedding_dim)
    assert remote.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(remote, axis=1), 1.0, atol=1e-5)
    assert _cosines(remote, here).min() >= 0.9999
    recognizers, errors = load_recognizers([FIXTURE_RECOGNIZERS],
                                           expected_model=client.model_ref)
    assert not errors and len(recognizers) == 12
    remote_bank = RecognizerBank.build(recognizers, client)
    local_bank = RecognizerBank.build(recognizers, local)
    remote_states = remote_bank.evaluate_batch(remote) > remote_bank.thresholds
    local_states = local_bank.evaluate_batch(here) > local_bank.thresholds
    assert remote_states.shape == (len(demo_frames), 12)
    assert np.array_equal(remote_states, local_states)


@pytest.mark.triton
def test_text_embeddings_come_from_the_server_once(server: ServerProcess,
                                                   local: ClipEmbedder) -> None:
    client = TritonEncoder(server.url, timeout_s=10.0)
    first = client.embed_texts(PROMPTS + ["ein Foto einer offenen Tür"])
    assert _cosines(first, local.embed_texts(PROMPTS + ["ein Foto einer offenen Tür"])).min() \
        >= 0.9999
    again = client.embed_texts(list(reversed(PROMPTS)))
    assert client.prompts_encoded == 4
    np.testing.assert_array_equal(again[0], first[2])


@pytest.mark.triton
def test_recognizer_for_another_model_is_refused_naming_both(server: ServerProcess,
                                                             tmp_path: Path) -> None:
    client = TritonEncoder(server.url, timeout_s=10.0)
    other = (FIXTURE_RECOGNIZERS / "light_on.yaml").read_text().replace(
        client.model_ref.checkpoint_sha256 or "", "ab" * 32).replace(
        client.model_ref.weights_sha256 or "", "cd" * 32)
    (tmp_path / "light_on.yaml").write_text(other)
    other_model = ModelRef(**yaml.safe_load(other)["model"])
    recognizers, errors = load_recognizers([tmp_path], expected_model=client.model_ref)
    assert recognizers == [] and len(errors) == 1
    message = str(errors[0])
    assert "\n" not in message
    assert other_model.describe() in message and "cdcdcdcd" in message
    assert client.model_ref.describe() in message


@pytest.mark.triton
def test_two_concurrent_clients_get_their_own_correct_results(server: ServerProcess,
                                                              local: ClipEmbedder,
                                                              demo_frames: list[np.ndarray]
                                                              ) -> None:
    halves = {"a": demo_frames[0:120:2], "b": demo_frames[1:120:2]}
    results: dict[str, list[np.ndarray]] = {"a": [], "b": []}
    failures: list[BaseException] = []

    def robot(name: str) -> None:
        try:
            client = TritonEncoder(server.url, timeout_s=10.0)
            results[name] = [client.embed_image(frame) for frame in halves[name]]
        except BaseException as error:  # reported by the assertion below
            failures.append(error)

    threads = [threading.Thread(target=robot, args=(name,)) for name in halves]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not failures
    for name, frames in halves.items():
        assert len(results[name]) == len(frames) == 60
        assert _cosines(np.stack(results[name]), local.embed_images(frames)).min() >= 0.9999
    time.sleep(2.5)
    metrics = server_batch_metrics(server.metrics_url, "clip_state_image")
    assert metrics["inferences"] >= 120 and metrics["executions"] >= 1


@pytest.mark.triton
def test_killed_server_gives_retryable_error_then_same_client_recovers(
        tmp_path: Path, local: ClipEmbedder, demo_frames: list[np.ndarray]) -> None:
    process = ServerProcess(tmp_path / "serve.log").start()
    try:
        client = TritonEncoder(process.url, timeout_s=2.0)
        frame = demo_frames[40]
        before = client.embed_image(frame)
        process.kill()
        started = time.monotonic()
        with pytest.raises(EncoderUnavailableError) as caught:
            client.embed_image(frame)
        assert time.monotonic() - started < client.timeout_s + 1.0
        assert caught.value.retryable and process.url in str(caught.value)
        process.start()
        gate = RetryGate(initial_s=0.2, max_s=1.0)
        deadline = time.monotonic() + 30
        after = None
        while after is None and time.monotonic() < deadline:
            after = gate.attempt(lambda: client.embed_image(frame))
            time.sleep(0.05)
        assert after is not None
        assert float(np.dot(after, before)) >= 0.9999
        assert float(np.dot(after, local.embed_image(frame))) >= 0.9999
    finally:
        process.stop()


@pytest.mark.triton
def test_image_only_server_uses_the_local_text_encoder_of_the_same_weights(
        tmp_path: Path, local: ClipEmbedder) -> None:
    process = ServerProcess(tmp_path / "serve.log", extra=("--no-text-model",)).start()
    try:
        without = TritonEncoder(process.url, timeout_s=5.0)
        with pytest.raises(EncoderUnavailableError, match="clip_state_text"):
            without.embed_texts(PROMPTS)
        client = TritonEncoder(process.url, timeout_s=5.0, text_embedder=local)
        np.testing.assert_allclose(client.embed_texts(PROMPTS), local.embed_texts(PROMPTS),
                                   atol=1e-6)
        other = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
        mismatched = TritonEncoder(process.url, timeout_s=5.0, text_embedder=other)
        with pytest.raises(ModelLoadError) as caught:
            mismatched.embed_texts(PROMPTS)
        message = str(caught.value)
        assert other.model_ref.describe() in message
        assert client.model_ref.describe() in message and "\n" not in message
    finally:
        process.stop()


@pytest.mark.triton
def test_exported_repository_config_is_a_valid_triton_model_config(
        tmp_path: Path, local: ClipEmbedder) -> None:
    folder = write_triton_repository(local, tmp_path / "repo")
    parse = ("import json, sys; from google.protobuf import text_format, json_format; "
             "from tritonclient.grpc import model_config_pb2 as m; "
             "c = text_format.Parse(open(sys.argv[1]).read(), m.ModelConfig()); "
             "print(json.dumps(json_format.MessageToDict(c)))")
    result = subprocess.run([triton_python(), "-c", parse, str(folder / "config.pbtxt")],
                            capture_output=True, text=True, timeout=60, check=True)
    config = json.loads(result.stdout)
    assert config["name"] == "clip_state_image"
    assert config["platform"] == "onnxruntime_onnx"
    assert int(config["maxBatchSize"]) == 32
    assert config["dynamicBatching"]["defaultQueuePolicy"]["maxQueueSize"] == 128
    assert config["parameters"]["clip_state_model_sha256"]["stringValue"] \
        == local.model_ref.checkpoint_sha256


def test_exported_onnx_image_tower_matches_torch(tmp_path: Path, local: ClipEmbedder,
                                                 demo_frames: list[np.ndarray]) -> None:
    onnxruntime = pytest.importorskip("onnxruntime")
    assert main(["triton-repo", str(tmp_path / "repo"), "--model", "fixture-clip",
                 "--model-config", str(FIXTURE_DIR), "--max-batch-size", "8"]) == 0
    folder = tmp_path / "repo" / "clip_state_image"
    assert "max_batch_size: 8" in (folder / "config.pbtxt").read_text()
    session = onnxruntime.InferenceSession(str(folder / "1" / "model.onnx"))
    frames = demo_frames[::23]
    size = local.preprocess_config.size
    from clip_state_recognition.core.preprocess import crop_resized

    crops = np.stack([crop_resized(frame, local.preprocess_config) for frame in frames])
    assert crops.shape == (len(frames), size[0], size[1], 3) and crops.dtype == np.uint8
    exported = session.run(None, {"IMAGE": crops})[0]
    assert _cosines(exported, local.embed_images(frames)).min() >= 0.9999
    assert "clip_state_model_sha256" in (folder / "config.pbtxt").read_text()


def test_server_down_at_start_raises_retryable_error_quickly() -> None:
    port = free_ports(1)[0]
    started = time.monotonic()
    with pytest.raises(EncoderUnavailableError) as caught:
        TritonEncoder(f"http://127.0.0.1:{port}", timeout_s=1.0)
    assert time.monotonic() - started < 2.0
    assert caught.value.retryable
    assert f"127.0.0.1:{port}" in str(caught.value) and "clip-state serve" in str(caught.value)


def test_server_that_never_answers_times_out() -> None:
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    port = listener.getsockname()[1]
    try:
        started = time.monotonic()
        with pytest.raises(EncoderTimeoutError) as caught:
            TritonEncoder(f"http://127.0.0.1:{port}", timeout_s=0.5)
        elapsed = time.monotonic() - started
        assert 0.4 <= elapsed < 2.0
        assert caught.value.retryable and "0.5 s" in str(caught.value)
    finally:
        listener.close()


def test_bad_url_is_a_configuration_error() -> None:
    with pytest.raises(EncoderServerError) as caught:
        TritonEncoder("ftp://robot-lab:21")
    assert not caught.value.retryable and "triton_url" in str(caught.value)


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_retry_gate_backs_off_exponentially_and_resets_on_success() -> None:
    clock = FakeClock()
    gate = RetryGate(initial_s=0.5, max_s=2.0, clock=clock)
    down = EncoderUnavailableError("Triton server http://x:1: cannot reach it", url="http://x:1")
    calls: list[float] = []

    def failing() -> None:
        calls.append(clock.now)
        raise down

    assert gate.attempt(failing) is None
    assert gate.attempt(failing) is None
    assert len(calls) == 1 and not gate.ready()
    delays = []
    for _ in range(4):
        clock.now += gate.delay_s()
        gate.attempt(failing)
        delays.append(calls[-1] - calls[-2])
    assert delays == [0.5, 1.0, 2.0, 2.0]
    assert "cannot reach it" in gate.describe() and "failure 5" in gate.describe()
    clock.now += gate.delay_s()
    assert gate.attempt(lambda: "embedded") == "embedded"
    assert gate.failures == 0 and gate.ready() and gate.describe() == "encoder server reachable"


def test_retry_gate_passes_configuration_errors_through() -> None:
    gate = RetryGate()
    wrong = EncoderServerError("Triton server http://x:1: not a clip-state encoder",
                               url="http://x:1")

    def misconfigured() -> None:
        raise wrong

    with pytest.raises(EncoderServerError):
        gate.attempt(misconfigured)
    assert gate.failures == 0


def test_model_ref_of_client_is_what_the_parameters_say() -> None:
    from clip_state_recognition.core.embedders import EncoderIdentity
    from clip_state_recognition.core.preprocess import PreprocessConfig
    from clip_state_recognition.serving.triton_protocol import (identity_parameters,
                                                              parse_identity_parameters)

    identity = EncoderIdentity(model_ref=ModelRef("ViT-B-32", "openai", None), embedding_dim=512,
                               logit_scale=100.0, preprocess=PreprocessConfig(), device="cuda")
    wire = {key: {"string_value": value} for key, value in identity_parameters(identity).items()}
    assert parse_identity_parameters(wire, where="test") == identity
    del wire["clip_state_model_sha256"]
    with pytest.raises(ValueError, match="clip_state_model_sha256"):
        parse_identity_parameters(wire, where="server x")
