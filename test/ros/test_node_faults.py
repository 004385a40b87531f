"""Faults a user meets: broken recognizer files, another model's files, no model, bad JPEGs.

Each case checks the documented message and exit status (0 after a signal, 2 when the node
cannot start).
"""

from __future__ import annotations

import signal

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import CompressedImage

from ros_support import (
    RELIABLE,
    compressed_message,
    frame,
    tiny_recognizer,
)
from clip_state_recognition.bags.image_encode import encode_compressed_fields
from clip_state_recognition.core.recognizer_file import ModelRef, dump_recognizer

NODE = "/state_recognizer"


def tiny_config(ros_install) -> str:
    return str(ros_install.site_packages / "clip_state_recognition" / "model_configs"
               / "tiny-random.json")


def write_recognizer_folder(folder, *, with_valid: bool):
    folder.mkdir()
    valid = tiny_recognizer("door_open", ["an open door", "a closed door"], [1.0, -1.0], 0.0)
    if with_valid:
        (folder / "door_open.yaml").write_text(dump_recognizer(valid))
    (folder / "broken_syntax.yaml").write_text("name: [unclosed\nthreshold: 0.1\n")
    (folder / "bad_weight.yaml").write_text(
        dump_recognizer(valid).replace("name: door_open", "name: bad_weight")
        .replace("weight: 1.0", "weight: 2.5"))
    other = tiny_recognizer("other_model", ["an open door"], [1.0], 0.0,
                            model=ModelRef("ViT-B-32", "openai"))
    (folder / "other_model.yaml").write_text(dump_recognizer(other))
    return folder


def test_broken_files_are_named_and_the_valid_one_runs_on_compressed_input(
        start_node, ros_install, ros_helper, tmp_path):
    """Also: a topic that carries CompressedImage is followed without being told."""
    folder = write_recognizer_folder(tmp_path / "recognizers", with_valid=True)
    topic = "/camera/jpeg_stream"
    params_file = ros_install.share / "config" / "state_recognition.yaml"
    node = start_node(["--params-file", str(params_file),
                       "-p", f"image_topic:={topic}", "-p", f"recognizers:=['{folder}']",
                       "-p", f"model_config:={tiny_config(ros_install)}",
                       "-p", "device:=cpu", "-p", "image_reliability:=reliable"])
    aggregates = ros_helper.collect(DiagnosticArray, f"{NODE}/states", RELIABLE)
    publisher = ros_helper.node.create_publisher(CompressedImage, topic, RELIABLE)
    ros_helper.wait_for(lambda: publisher.get_subscription_count() > 0 or not node.alive(),
                        90, what="the node to subscribe the compressed topic")
    assert node.alive(), node.output()
    output = node.output()
    assert "broken_syntax.yaml" in output
    assert "bad_weight.yaml: field 'prompts[0].weight'" in output
    assert "other_model.yaml" in output and "ViT-B-32/openai" in output
    assert "1 recognizer(s)" in output and "door_open" in output
    ros_helper.wait_for(lambda: f"{topic} carries sensor_msgs/msg/CompressedImage"
                        in node.output(), 10, what="the node to log the type it follows")

    rng = np.random.default_rng(5)
    good_png = encode_compressed_fields(frame(3), "png")["data"]
    bad_sent = 0
    for round_index in range(25):
        for _ in range(20):
            message = CompressedImage(format="jpeg")
            damage = bad_sent % 4
            if damage == 0:
                message.data = good_png[:int(rng.integers(1, len(good_png) - 20))]
            elif damage == 1:
                message.data = bytes(rng.integers(0, 256, int(rng.integers(0, 400)),
                                                  dtype=np.uint8))
            elif damage == 2:
                jpeg = encode_compressed_fields(frame(4), "jpeg")["data"]
                message.data = jpeg[:len(jpeg) // 2]
            else:
                message.data = b""
            publisher.publish(message)
            bad_sent += 1
        seconds = 5000 + round_index
        publisher.publish(compressed_message(frame(round_index),
                                             seconds=seconds,
                                             image_format="jpeg" if round_index % 2 else "png"))
        ros_helper.wait_for(lambda seconds=seconds: any(array.header.stamp.sec == seconds
                                                        for array in list(aggregates)), 20,
                            what=f"the aggregate of compressed frame {seconds}")
    assert bad_sent >= 500 and node.alive()
    assert f"bad image skipped: {topic}: data:" in node.output()
    status = node.stop(signal.SIGINT)
    assert status == 0, node.output()[-2000:]
    assert "Traceback" not in node.output()


def test_no_valid_recognizer_exits_2_naming_every_file(start_node, ros_install, tmp_path):
    folder = write_recognizer_folder(tmp_path / "recognizers", with_valid=False)
    node = start_node(["-p", f"recognizers:=['{folder}']",
                       "-p", f"model_config:={tiny_config(ros_install)}", "-p", "device:=cpu"])
    assert node.wait_exit(90) == 2
    output = node.output()
    assert "cannot start: no valid recognizer in" in output
    assert f"{folder}" in output and "tiny-random" in output
    for name in ("broken_syntax.yaml", "bad_weight.yaml", "other_model.yaml"):
        assert name in output
    assert "Traceback" not in output


def test_missing_model_exits_2_with_one_clear_line(start_node, tmp_path):
    folder = tmp_path / "recognizers"
    folder.mkdir()
    recognizer = tiny_recognizer("door_open", ["an open door"], [1.0], 0.0)
    (folder / "door_open.yaml").write_text(dump_recognizer(recognizer))
    missing = tmp_path / "no_such_model.json"
    node = start_node(["-p", f"recognizers:=['{folder}']", "-p", f"model_config:={missing}",
                       "-p", "device:=cpu"])
    assert node.wait_exit(90) == 2
    fatal = [line for line in node.output().splitlines() if "cannot start" in line]
    assert len(fatal) == 1 and str(missing) in fatal[0] and "does not exist" in fatal[0]
    assert "Traceback" not in node.output()


def test_bad_parameter_value_exits_2(start_node, ros_install, tmp_path):
    node = start_node(["-p", "image_reliability:=sometimes",
                       "-p", f"model_config:={tiny_config(ros_install)}", "-p", "device:=cpu"])
    assert node.wait_exit(90) == 2
    assert "image_reliability" in node.output() and "Traceback" not in node.output()


def test_install_ships_launch_config_and_recognizers(ros_install):
    assert (ros_install.executable("state_recognizer")).is_file()
    launch_file = ros_install.share / "launch" / "state_recognition.launch.py"
    compile(launch_file.read_text(), str(launch_file), "exec")
    assert "generate_launch_description" in launch_file.read_text()
    config = (ros_install.share / "config" / "state_recognition.yaml").read_text()
    assert "/**:" in config and "ros__parameters:" in config
    assert list((ros_install.share / "recognizers" / "vit_b32").glob("*.yaml"))
