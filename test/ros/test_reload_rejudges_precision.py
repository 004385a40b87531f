"""A reload judges a reduced precision again on the new recognizers (the installed node).

int8 runs only where the loaded recognizers decide with it as with torch fp32. The node starts
on int8 with a recognizer whose margins are wide (int8 holds), takes a second one of the same
kind on reload (int8 kept), then one whose threshold sits at the median score of the parity
check frames (int8 flips some of its decisions here): the node must move to fp32, say why,
and ``/diagnostics`` must show it, or, on a CPU where int8 still holds for it, say it kept
int8 after judging it again.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import Trigger

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.recognizer_file import save_recognizer
from ros_support import RELIABLE, tiny_recognizer

pytestmark = pytest.mark.slow

NODE = "/precision_robot"
TEXTS, WEIGHTS = ["an open door", "a closed door"], [1.0, -1.0]
KEPT = "onnxruntime int8 judged again on the new recognizers: kept"
MOVED = "reload: the new recognizers need onnxruntime fp32, not onnxruntime int8"


def _median_check_score() -> float:
    """The median score of TEXTS/WEIGHTS on the node's default parity check frames."""
    import torch

    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.core.model_spec import ModelSpec
    from clip_state_recognition.fixture.check_frames import rendered_check_frames

    torch.set_num_threads(1)
    embedder = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    bank = RecognizerBank.build([tiny_recognizer("probe", TEXTS, WEIGHTS, 0.0)], embedder)
    scores = bank.evaluate_batch(embedder.embed_images(rendered_check_frames()))[:, 0]
    return float(np.median(scores))


def _precision(diagnostics: list[DiagnosticArray]) -> str | None:
    for array in reversed(diagnostics):
        for status in array.status:
            values = {value.key: value.value for value in status.values}
            if status.name.startswith(NODE[1:]) and "precision" in values:
                return values["precision"]
    return None


def test_a_reload_moves_int8_to_fp32_when_the_new_recognizers_need_it(
        ros_install, start_node, ros_helper, tmp_path: Path):
    folder = tmp_path / "recognizers"
    folder.mkdir()
    save_recognizer(tiny_recognizer("door_open", TEXTS, WEIGHTS, -1.0), folder / "door.yaml")
    diagnostics = ros_helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
    node = start_node([
        "-p", f"recognizers:=['{folder}']",
        "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                     / "model_configs" / "tiny-random.json"),
        "-p", "device:=cpu", "-p", "backend:=onnxruntime", "-p", "precision:=int8",
        "-p", "threads:=1", "-p", f"encoder_cache_dir:={tmp_path / 'cache'}",
        "-r", f"__node:={NODE[1:]}"])
    deadline = time.monotonic() + 120
    while "active: recognising" not in node.output():
        assert node.alive() and time.monotonic() < deadline, node.output()[-3000:]
        time.sleep(0.2)
    assert "backend onnxruntime int8" in node.output(), node.output()[-3000:]

    save_recognizer(tiny_recognizer("light_on", TEXTS, [-1.0, 1.0], -1.0), folder / "light.yaml")
    kept = ros_helper.call(Trigger, f"{NODE}/reload", Trigger.Request(), timeout=120)
    assert kept.success, kept.message
    assert KEPT in node.output(), node.output()[-3000:]

    save_recognizer(tiny_recognizer("tight", TEXTS, WEIGHTS, _median_check_score()),
                    folder / "tight.yaml")
    moved = ros_helper.call(Trigger, f"{NODE}/reload", Trigger.Request(), timeout=120)
    assert moved.success, moved.message
    output = node.output()
    if MOVED not in output:
        # A CPU whose int8 error is small enough (e.g. VNNI's 8-bit kernel) may keep int8 even
        # for this recognizer; it must then have been judged again, and said so.
        assert output.count(KEPT) == 2, output[-3000:]
        return
    assert "'tight' decides as with torch fp32" in output, output[-3000:]
    ros_helper.wait_for(lambda: _precision(diagnostics) == "fp32", 10,
                        what="/diagnostics to show fp32")
