"""The node on other image encoders: ONNX Runtime, and a torch-free exported bundle.

Each runs the demo (the patrol bag replayed over DDS into the installed node) and must publish,
frame by frame (matched by header stamp), the decisions the torch fp32 offline evaluation
computes for the same frames; the node's log must name the backend it actually ran (no silent
fallback). The bundle node must also run without torch in the process and refuse, with one
line saying to re-export, a recognizer whose prompts the bundle lacks.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("onnxruntime")

from clip_state_recognition.demo.config import DemoConfig
from clip_state_recognition.demo.files import DEFAULT_RECOGNIZERS
from clip_state_recognition.demo.replay import run_demo
from clip_state_recognition.core.model_spec import FIXTURE_DIR, ModelSpec
from clip_state_recognition.core.recognizer_file import save_recognizer
from ros_support import tiny_recognizer

FIXTURE = ModelSpec.fixture()
RECOGNIZERS = DEFAULT_RECOGNIZERS
MARGIN_TOLERANCE = 1e-4
"""Decisions closer than this to the threshold may differ by float rounding."""
MIN_AGREEMENT = 0.99
"""The issue's bar: identical decisions on at least 99 % of the frames compared."""
MIN_FRAMES = 50
# slow: three nodes replay the demo bag (torch, onnxruntime, bundle): make test-slow (CI).
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    FIXTURE.weights_path() is None or not any(RECOGNIZERS.glob("*.yaml")),
    reason="the fixture model or recognizers/fixture/ is missing (make fixture-model)")]


def _run_demo(ros_install, *node_parameters: str):
    workspace = ros_install.prefix.parents[1]
    config = DemoConfig(recognizers=RECOGNIZERS, rate=2.0, live=False, build=False,
                             workspace=workspace, node_parameters=node_parameters)
    result = run_demo(config, printer=lambda line: None)
    log = (workspace / "log" / "demo_state_recognizer.log").read_text(errors="replace")
    return result, log


def _assert_same_decisions(run, offline) -> None:
    by_stamp = {frame.stamp_ns: frame for frame in offline.frames}
    compared = differing = 0
    differences = []
    for published in run.frames:
        expected = by_stamp[published.stamp_ns]
        for index, name in enumerate(offline.names):
            margin = expected.scores[index] - offline.thresholds[index]
            if abs(margin) <= MARGIN_TOLERANCE:
                continue
            compared += 1
            if published.raw_states[name] != expected.raw_states[index]:
                differing += 1
                differences.append(f"{name}@{published.stamp_ns} margin {margin:+.5f}")
    assert len(run.frames) >= MIN_FRAMES, f"only {len(run.frames)} frames processed"
    assert compared >= MIN_FRAMES * len(offline.names)
    assert (compared - differing) / compared >= MIN_AGREEMENT, differences[:20]


def test_onnxruntime_node_decides_the_demo_bag_like_torch(ros_install, torch_offline,
                                                          tmp_path: Path):
    run, log = _run_demo(ros_install, "backend:=onnxruntime", "precision:=fp32",
                         f"encoder_cache_dir:={tmp_path / 'cache'}", "threads:=1")
    assert "backend onnxruntime fp32, 1 thread(s)" in log, log[-2000:]
    assert "not used, running torch fp32 instead" not in log
    _assert_same_decisions(run, torch_offline)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from clip_state_recognition.cli.main import main

    root = tmp_path_factory.mktemp("node_bundle")
    assert main(["export", "--model-config", str(FIXTURE_DIR), "--bundle", str(root / "b"),
                 "--recognizers", str(RECOGNIZERS), "--cache-dir", str(root / "c"),
                 "--precisions", "fp32", "--threads", "1"]) == 0
    return root / "b"


def test_bundle_node_decides_the_demo_bag_like_torch(ros_install, torch_offline, bundle):
    run, log = _run_demo(ros_install, f"encoder_bundle:={bundle}", "threads:=1")
    assert "backend bundle:onnxruntime fp32" in log, log[-2000:]
    _assert_same_decisions(run, torch_offline)


def test_bundle_node_runs_without_torch_and_refuses_prompts_it_lacks(start_node, bundle,
                                                                     tmp_path: Path):
    extra = tmp_path / "fridge_open.yaml"
    save_recognizer(tiny_recognizer("fridge_open", ["a zebra-striped fridge door ajar",
                                                    "a zebra-striped fridge door shut"],
                                    [1.0, -1.0], 0.0,
                                    model=DemoConfig().model.model_ref()), extra)
    node = start_node(["-p", f"encoder_bundle:={bundle}", "-p", "threads:=1",
                       "-p", f"recognizers:=['{RECOGNIZERS}', '{extra}']",
                       "-r", "__node:=bundle_robot"])
    deadline = time.monotonic() + 60
    while "active: recognising" not in node.output():
        assert node.alive(), node.output()[-3000:]
        assert time.monotonic() < deadline, node.output()[-3000:]
        time.sleep(0.2)
    maps = Path(f"/proc/{node.process.pid}/maps").read_text()
    assert "libtorch" not in maps, "the bundle node loaded torch"
    refusals = [line for line in node.output().splitlines()
                if "recognizer skipped" in line and "fridge_open" in line]
    assert len(refusals) == 1, refusals
    assert "not in the encoder bundle" in refusals[0] and "re-export" in refusals[0]
    assert "on a machine with torch" in refusals[0]
    assert "door_open" in node.output(), "the bundle's own recognizers still run"
