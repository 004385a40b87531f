"""The node's parameter table and its checks, without starting the node."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.bank import StabilityConfig
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros import parameters

REPO = Path(__file__).resolve().parents[2]
DESCRIPTORS = {name: descriptor for name, _, descriptor in parameters.PARAMETERS}


@pytest.fixture
def node() -> Iterator[Node]:
    """A bare node in its own context, to declare parameters on."""
    context = rclpy.Context()
    rclpy.init(context=context)
    bare = Node("parameters_under_test", context=context)
    yield bare
    bare.destroy_node()
    rclpy.try_shutdown(context=context)


def test_every_parameter_of_the_shipped_config_is_in_the_table_with_its_default():
    import yaml

    config = yaml.safe_load((REPO / "config" / "state_recognition.yaml").read_text())
    shipped = next(iter(config.values()))["ros__parameters"]
    defaults = {name: default for name, default, _ in parameters.PARAMETERS}
    assert set(shipped) == set(defaults)
    # The shipped file names the shipped recognizers as an example; the topic is the node's
    # own relative default (remapped in launch), the same in code, config and README.
    examples = {"recognizers"}
    for name, value in shipped.items():
        if name not in examples:
            assert value == defaults[name], name


def test_number_parameters_take_integers_and_reject_values_out_of_range():
    rate = DESCRIPTORS["max_rate_hz"]
    assert parameters.check_number(Parameter("max_rate_hz", value=5), rate) is None
    assert parameters.check_number(Parameter("max_rate_hz", value=2.5), rate) is None
    assert parameters.check_number(Parameter("max_rate_hz", value=-1.0), rate) == (
        "parameter max_rate_hz must lie in [0, 1000], got -1.0")
    assert parameters.check_number(Parameter("max_rate_hz", value="fast"), rate) == (
        "parameter max_rate_hz must be a number in [0, 1000], got 'fast'")
    assert parameters.check_number(Parameter("image_topic", value="/x"),
                                   DESCRIPTORS["image_topic"]) is None


def test_a_run_time_recognizers_change_must_be_a_list_that_loads():
    asked: list[list[str]] = []

    def loads_nothing(values: list[str]) -> str | None:
        asked.append(values)
        return "no valid recognizer: broken.yaml"

    def check(value) -> str | None:
        return parameters.check_change(Parameter("recognizers", value=value),
                                       DESCRIPTORS["recognizers"],
                                       recognizers_problem=loads_nothing)

    assert check([]) == "recognizers must be a non-empty list of files or folders"
    assert check("one.yaml") == "recognizers must be a non-empty list of files or folders"
    assert not asked, "a value of the wrong form is never loaded"
    assert check(["broken.yaml"]) == "no valid recognizer: broken.yaml"
    assert asked == [["broken.yaml"]]
    assert parameters.check_change(Parameter("hysteresis", value=2.0),
                                   DESCRIPTORS["hysteresis"],
                                   recognizers_problem=loads_nothing) == (
        "parameter hysteresis must lie in [0, 1], got 2.0")


def test_choices_name_the_parameter_and_what_it_allows():
    assert parameters.choice("device", "cpu", parameters.DEVICES) == "cpu"
    with pytest.raises(ClipStateError, match="parameter device: 'tpu' is not one of auto, "
                                             "cpu, cuda"):
        parameters.choice("device", "tpu", parameters.DEVICES)


def test_recognizer_stability_inherits_the_node_defaults_until_set():
    assert parameters.stability_config(hysteresis=0.1, consecutive_frames=3) == \
        StabilityConfig(hysteresis=0.1, consecutive_frames=3)
    assert parameters.stability_config(hysteresis=0.1, consecutive_frames=3,
                                       own_hysteresis=0.0, own_frames=1) == StabilityConfig()
    assert parameters.stability_config(hysteresis=0.1, consecutive_frames=3,
                                       own_frames=5) == StabilityConfig(0.1, 5)
    assert parameters.is_stability_parameter("stability.door_open.hysteresis")
    assert parameters.is_stability_parameter("consecutive_frames")
    assert not parameters.is_stability_parameter("max_rate_hz")


def test_declared_parameters_give_the_model_spec_and_the_stability_settings(node):
    parameters.declare_node_parameters(node)
    assert parameters.model_spec(node) == ModelSpec()
    node.set_parameters([Parameter("hysteresis", value=0.05)])
    reports: list[str] = []
    parameters.declare_stability_parameters(node, ["door_open", "light_on"],
                                            report=reports.append)
    assert not reports
    node.set_parameters([Parameter("stability.light_on.consecutive_frames", value=4)])
    default, overrides = parameters.stability_settings(node, ["door_open", "light_on"])
    assert default == StabilityConfig(hysteresis=0.05)
    assert overrides == {"door_open": StabilityConfig(hysteresis=0.05),
                         "light_on": StabilityConfig(hysteresis=0.05, consecutive_frames=4)}


def test_an_integer_out_of_range_at_start_up_is_refused_with_its_name():
    """``-p stale_input_s:=0`` is an integer, which rclpy's float range does not check."""
    context = rclpy.Context()
    rclpy.init(context=context)
    bare = Node("out_of_range", context=context,
                parameter_overrides=[Parameter("stale_input_s", value=0)])
    try:
        with pytest.raises(ClipStateError,
                           match=r"stale_input_s must lie in \[0.1, 3600\], got 0$"):
            parameters.declare_node_parameters(bare)
    finally:
        bare.destroy_node()
        rclpy.try_shutdown(context=context)


def test_encoder_parameters_give_the_encoder_options(node):
    from clip_state_recognition.usecases.encoder_setup import EncoderOptions

    parameters.declare_node_parameters(node)
    options = parameters.encoder_options(node)
    assert options == EncoderOptions(backend=parameters.DEFAULT_BACKEND, precision="auto",
                                     threads=0)
    assert options.encoder_threads is None, "0 threads means the default: half the cores"
    assert not options.remote
    assert DESCRIPTORS["backend"].read_only and DESCRIPTORS["threads"].read_only
    context = rclpy.Context()
    rclpy.init(context=context)
    robot = Node("triton_robot", context=context, parameter_overrides=[
        Parameter("backend", value="triton"), Parameter("triton_url", value="http://gpu:8000"),
        Parameter("triton_timeout_s", value=1), Parameter("threads", value=2)])
    try:
        parameters.declare_node_parameters(robot)
        remote = parameters.encoder_options(robot)
    finally:
        robot.destroy_node()
        rclpy.try_shutdown(context=context)
    assert remote.remote and remote.triton_url == "http://gpu:8000"
    assert remote.triton_timeout_s == 1.0 and remote.encoder_threads == 2


def test_encoder_options_that_cannot_run_are_refused_naming_the_parameter():
    from clip_state_recognition.usecases.encoder_setup import EncoderOptions, check_options

    with pytest.raises(ClipStateError, match="parameter backend: 'tensorrt' is not one of "
                                             "torch, onnxruntime, openvino, auto, triton"):
        check_options(EncoderOptions(backend="tensorrt"))
    with pytest.raises(ClipStateError, match="backend 'torch' has no 'int8'.*onnxruntime"):
        check_options(EncoderOptions(backend="torch", precision="int8"))
    with pytest.raises(ClipStateError, match="triton' and encoder_bundle exclude each other"):
        check_options(EncoderOptions(backend="triton", bundle=Path("b")))
    check_options(EncoderOptions(backend="onnxruntime", precision="int8"))
    check_options(EncoderOptions(backend="auto", precision="int8"))
