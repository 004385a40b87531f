"""``state_recognizer``: the live node beside a patrol; one embedding per frame, every state.

::

    ros2 run clip_state_recognition state_recognizer --ros-args \\
        -p image_topic:=/head_camera/rgb/image_raw -p recognizers:="['/path/to/dir']"

Thin glue over the core (:mod:`clip_state_recognition.usecases.scoring`): an inference thread
takes the newest image from the subscription whenever it is free
(:mod:`~clip_state_recognition.ros.pulled_subscription`: history depth 1, frames it has no
time for are never converted to Python), decodes it with the shared decoder, embeds it once,
scores every recognizer with one matrix product, applies the optional stability filters and
publishes. The executor only serves services, parameters and timers.

Topics (``P`` is ``state_prefix``, default ``/state``):
  * ``P/<name>`` ``std_msgs/Bool``, reliable + transient local: late subscribers get the
    current state at once. ``P/<name>/score`` ``std_msgs/Float32``: the margin
    ``e - C_thre`` (with ``publish_scores``).
  * ``~/states`` ``diagnostic_msgs/DiagnosticArray``: one per processed frame, with the
    image's header; one status per recognizer (``name``; ``message`` ``true``/``false``;
    values ``state``, ``raw_state``, ``score``, ``threshold``, ``margin``).
  * ``/diagnostics``: input and processed rates, dropped and bad frames, latency, model,
    device and every recognizer's last state, score and age; stale input is a warning.
    Frames the publisher sent while the model was busy count as dropped (from the
    publication sequence numbers, while the topic has one publisher).

Services (``std_srvs/Trigger``): ``~/recognize`` answers (JSON in ``message``) with every
state for the next decodable frame received after the request; ``~/reload`` re-reads the
recognizer files. Setting ``recognizers`` at run time reloads too; only new prompts are
encoded.

Parameters (every one described by ``ros2 param describe``; ``config/state_recognition.yaml``
lists them with their defaults): the image topic, ``compressed``, ``image_reliability``
(``best_effort`` default, history depth 1), ``recognizers``, ``model_name`` /
``model_pretrained`` / ``model_checkpoint`` / ``model_config``, ``device``, ``precision``,
``max_rate_hz``, ``state_prefix``, ``publish_scores``, ``hysteresis`` and
``consecutive_frames`` (node defaults; per recognizer ``stability.<name>.hysteresis`` and
``stability.<name>.consecutive_frames``), ``recognize_timeout_s``, ``stale_input_s``. Large raw
frames on one host travel best through shared memory: ``config/fastdds_large_shm.xml``.

Exit status: 0 after Ctrl-C or SIGTERM; 2 when the node cannot start (no valid recognizer,
model not loadable, bad parameter value), with one fatal line naming the cause.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Bool, Float32
from std_srvs.srv import Trigger

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.errors import ClipStateError, ImageDecodeError
from clip_state_recognition.usecases.scoring import (
    FramePipeline,
    ProcessedFrame,
    RateLimiter,
    resolve_recognizer_paths,
    results_table,
)
from clip_state_recognition.core.image_decode import ImageFieldError
from clip_state_recognition.core.model_spec import DEFAULT_MODEL_NAME, DEFAULT_PRETRAINED, ModelSpec
from clip_state_recognition.core.recognizer_file import Recognizer, load_recognizers
from clip_state_recognition.ros.pulled_subscription import PulledSubscription
from clip_state_recognition.core.runtime_stats import (
    FaultThrottle,
    RuntimeStats,
    SequenceGaps,
    StatsSnapshot,
)
from clip_state_recognition.core.stability import StabilityConfig, StateFilterBank

PACKAGE = "clip_state_recognition"
NODE_NAME = "state_recognizer"
EXIT_STARTUP_FAILED = 2
RELIABILITIES = {"best_effort": ReliabilityPolicy.BEST_EFFORT,
                 "reliable": ReliabilityPolicy.RELIABLE}
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
RAW_TYPE = "sensor_msgs/msg/Image"
FAULT_REPORT_PERIOD_S = 5.0
TAKE_TIMEOUT_S = 0.2
"""How long the inference thread waits for a frame before it checks for shutdown."""
RATE_PROBE_S = 0.5
"""While max_rate_hz holds frames back longer than this, the topic is looked at this often."""
TOPIC_TYPE_CHECK_S = 2.0
"""How often an idle node checks which message type its image topic carries."""
INHERIT_HYSTERESIS = -1.0
INHERIT_FRAMES = 0

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
AGGREGATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)


def share_directory() -> Path | None:
    """The package's installed share folder, or the source tree when running from it."""
    try:
        from ament_index_python.packages import PackageNotFoundError, \
            get_package_share_directory
        try:
            return Path(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, OSError):
            pass
    except ImportError:
        pass
    source_tree = Path(__file__).resolve().parents[2]
    return source_tree if (source_tree / "package.xml").is_file() else None


def default_recognizers() -> list[str]:
    """The shipped recognizers for the default model (``recognizers/vit_b32``)."""
    share = share_directory()
    folder = share / "recognizers" / "vit_b32" if share is not None else None
    return [str(folder)] if folder is not None and folder.is_dir() else ["recognizers/vit_b32"]


def _descriptor(description: str, *, read_only: bool = False,
                float_range: tuple[float, float] | None = None,
                int_range: tuple[int, int] | None = None,
                constraints: str = "") -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description, read_only=read_only,
                                     additional_constraints=constraints)
    if float_range is not None:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0)]
        descriptor.dynamic_typing = True
        descriptor.additional_constraints = ("a number (integer or floating point) in "
                                             f"[{float_range[0]:g}, {float_range[1]:g}]")
    if int_range is not None:
        descriptor.integer_range = [IntegerRange(from_value=int_range[0],
                                                 to_value=int_range[1], step=1)]
    return descriptor


RESTART = " Read-only: needs a restart."
PARAMETERS: tuple[tuple[str, Any, ParameterDescriptor], ...] = (
    ("image_topic", "/camera/image_raw", _descriptor(
        "Camera topic (sensor_msgs/Image, or CompressedImage, see 'compressed')." + RESTART,
        read_only=True)),
    ("compressed", False, _descriptor(
        "Subscribe sensor_msgs/CompressedImage (JPEG/PNG). When false, a topic named "
        "'.../compressed' or advertised only as CompressedImage is also taken as compressed."
        + RESTART, read_only=True)),
    ("image_reliability", "best_effort", _descriptor(
        "Image QoS reliability (history keep-last 1, volatile)." + RESTART,
        read_only=True, constraints="best_effort or reliable")),
    ("recognizers", None, _descriptor(
        "Recognizer files and/or directories of *.yaml files; relative paths are looked up "
        "in the working directory, then in the package's share folder. Setting it reloads.")),
    ("model_name", DEFAULT_MODEL_NAME, _descriptor(
        "open_clip model name (with model_config: the name recorded in recognizer files)."
        + RESTART, read_only=True)),
    ("model_pretrained", DEFAULT_PRETRAINED, _descriptor(
        "open_clip pretrained tag; '' or 'none' for random init; with model_checkpoint the "
        "file is a local copy of this tag's weights ('none' for other weights); ignored "
        "with a model config." + RESTART, read_only=True)),
    ("model_checkpoint", "", _descriptor(
        "Local weights file for the model ('' for none)." + RESTART, read_only=True)),
    ("model_config", "", _descriptor(
        "Local open_clip model-config JSON or local-dir folder ('' for none)." + RESTART,
        read_only=True)),
    ("device", "auto", _descriptor(
        "Where the model runs: auto (CUDA when available), cpu or cuda." + RESTART,
        read_only=True, constraints="auto, cpu or cuda")),
    ("precision", "fp32", _descriptor(
        "Model precision: fp32, fp16 (CUDA only) or bf16." + RESTART, read_only=True,
        constraints="fp32, fp16 or bf16")),
    ("max_rate_hz", 0.0, _descriptor(
        "Process at most this many frames per second (0: as fast as the model goes).",
        float_range=(0.0, 1000.0))),
    ("state_prefix", "/state", _descriptor(
        "States are published on <state_prefix>/<name>." + RESTART, read_only=True)),
    ("publish_scores", True, _descriptor(
        "Also publish the margin e - C_thre on <state_prefix>/<name>/score (Float32)."
        + RESTART, read_only=True)),
    ("hysteresis", 0.0, _descriptor(
        "Default hysteresis band on the margin (0: off, the paper's rule). Per recognizer: "
        "stability.<name>.hysteresis.", float_range=(0.0, 1.0))),
    ("consecutive_frames", 1, _descriptor(
        "Default number of agreeing frames before a change is published (1: off). Per "
        "recognizer: stability.<name>.consecutive_frames.", int_range=(1, 1000))),
    ("recognize_timeout_s", 5.0, _descriptor(
        "How long ~/recognize waits for a fresh decodable frame.", float_range=(0.1, 600.0))),
    ("stale_input_s", 2.0, _descriptor(
        "Diagnostics warn when no image arrived for this long.", float_range=(0.1, 3600.0))),
)


@dataclass
class _Frame:
    sequence: int
    message: Any
    received_at: float


@dataclass
class _Waiter:
    after_sequence: int
    event: threading.Event = field(default_factory=threading.Event)
    answer: str = ""


@dataclass
class _Outputs:
    state: Any
    score: Any | None


def check_number(parameter: Parameter, descriptor: ParameterDescriptor) -> str | None:
    """Why ``parameter`` is not a number in its descriptor's range, or ``None`` if it is.

    Floating-point parameters accept integers too (``-p max_rate_hz:=5``), so they are
    declared with dynamic typing and checked here instead of by rclpy.
    """
    if not descriptor.floating_point_range:
        return None
    bounds = descriptor.floating_point_range[0]
    if parameter.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER):
        return (f"parameter {parameter.name} must be a number in [{bounds.from_value:g}, "
                f"{bounds.to_value:g}], got {parameter.value!r}")
    if not bounds.from_value <= float(parameter.value) <= bounds.to_value:
        return (f"parameter {parameter.name} must lie in [{bounds.from_value:g}, "
                f"{bounds.to_value:g}], got {parameter.value}")
    return None


def _age_s(received_ns: int | None) -> float:
    """Seconds since the middleware received a message (0 when it gave no time)."""
    if not received_ns:
        return 0.0
    return max(0.0, (time.time_ns() - received_ns) / 1e9)


def _kv(key: str, value: Any) -> KeyValue:
    if value is None:
        text = "n/a"
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, bool):
        text = "true" if value else "false"
    else:
        text = str(value)
    return KeyValue(key=key, value=text)


class StateRecognizerNode(Node):
    """Subscribes a camera, publishes every recognizer's state (see the module docstring).

    Raises:
        ClipStateError: at construction, when no recognizer is valid, the model cannot be
            loaded or a parameter value is not allowed.
    """

    def __init__(self, **node_options: Any):
        super().__init__(NODE_NAME, **node_options)
        self._declare_parameters()
        self._topic = self._string("image_topic")
        self._prefix = self._string("state_prefix").rstrip("/") or "/state"
        self._publish_scores = bool(self.get_parameter("publish_scores").value)
        self._spec = self._model_spec()
        self._device = self._choice("device", ("auto", "cpu", "cuda"))
        self._precision = self._choice("precision", ("fp32", "fp16", "bf16"))
        self._reliability = RELIABILITIES[self._choice("image_reliability",
                                                       tuple(RELIABILITIES))]
        self._reload_lock = threading.RLock()
        self._outputs_lock = threading.Lock()
        self._waiters_lock = threading.Lock()
        self._outputs: dict[str, _Outputs] = {}
        self._waiters: list[_Waiter] = []
        self._load_errors: list[str] = []
        self._sequence = 0
        self._stats = RuntimeStats()
        self._faults = FaultThrottle(FAULT_REPORT_PERIOD_S)
        self._limiter = RateLimiter(float(self.get_parameter("max_rate_hz").value))
        self._gaps = SequenceGaps()
        self._stopping = threading.Event()

        self._embedder = self._load_model()
        recognizers = self._read_recognizers(self._recognizer_paths())
        before = self._embedder.prompts_encoded
        bank = RecognizerBank.build(recognizers, self._embedder)
        self._pipeline = FramePipeline(self._embedder, bank, filters=StateFilterBank())
        self._apply_recognizers(bank)
        self.get_logger().info(
            f"model {self._embedder.model_ref.describe()} on {self._embedder.device} "
            f"({self._precision}); {len(bank)} recognizer(s), "
            f"{self._embedder.prompts_encoded - before} prompt(s) encoded: "
            f"{', '.join(bank.names)}")
        self._connect()
        self._worker = threading.Thread(target=self._run_inference, name="inference",
                                        daemon=True)
        self._worker.start()

    # --- start-up -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        for name, default, descriptor in PARAMETERS:
            self.declare_parameter(name, default_recognizers() if default is None else default,
                                   descriptor)
            problem = check_number(self.get_parameter(name), descriptor)
            if problem:
                raise ClipStateError(problem)

    def _connect(self) -> None:
        """Create the aggregate, diagnostics, subscription, services and timers."""
        self._aggregate = self.create_publisher(DiagnosticArray, "~/states", AGGREGATE_QOS)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._image_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                     reliability=self._reliability,
                                     durability=qos_profile_sensor_data.durability)
        self._compressed = bool(self.get_parameter("compressed").value) \
            or self._topic.rstrip("/").endswith("/compressed")
        self._follow_type = not self.get_parameter("compressed").value
        self._type_checked_at = time.monotonic()
        self._images = self._subscribe(self._compressed)
        # One group per service: a pending ~/recognize never blocks frames or ~/reload.
        self.create_service(Trigger, "~/recognize", self._on_recognize,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, "~/reload", self._on_reload,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(1.0, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_changed)

    def _string(self, name: str) -> str:
        return str(self.get_parameter(name).value)

    def _choice(self, name: str, choices: Sequence[str]) -> str:
        value = self._string(name)
        if value not in choices:
            raise ClipStateError(f"parameter {name}: '{value}' is not one of "
                                 f"{', '.join(choices)}")
        return value

    def _model_spec(self) -> ModelSpec:
        checkpoint = self._string("model_checkpoint").strip()
        config = self._string("model_config").strip()
        pretrained = self._string("model_pretrained").strip()
        # A checkpoint with a pretrained tag is a local copy of the tag's weights.
        return ModelSpec(name=self._string("model_name") or DEFAULT_MODEL_NAME,
                         pretrained=None if config or pretrained.lower() in ("", "none")
                         else pretrained,
                         checkpoint=Path(checkpoint).expanduser() if checkpoint else None,
                         config=Path(config).expanduser() if config else None)

    def _recognizer_paths(self, value: Any = None) -> list[Path]:
        values = self.get_parameter("recognizers").value if value is None else value
        return resolve_recognizer_paths(list(values or []), share_dir=share_directory())

    def _read_recognizers(self, paths: Sequence[Path]) -> list[Recognizer]:
        """Load the files, log one error per broken file; raise if none is valid."""
        model = self._embedder.model_ref
        recognizers, errors = load_recognizers(paths, expected_model=model)
        self._load_errors = [str(error) for error in errors]
        for error in errors:
            self.get_logger().error(f"recognizer skipped: {error}")
        for recognizer in recognizers:
            if not recognizer.fitted:
                self.get_logger().warning(
                    f"recognizer '{recognizer.name}' ({recognizer.source}) is not fitted: its "
                    "threshold is a placeholder; fit it on labelled images (clip-state "
                    "optimize) before trusting it")
        if not recognizers:
            listed = ", ".join(str(path) for path in paths) or "(none given)"
            raise ClipStateError(
                f"no valid recognizer in {listed} for model {model.describe()}"
                + (f" ({len(errors)} rejected, see above)" if errors else "")
                + "; set the recognizers parameter to recognizer files or folders")
        return recognizers

    def _load_model(self) -> Any:
        self.get_logger().info(f"loading model {self._spec.model_ref().describe()} ...")
        from clip_state_recognition.core.embedding import ClipEmbedder

        return ClipEmbedder(self._spec, device=self._device, precision=self._precision)

    def _subscribe(self, compressed: bool) -> PulledSubscription:
        message_type = CompressedImage if compressed else Image
        return PulledSubscription(self, message_type, self._topic, self._image_qos)

    # --- recognizers, publishers and stability ----------------------------------------------

    def _apply_recognizers(self, bank: RecognizerBank) -> None:
        """Make the outputs and stability parameters of ``bank`` and start scoring with it."""
        for name in bank.names:
            for key, default, constraints in (
                    ("hysteresis", INHERIT_HYSTERESIS, (-1.0, 1.0)),
                    ("consecutive_frames", INHERIT_FRAMES, (0, 1000))):
                parameter = f"stability.{name}.{key}"
                if not self.has_parameter(parameter):
                    is_float = isinstance(default, float)
                    descriptor = _descriptor(
                        f"{key} of recognizer '{name}' ({default}: use the node default).",
                        float_range=constraints if is_float else None,
                        int_range=None if is_float else constraints)
                    self.declare_parameter(parameter, default, descriptor)
                    problem = check_number(self.get_parameter(parameter), descriptor)
                    if problem:
                        self.get_logger().error(f"{problem}; using the node default")
                        self.set_parameters([Parameter(parameter, value=default)])
        with self._outputs_lock:
            for name in list(self._outputs):
                if name not in bank.names:
                    outputs = self._outputs.pop(name)
                    self.destroy_publisher(outputs.state)
                    if outputs.score is not None:
                        self.destroy_publisher(outputs.score)
            for name in bank.names:
                if name not in self._outputs:
                    topic = f"{self._prefix}/{name}"
                    self._outputs[name] = _Outputs(
                        state=self.create_publisher(Bool, topic, STATE_QOS),
                        score=self.create_publisher(Float32, f"{topic}/score", STATE_QOS)
                        if self._publish_scores else None)
            self._pipeline.swap_bank(bank)
        self._configure_stability()
        self._stats.forget_recognizers_except(bank.names)

    def _stability_config(self, name: str | None = None) -> StabilityConfig:
        """The node default, or recognizer ``name``'s own settings where it has them."""
        hysteresis = float(self.get_parameter("hysteresis").value)
        frames = int(self.get_parameter("consecutive_frames").value)
        if name is not None:
            own_hysteresis = float(self.get_parameter(f"stability.{name}.hysteresis").value)
            own_frames = int(self.get_parameter(f"stability.{name}.consecutive_frames").value)
            hysteresis = hysteresis if own_hysteresis < 0 else own_hysteresis
            frames = frames if own_frames < 1 else own_frames
        return StabilityConfig(hysteresis=hysteresis, consecutive_frames=frames)

    def _configure_stability(self) -> None:
        names = self._pipeline.bank.names
        self._pipeline.filters.configure(self._stability_config(), {
            name: self._stability_config(name) for name in names
            if self.has_parameter(f"stability.{name}.consecutive_frames")})

    def reload(self, value: Any = None) -> tuple[bool, str]:
        """Re-read the recognizer files; returns ``(success, message)`` for a service answer."""
        with self._reload_lock:
            paths = self._recognizer_paths(value)
            try:
                recognizers = self._read_recognizers(paths)
                before = self._embedder.prompts_encoded
                bank = RecognizerBank.build(recognizers, self._embedder)
            except ClipStateError as error:
                kept = ", ".join(self._pipeline.bank.names)
                return False, f"reload failed, still running {kept}: {error}"
            encoded = self._embedder.prompts_encoded - before
            self._apply_recognizers(bank)
        message = (f"loaded {len(bank)} recognizer(s): {', '.join(bank.names)}; "
                   f"{len(bank.prompt_texts)} prompt(s), {encoded} newly encoded, "
                   f"{len(bank.prompt_texts) - encoded} cached")
        if self._load_errors:
            message += f"; {len(self._load_errors)} rejected: " + " | ".join(self._load_errors)
        self.get_logger().info(message)
        return True, message

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if self.has_parameter(parameter.name):
                problem = check_number(parameter, self.describe_parameter(parameter.name))
                if problem:
                    return SetParametersResult(successful=False, reason=problem)
            if parameter.name == "recognizers":
                values = parameter.value
                if parameter.type_ != Parameter.Type.STRING_ARRAY or not values:
                    return SetParametersResult(
                        successful=False,
                        reason="recognizers must be a non-empty list of files or folders")
                if not hasattr(self, "_embedder"):
                    continue
                recognizers, errors = load_recognizers(
                    self._recognizer_paths(values),
                    expected_model=self._embedder.model_ref)
                if not recognizers:
                    return SetParametersResult(
                        successful=False, reason="no valid recognizer: "
                        + " | ".join(str(error) for error in errors))
        return SetParametersResult(successful=True)

    def _parameters_changed(self, parameters: list[Parameter]) -> None:
        if not hasattr(self, "_pipeline"):
            return
        names = {parameter.name for parameter in parameters}
        if "max_rate_hz" in names:
            self._limiter.max_rate_hz = float(self.get_parameter("max_rate_hz").value)
        if names & {"hysteresis", "consecutive_frames"} or any(
                name.startswith("stability.") for name in names):
            self._configure_stability()
        if "recognizers" in names:
            success, message = self.reload()
            if not success:
                self.get_logger().error(message)

    # --- frames ---------------------------------------------------------------------------

    def _follow_topic_type(self) -> None:
        """Switch between Image and CompressedImage to match what the topic carries."""
        if self._images.publisher_count() > 0:
            return
        types = {info.topic_type for info in self.get_publishers_info_by_topic(self._topic)}
        wanted = {COMPRESSED_TYPE: True, RAW_TYPE: False}
        if len(types) == 1 and (kind := next(iter(types))) in wanted \
                and wanted[kind] != self._compressed:
            self._images.destroy()
            self._compressed = wanted[kind]
            self._images = self._subscribe(self._compressed)
            self.get_logger().info(f"{self._topic} carries {kind}: subscribed to that type")

    def _next_frame(self, timeout_s: float) -> _Frame | None:
        """Take the newest image (waiting up to ``timeout_s``), count what was skipped."""
        taken = self._images.take(timeout_s)
        now = time.monotonic()
        if taken is None:
            if self._follow_type and now - self._type_checked_at >= TOPIC_TYPE_CHECK_S:
                self._type_checked_at = now
                self._follow_topic_type()
            return None
        message, info = taken
        if self._images.publisher_count() == 1:
            skipped = self._gaps.skipped(info.get("publication_sequence_number"))
        else:
            self._gaps.reset()
            skipped = 0
        self._sequence += 1
        self._stats.record_received(now, skipped=skipped)
        return _Frame(self._sequence, message, now - _age_s(info.get("received_timestamp")))

    def _run_inference(self) -> None:
        held: _Frame | None = None
        while not self._stopping.is_set():
            delay = self._limiter.delay(time.monotonic())
            try:
                if delay > RATE_PROBE_S:
                    # Held back by max_rate_hz for a while: look at the topic meanwhile, so
                    # that the input is seen alive (stale-input diagnostics), keep the newest.
                    if self._stopping.wait(RATE_PROBE_S):
                        break
                    held = self._newer(held, self._next_frame(0.0))
                    continue
                if delay > 0 and self._stopping.wait(delay):
                    break
                frame = self._newer(held, self._next_frame(
                    0.0 if held is not None else TAKE_TIMEOUT_S))
                held = None
            except Exception as error:  # noqa: BLE001 - reported; shutdown ends the loop
                if self._stopping.is_set() or not self.context.ok():
                    break
                self._report_fault("take", f"taking a frame from {self._topic} failed: "
                                   f"{type(error).__name__}: {error}", error=True)
                self._stopping.wait(TAKE_TIMEOUT_S)
                continue
            if frame is None:
                continue
            self._limiter.started(time.monotonic())
            try:
                self._handle(frame)
            except Exception as error:  # noqa: BLE001 - one bad frame never stops the node
                if self._stopping.is_set() or not self.context.ok():
                    break
                self._stats.record_failed()
                self._report_fault("processing", f"frame from {self._topic} failed in the "
                                   f"model: {type(error).__name__}: {error}", error=True)

    def _newer(self, held: _Frame | None, taken: _Frame | None) -> _Frame | None:
        """``taken`` if there is one (``held`` is then dropped), else ``held``."""
        if taken is None:
            return held
        if held is not None:
            self._stats.record_dropped()
        return taken

    def _handle(self, frame: _Frame) -> None:
        try:
            processed = self._pipeline.process(frame.message, source=self._topic)
        except ImageDecodeError as error:
            field_name, fault = ((error.field, error.fault) if isinstance(error, ImageFieldError)
                                 else ("data", "invalid"))
            self._stats.record_bad(field_name)
            self._report_fault(f"bad:{field_name}/{fault}", f"bad image skipped: {error}")
            return
        self._publish(frame, processed)
        now = time.monotonic()
        self._stats.record_processed(now, received_at=frame.received_at,
                                     compute_s=processed.compute_s,
                                     score_s=processed.score_s,
                                     results=processed.results, states=processed.states)
        self._answer_waiters(frame, processed)

    def _report_fault(self, kind: str, text: str, *, error: bool = False) -> None:
        report, held = self._faults.should_report(kind, time.monotonic())
        if not report:
            return
        if held:
            text += f" ({held} more like it in the last {FAULT_REPORT_PERIOD_S:g} s)"
        (self.get_logger().error if error else self.get_logger().warning)(text)

    def _publish(self, frame: _Frame, processed: ProcessedFrame) -> None:
        aggregate = DiagnosticArray()
        aggregate.header = frame.message.header
        with self._outputs_lock:
            for result, state in zip(processed.results, processed.states):
                outputs = self._outputs.get(result.name)
                if outputs is None:
                    continue
                outputs.state.publish(Bool(data=bool(state)))
                if outputs.score is not None:
                    outputs.score.publish(Float32(data=float(result.margin)))
                aggregate.status.append(DiagnosticStatus(
                    level=DiagnosticStatus.OK, name=result.name,
                    message="true" if state else "false",
                    hardware_id=frame.message.header.frame_id,
                    values=[_kv("state", bool(state)), _kv("raw_state", result.state),
                            _kv("score", result.score), _kv("threshold", result.threshold),
                            _kv("margin", result.margin)]))
        self._aggregate.publish(aggregate)

    # --- services ---------------------------------------------------------------------------

    def _answer_waiters(self, frame: _Frame, processed: ProcessedFrame) -> None:
        with self._waiters_lock:
            ready = [waiter for waiter in self._waiters
                     if waiter.after_sequence < frame.sequence]
            self._waiters = [waiter for waiter in self._waiters if waiter not in ready]
        if not ready:
            return
        stamp = frame.message.header.stamp
        answer = json.dumps({
            "stamp": {"sec": stamp.sec, "nanosec": stamp.nanosec},
            "frame_id": frame.message.header.frame_id,
            "states": results_table(processed.results, processed.states)})
        for waiter in ready:
            waiter.answer = answer
            waiter.event.set()

    def _on_recognize(self, request: Trigger.Request, response: Trigger.Response
                      ) -> Trigger.Response:
        waiter = _Waiter(after_sequence=self._sequence)
        with self._waiters_lock:
            self._waiters.append(waiter)
        timeout = float(self.get_parameter("recognize_timeout_s").value)
        if waiter.event.wait(timeout):
            response.success, response.message = True, waiter.answer
        else:
            with self._waiters_lock:
                if waiter in self._waiters:
                    self._waiters.remove(waiter)
            response.success = False
            response.message = (f"no decodable frame on {self._topic} within {timeout:g} s; "
                                "is the camera publishing?")
        return response

    def _on_reload(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        response.success, response.message = self.reload()
        return response

    # --- diagnostics ------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        snapshot = self._stats.snapshot(time.monotonic())
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self._input_status(snapshot), self._model_status()]
        array.status += [self._recognizer_status(recognizer)
                         for recognizer in snapshot.recognizers]
        self._diagnostics.publish(array)

    def _input_status(self, snapshot: StatsSnapshot) -> DiagnosticStatus:
        stale_after = float(self.get_parameter("stale_input_s").value)
        age = snapshot.last_input_age_s
        if age is None:
            level, message = DiagnosticStatus.WARN, f"no image received on {self._topic} yet"
        elif age > stale_after:
            level, message = DiagnosticStatus.WARN, (f"input stale: last image on "
                                                     f"{self._topic} {age:.1f} s ago")
        else:
            level, message = DiagnosticStatus.OK, (
                f"{snapshot.processed_rate_hz:.1f} of {snapshot.input_rate_hz:.1f} frames/s "
                "processed")
        values = [_kv("topic", self._topic),
                  _kv("message_type", COMPRESSED_TYPE if self._compressed else RAW_TYPE),
                  _kv("input_rate_hz", round(snapshot.input_rate_hz, 3)),
                  _kv("processed_rate_hz", round(snapshot.processed_rate_hz, 3)),
                  _kv("frames_received", snapshot.received),
                  _kv("frames_processed", snapshot.processed),
                  _kv("frames_dropped", snapshot.dropped),
                  _kv("bad_messages", snapshot.bad),
                  _kv("failed_frames", snapshot.failed),
                  _kv("latency_median_ms", snapshot.latency_median_ms),
                  _kv("latency_p95_ms", snapshot.latency_p95_ms),
                  _kv("compute_median_ms", snapshot.compute_median_ms),
                  _kv("score_median_ms", snapshot.score_median_ms),
                  _kv("last_input_age_s", age)]
        values += [_kv(f"bad_{fault}", count) for fault, count in
                   sorted(snapshot.bad_by_field.items())]
        return DiagnosticStatus(level=level, name=f"{self.get_name()}: input",
                                message=message, hardware_id=self._topic, values=values)

    def _model_status(self) -> DiagnosticStatus:
        bank = self._pipeline.bank
        level = DiagnosticStatus.WARN if self._load_errors else DiagnosticStatus.OK
        message = (f"{len(bank)} recognizer(s) on {self._embedder.model_ref.describe()}"
                   + (f", {len(self._load_errors)} file(s) rejected" if self._load_errors
                      else ""))
        values = [_kv("model", self._embedder.model_ref.describe()),
                  _kv("device", self._embedder.device), _kv("precision", self._precision),
                  _kv("recognizers", ", ".join(bank.names)),
                  _kv("prompts", len(bank.prompt_texts))]
        values += [_kv(f"rejected_{index}", text)
                   for index, text in enumerate(self._load_errors)]
        return DiagnosticStatus(level=level, name=f"{self.get_name()}: model",
                                message=message, hardware_id=self._embedder.device,
                                values=values)

    def _recognizer_status(self, recognizer: Any) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=DiagnosticStatus.OK, name=f"{self.get_name()}: {recognizer.name}",
            message="true" if recognizer.state else "false",
            hardware_id=self._topic,
            values=[_kv("state", recognizer.state), _kv("raw_state", recognizer.raw_state),
                    _kv("score", recognizer.score), _kv("threshold", recognizer.threshold),
                    _kv("margin", recognizer.margin),
                    _kv("age_s", round(recognizer.age_s, 3))])

    # --- shutdown ---------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop the inference thread and release any waiting service call."""
        self._stopping.set()
        if self._worker.is_alive() and threading.current_thread() is not self._worker:
            self._worker.join(timeout=5.0)
        with self._waiters_lock:
            for waiter in self._waiters:
                waiter.event.set()

    def destroy_node(self) -> None:
        """Stop inference, then destroy the node's entities."""
        if hasattr(self, "_worker"):
            self.stop()
        super().destroy_node()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node until Ctrl-C or SIGTERM; returns the process exit status."""
    arguments = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, description="Publish robot states recognised by CLIP from a camera. "
        "Configure with ROS parameters: --ros-args -p image_topic:=... -p recognizers:=[...]")
    parser.parse_args(remove_ros_args(args=arguments)[1:])
    rclpy.init(args=arguments)
    node: StateRecognizerNode | None = None
    status = 0
    try:
        node = StateRecognizerNode()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 0
    except (ClipStateError, NameValidationException, ParameterException) as error:
        if rclpy.ok():
            rclpy.logging.get_logger(NODE_NAME).fatal(f"cannot start: {error}")
            status = EXIT_STARTUP_FAILED
    except Exception:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
