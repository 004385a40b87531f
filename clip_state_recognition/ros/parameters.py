"""The ``state_recognizer`` node's parameters: the table, their descriptors and their checks."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy

from clip_state_recognition.core.encoders import DEFAULT_BACKEND, DEFAULT_PRECISION, PRECISIONS
from clip_state_recognition.core.preprocess import (
    DEFAULT_REUSE_MAX_AGE_S, DEFAULT_REUSE_THRESHOLD, ReuseConfig)
from clip_state_recognition.core.model_spec import (
    DEFAULT_MODEL_NAME, DEFAULT_PRETRAINED, ModelSpec)
from clip_state_recognition.core.bank import INHERIT_FRAMES, INHERIT_HYSTERESIS, StabilityConfig
from clip_state_recognition.serving.triton_protocol import DEFAULT_TRITON_MODEL
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.usecases.cameras import CameraTopic, parse_camera_topics
from clip_state_recognition.usecases.encoder_setup import (
    DEFAULT_TRITON_TIMEOUT_S, DEFAULT_TRITON_URL, NODE_BACKENDS, EncoderOptions)

PACKAGE = "clip_state_recognition"
RELIABILITIES = {"best_available": ReliabilityPolicy.BEST_AVAILABLE,
                 "best_effort": ReliabilityPolicy.BEST_EFFORT,
                 "reliable": ReliabilityPolicy.RELIABLE}
DEFAULT_IMAGE_TOPIC = "image"
DEVICES = ("auto", "cpu", "cuda")
STABILITY_KEYS: tuple[tuple[str, float | int, tuple[float, float] | tuple[int, int]], ...] = (
    ("hysteresis", INHERIT_HYSTERESIS, (-1.0, 1.0)),
    ("consecutive_frames", INHERIT_FRAMES, (0, 1000)))
"""Per-recognizer stability parameters: key, "inherit" default, allowed range."""
RESTART = " Read-only: needs a restart."


def share_directory() -> Path | None:
    """The package's installed share folder, or the source tree when running from it."""
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, OSError, ValueError):
        pass
    source_tree = Path(__file__).resolve().parents[2]
    return source_tree if (source_tree / "package.xml").is_file() else None


def default_recognizers() -> list[str]:
    """The shipped recognizers for the default model (``recognizers/vit_b32``)."""
    share = share_directory()
    folder = share / "recognizers" / "vit_b32" if share is not None else None
    return [str(folder)] if folder is not None and folder.is_dir() else ["recognizers/vit_b32"]


def descriptor(description: str, *, read_only: bool = False,
               float_range: tuple[float, float] | None = None,
               int_range: tuple[int, int] | None = None,
               constraints: str = "", dynamic_typing: bool = False) -> ParameterDescriptor:
    """A parameter descriptor; a ``float_range`` (checked by :func:`check_number`) also takes
    integers; ``dynamic_typing`` for a list whose default is empty (else typed as bytes)."""
    result = ParameterDescriptor(description=description + (RESTART if read_only else ""),
                                 read_only=read_only, additional_constraints=constraints,
                                 dynamic_typing=dynamic_typing)
    if float_range is not None:
        result.floating_point_range = [FloatingPointRange(
            from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0)]
        result.dynamic_typing = True
        result.additional_constraints = ("a number (integer or floating point) in "
                                         f"[{float_range[0]:g}, {float_range[1]:g}]")
    if int_range is not None:
        result.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1],
                                             step=1)]
    return result


PARAMETERS: tuple[tuple[str, Any, ParameterDescriptor], ...] = (
    ("image_topic", DEFAULT_IMAGE_TOPIC, descriptor(
        "Camera topic (sensor_msgs/Image, or CompressedImage, see 'compressed'); relative "
        "names resolve in the node's namespace, remap 'image' to your camera.", read_only=True)),
    ("image_topics", [], descriptor(
        "Several cameras in one node, their newest frames embedded in one forward pass: a "
        "list of 'camera:topic' or 'topic' entries (camera: the topic's first segment, "
        "'/front/image_raw' is front). States then go to <state_prefix>/<camera>/<name>, "
        "each camera with its own stability filters and /diagnostics input status; "
        "image_topic is ignored. Empty (the default): the one camera of image_topic.",
        read_only=True, dynamic_typing=True,
        constraints="a list of strings, 'camera:topic' or 'topic'; camera names distinct "
        "(letters, digits, _)")),
    ("compressed", False, descriptor(
        "Subscribe sensor_msgs/CompressedImage (JPEG/PNG). When false, a topic named "
        "'.../compressed' or advertised only as CompressedImage is also taken as compressed.",
        read_only=True)),
    ("image_reliability", "best_available", descriptor(
        "Image QoS reliability (history keep-last 1, volatile): best_available takes the "
        "publishers' (reliable when all are reliable, re-subscribing when they change), "
        "best_effort never asks for resends, reliable matches reliable publishers only.",
        read_only=True, constraints="best_available, best_effort or reliable")),
    ("recognizers", None, descriptor(
        "Recognizer files and/or directories of *.yaml files; relative paths are looked up "
        "in the working directory, then in the package's share folder. Setting it reloads.")),
    ("model_name", DEFAULT_MODEL_NAME, descriptor(
        "open_clip model name (with model_config: the name recorded in recognizer files).",
        read_only=True)),
    ("model_pretrained", DEFAULT_PRETRAINED, descriptor(
        "open_clip pretrained tag; '' or 'none' for random init; with model_checkpoint the "
        "file is a local copy of this tag's weights ('none' for other weights); ignored "
        "with a model config.", read_only=True)),
    ("model_checkpoint", "", descriptor(
        "Local weights file for the model ('' for none).", read_only=True)),
    ("model_config", "", descriptor(
        "Local open_clip model-config JSON or local-dir folder ('' for none).", read_only=True)),
    ("device", "auto", descriptor(
        "Where the model runs: auto (CUDA when available), cpu or cuda.",
        read_only=True, constraints="auto, cpu or cuda")),
    ("backend", DEFAULT_BACKEND, descriptor(
        "Image-encoder backend: torch, onnxruntime, openvino (exported image tower, CPU; "
        "checked against torch fp32 at start-up, falling back to it with a warning), auto "
        "(the fastest installed one that passes that check) or triton (a Triton server "
        "encodes, see triton_*; no local model).", read_only=True,
        constraints="torch, onnxruntime, openvino, auto or triton")),
    ("precision", DEFAULT_PRECISION, descriptor(
        "Image-encoder precision: auto (the fastest this CPU runs natively whose decisions "
        "match torch fp32 on the loaded recognizers: bf16 with AMX or AVX-512 BF16, int8, "
        "else fp32), fp32, fp16 (torch on CUDA), bf16 (torch, openvino) or int8 "
        "(onnxruntime).", read_only=True,
        constraints="auto, fp32, fp16, bf16 or int8, as the backend has it")),
    ("parity_frames", "", descriptor(
        "A bag or image folder from this robot's camera that the start-up parity check of a "
        "reduced precision runs on ('': rendered indoor scenes).", read_only=True)),
    ("threads", 0, descriptor(
        "Encoder threads (torch set_num_threads, ONNX Runtime intra-op, OpenVINO "
        "INFERENCE_NUM_THREADS), also the limit of OpenCV's image work (cv2.setNumThreads); "
        "0: half the cores, at least 1, leaving the rest to the "
        "navigation stack.", read_only=True, int_range=(0, 1024))),
    ("encoder_cache_dir", "", descriptor(
        "Where exported encoders are cached ('': $CLIP_STATE_CACHE_DIR or "
        "$XDG_CACHE_HOME/clip_state_recognition/encoders).", read_only=True)),
    ("encoder_bundle", "", descriptor(
        "A bundle folder from 'clip-state export --bundle' ('': none): the node then runs "
        "torch-free on onnxruntime (or openvino), ignoring the model_* parameters, and "
        "refuses recognizers whose prompts the bundle lacks (re-export it on a machine with "
        "torch).", read_only=True)),
    ("triton_url", DEFAULT_TRITON_URL, descriptor(
        "backend triton: the server's HTTP endpoint (http://HOST:PORT, or https:// behind a "
        "TLS proxy).", read_only=True)),
    ("triton_model", DEFAULT_TRITON_MODEL, descriptor(
        "backend triton: base name of the served models (<name>_image, <name>_text).",
        read_only=True)),
    ("triton_model_version", "", descriptor(
        "backend triton: model version ('': the server's newest).", read_only=True)),
    ("triton_timeout_s", DEFAULT_TRITON_TIMEOUT_S, descriptor(
        "backend triton: bound on each request; a frame not answered in time is dropped.",
        read_only=True, float_range=(0.01, 600.0))),
    ("triton_ca_file", "", descriptor(
        "backend triton: CA certificate(s) of an https server ('': the system's).",
        read_only=True)),
    ("max_rate_hz", 0.0, descriptor(
        "Process at most this many frames per second (0: as fast as the model goes).",
        float_range=(0.0, 1000.0))),
    ("reuse_threshold", DEFAULT_REUSE_THRESHOLD, descriptor(
        "A frame whose 32x24 grey thumbnail differs from the last embedded frame's by at most "
        "this mean absolute grey level (0-255) reuses that embedding instead of running the "
        "encoder (0: off). The default lets sensor noise through (sigma 4: 0.12) and no step "
        "of the demo patrol (at least 0.56).", float_range=(0.0, 255.0))),
    ("reuse_max_age_s", DEFAULT_REUSE_MAX_AGE_S, descriptor(
        "An embedding is reused for at most this long, then the next frame is embedded "
        "anyway (0: no limit).", float_range=(0.0, 3600.0))),
    ("state_prefix", "/state", descriptor(
        "States are published on <state_prefix>/<name>.", read_only=True)),
    ("publish_scores", True, descriptor(
        "Also publish the margin e - C_thre on <state_prefix>/<name>/score (Float32).",
        read_only=True)),
    ("hysteresis", 0.0, descriptor(
        "Default hysteresis band on the margin (0: off, the paper's rule). Per recognizer: "
        "stability.<name>.hysteresis.", float_range=(0.0, 1.0))),
    ("consecutive_frames", 1, descriptor(
        "Default number of agreeing frames before a change is published (1: off). Per "
        "recognizer: stability.<name>.consecutive_frames.", int_range=(1, 1000))),
    ("recognize_timeout_s", 5.0, descriptor(
        "How long ~/recognize waits for a fresh decodable frame.", float_range=(0.1, 600.0))),
    ("stale_input_s", 2.0, descriptor(
        "Diagnostics warn when no image arrived for this long.", float_range=(0.1, 3600.0))),
    ("autostart", True, descriptor(
        "Configure and activate at start-up, as a plain node. false: stay unconfigured until "
        "a lifecycle manager (ros2 lifecycle set) configures and activates it.", read_only=True)),
)


def check_number(parameter: Parameter, parameter_descriptor: ParameterDescriptor) -> str | None:
    """Why ``parameter`` is not a number in its descriptor's range, or ``None`` if it is."""
    if not parameter_descriptor.floating_point_range:
        return None
    bounds = parameter_descriptor.floating_point_range[0]
    if parameter.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER):
        return (f"parameter {parameter.name} must be a number in [{bounds.from_value:g}, "
                f"{bounds.to_value:g}], got {parameter.value!r}")
    if not bounds.from_value <= float(parameter.value) <= bounds.to_value:
        return (f"parameter {parameter.name} must lie in [{bounds.from_value:g}, "
                f"{bounds.to_value:g}], got {parameter.value}")
    return None


def check_change(parameter: Parameter, parameter_descriptor: ParameterDescriptor | None, *,
                 recognizers_problem: Callable[[list[str]], str | None]) -> str | None:
    """Why a parameter may not be set to a new value at run time, or ``None`` if it may."""
    problem = (check_number(parameter, parameter_descriptor)
               if parameter_descriptor is not None else None)
    if problem or parameter.name != "recognizers":
        return problem
    if parameter.type_ != Parameter.Type.STRING_ARRAY or not parameter.value:
        return "recognizers must be a non-empty list of files or folders"
    return recognizers_problem(list(parameter.value))


def camera_topics(node: Node) -> tuple[CameraTopic, ...]:
    """The node's cameras: those of ``image_topics``, else the unnamed one of ``image_topic``."""
    parameter = node.get_parameter("image_topics")
    value = parameter.value
    if parameter.type_ == Parameter.Type.NOT_SET or value is None or (
            not isinstance(value, str) and hasattr(value, "__len__") and len(value) == 0):
        return (CameraTopic(camera="", topic=str(node.get_parameter("image_topic").value)),)
    if parameter.type_ != Parameter.Type.STRING_ARRAY:
        raise ClipStateError(f"parameter image_topics must be a list of topics, got {value!r}; "
                             "write image_topics:=\"['front:/front/image_raw', "
                             "'/rear/image_raw']\"")
    return parse_camera_topics(list(value))


def choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """``value`` as text when it is one of ``choices``, else a :class:`ClipStateError`."""
    text = str(value)
    if text not in choices:
        raise ClipStateError(f"parameter {name}: '{text}' is not one of {', '.join(choices)}")
    return text


def declare_node_parameters(node: Node) -> None:
    """Declare every parameter of :data:`PARAMETERS` (a number out of range raises)."""
    for name, default, parameter_descriptor in PARAMETERS:
        node.declare_parameter(name, default_recognizers() if default is None else default,
                               parameter_descriptor)
        if problem := check_number(node.get_parameter(name), parameter_descriptor):
            raise ClipStateError(problem)


def stability_parameter(name: str, key: str) -> str:
    """The name of recognizer ``name``'s own stability parameter ``key``."""
    return f"stability.{name}.{key}"


def declare_stability_parameters(node: Node, names: Sequence[str], *,
                                 report: Callable[[str], None]) -> None:
    """Declare ``stability.<name>.*`` for recognizers that have none (out of range: "inherit")."""
    for name in names:
        for key, default, bounds in STABILITY_KEYS:
            parameter = stability_parameter(name, key)
            if node.has_parameter(parameter):
                continue
            is_float = isinstance(default, float)
            parameter_descriptor = descriptor(
                f"{key} of recognizer '{name}' ({default}: use the node default).",
                float_range=bounds if is_float else None,
                int_range=None if is_float else bounds)  # type: ignore[arg-type]
            node.declare_parameter(parameter, default, parameter_descriptor)
            if problem := check_number(node.get_parameter(parameter), parameter_descriptor):
                report(f"{problem}; using the node default")
                node.set_parameters([Parameter(parameter, value=default)])


def stability_config(*, hysteresis: float, consecutive_frames: int,
                     own_hysteresis: float = INHERIT_HYSTERESIS,
                     own_frames: int = INHERIT_FRAMES) -> StabilityConfig:
    """A recognizer's stability: its own values where set, else the node defaults."""
    return StabilityConfig(
        hysteresis=float(hysteresis if own_hysteresis < 0 else own_hysteresis),
        consecutive_frames=int(consecutive_frames if own_frames < 1 else own_frames))


def stability_settings(node: Node, names: Sequence[str]
                       ) -> tuple[StabilityConfig, dict[str, StabilityConfig]]:
    """The node default and each declared recognizer's own setting, from the parameters."""
    hysteresis = float(node.get_parameter("hysteresis").value)
    frames = int(node.get_parameter("consecutive_frames").value)
    default = stability_config(hysteresis=hysteresis, consecutive_frames=frames)
    overrides = {
        name: stability_config(
            hysteresis=hysteresis, consecutive_frames=frames,
            own_hysteresis=float(node.get_parameter(
                stability_parameter(name, "hysteresis")).value),
            own_frames=int(node.get_parameter(
                stability_parameter(name, "consecutive_frames")).value))
        for name in names if node.has_parameter(stability_parameter(name, "consecutive_frames"))}
    return default, overrides


REUSE_PARAMETERS = ("reuse_threshold", "reuse_max_age_s")


def reuse_config(node: Node) -> ReuseConfig:
    """When an unchanged frame reuses the last embedding (``reuse_*`` parameters)."""
    return ReuseConfig(threshold=float(node.get_parameter("reuse_threshold").value),
                       max_age_s=float(node.get_parameter("reuse_max_age_s").value))


def is_stability_parameter(name: str) -> bool:
    """Whether setting parameter ``name`` changes a stability filter."""
    return name in ("hysteresis", "consecutive_frames") or name.startswith("stability.")


def model_spec(node: Node) -> ModelSpec:
    """The :class:`ModelSpec` the ``model_*`` parameters name."""
    return ModelSpec.from_options(**{key: str(node.get_parameter(f"model_{key}").value)
                                     for key in ("name", "pretrained", "checkpoint", "config")})


def encoder_options(node: Node) -> EncoderOptions:
    """The :class:`EncoderOptions` the encoder parameters name (each choice checked)."""
    def text(name: str) -> str:
        return str(node.get_parameter(name).value)

    def path(name: str) -> Path | None:
        return Path(text(name)).expanduser() if text(name) else None

    return EncoderOptions(
        backend=choice("backend", text("backend"), NODE_BACKENDS),
        precision=choice("precision", text("precision"), PRECISIONS),
        device=choice("device", text("device"), DEVICES),
        threads=int(node.get_parameter("threads").value),
        cache_dir=path("encoder_cache_dir"), bundle=path("encoder_bundle"),
        triton_url=text("triton_url"), triton_model=text("triton_model"),
        triton_model_version=text("triton_model_version"),
        triton_timeout_s=float(node.get_parameter("triton_timeout_s").value),
        triton_ca_file=path("triton_ca_file"), parity_frames=path("parity_frames"))
