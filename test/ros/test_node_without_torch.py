"""A node on an exported backend carries no torch: a child process prepared its encoder.

The installed node (tiny random model, ``backend:=onnxruntime``) must start without torch in
its process, encode a prompt its prepared encoder lacks (a reload) in a child, still without
torch, and start again from the prepared encoder without any child.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

from std_srvs.srv import Trigger

from clip_state_recognition.core.recognizer_file import save_recognizer
from ros_support import build_scene, tiny_recognizer

NODE = "/light_robot"
PREPARED = "encoder prepared in a child process"


def _wait_active(node) -> None:
    deadline = time.monotonic() + 90
    while "active: recognising" not in node.output():
        assert node.alive(), node.output()[-3000:]
        assert time.monotonic() < deadline, node.output()[-3000:]
        time.sleep(0.2)


def _torch_mapped(node) -> bool:
    return "libtorch" in Path(f"/proc/{node.process.pid}/maps").read_text()


def test_an_exported_backend_node_runs_and_reloads_without_torch(ros_install, start_node,
                                                                 ros_helper, tmp_path: Path):
    recognizers = build_scene().write(tmp_path / "recognizers")
    arguments = [
        "-p", f"recognizers:=['{recognizers}']",
        "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                     / "model_configs" / "tiny-random.json"),
        "-p", "device:=cpu", "-p", "backend:=onnxruntime", "-p", "precision:=fp32",
        "-p", "threads:=1", "-p", f"encoder_cache_dir:={tmp_path / 'cache'}",
        "-r", f"__node:={NODE[1:]}"]
    node = start_node(arguments)
    _wait_active(node)
    assert PREPARED in node.output(), node.output()[-3000:]
    assert "backend onnxruntime fp32" in node.output()
    assert not _torch_mapped(node), "the onnxruntime node loaded torch"

    extra = recognizers / "fridge_open.yaml"
    save_recognizer(tiny_recognizer("fridge_open", ["a zebra-striped fridge door ajar",
                                                    "an open door"], [1.0, -0.5], 0.0), extra)
    response = ros_helper.call(Trigger, f"{NODE}/reload", Trigger.Request(), timeout=90)
    assert response.success, response.message
    assert "4 recognizer(s)" in response.message and "1 newly encoded" in response.message
    assert "1 prompt(s) the encoder cache lacked encoded in a child process" in node.output()
    assert not _torch_mapped(node), "encoding a new prompt loaded torch into the node"

    extra.unlink()
    assert node.stop(signal.SIGTERM) == 0, node.output()[-3000:]
    again = start_node(arguments)
    _wait_active(again)
    assert PREPARED not in again.output(), "the same inputs prepared the encoder again"
    assert not _torch_mapped(again)
