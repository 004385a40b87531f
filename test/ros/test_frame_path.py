"""A camera frame passes through at most ten of the package's files, subscription to ``Bool``,
and doc/ARCHITECTURE.md's "A camera frame" section names every one of them.

Checked on the installed node: ``frame_path_probe.py`` records which package files
the inference thread ever calls into (it only takes frames, scores them and publishes), while
frames arrive, some changed and some repeated (frame reuse), for the node's defaults (an
exported backend from a prepared encoder) and for ``backend:=torch``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sensor_msgs.msg import Image
from std_msgs.msg import Bool

from architecture_doc import named_paths, section
from ros_support import LATCHED, RELIABLE, build_scene, image_message

PROBE = Path(__file__).with_name("frame_path_probe.py")
TOPIC = "/path_camera/rgb/image_raw"
MOST_FILES = 10

# The steps ARCHITECTURE.md names, each of which every processed frame must run.
ALWAYS = {"ros/frame_source.py", "usecases/scoring.py", "core/bank.py",
          "ros/state_publishers.py"}


@pytest.mark.parametrize("backend", [
    "auto",  # the node's defaults: the prepared encoder on an exported backend
    pytest.param("torch", marks=pytest.mark.slow)])
def test_a_frame_passes_through_at_most_ten_files(backend, ros_install, ros_env, ros_helper,
                                                  tmp_path: Path):
    scene = build_scene()
    recognizers = scene.write(tmp_path / "recognizers")
    out = tmp_path / "files.json"
    node_name = f"path_{backend}"
    arguments = [
        "-r", f"image:={TOPIC}", "-r", f"__node:={node_name}",
        "-p", f"recognizers:=['{recognizers}']",
        "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                     / "model_configs" / "tiny-random.json"),
        "-p", "device:=cpu", "-p", "threads:=1", "-p", f"backend:={backend}",
        "-p", f"encoder_cache_dir:={tmp_path / 'cache'}"]
    with open(tmp_path / "node.log", "wb") as log:
        process = subprocess.Popen([sys.executable, str(PROBE), str(out), "--ros-args",
                                    *arguments], env=ros_env, cwd=tmp_path, stdout=log,
                                   stderr=subprocess.STDOUT)
    try:
        states = ros_helper.collect(Bool, "/state/door_open", LATCHED)
        publisher = ros_helper.node.create_publisher(Image, TOPIC, RELIABLE)
        ros_helper.wait_for(lambda: publisher.get_subscription_count() > 0, 120,
                            what="the node's image subscription")
        for sent, frame_name in enumerate(["a", "b", "a", "a", "b", "b"], start=1):
            publisher.publish(image_message(scene.frames[frame_name], seconds=500 + sent))
            ros_helper.wait_for(lambda count=sent: len(states) >= count
                                or process.poll() is not None,
                                60, what=f"the state of frame {sent}")
        assert process.poll() is None, (tmp_path / "node.log").read_text()[-3000:]
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    files = set(json.loads(out.read_text())["inference"])
    listing = "\n  ".join(sorted(files))
    assert ALWAYS <= files, f"the probe missed a step of the path; it saw:\n  {listing}"
    assert len(files) <= MOST_FILES, (
        f"a frame passes through {len(files)} files (at most {MOST_FILES}):\n  {listing}")
    unnamed = files - set(named_paths(section("A camera frame")))
    assert not unnamed, f"ARCHITECTURE.md's frame path does not name {sorted(unnamed)}"
