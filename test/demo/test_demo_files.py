"""Where ``make demo`` finds its bag, labels and recognizers: checkout first, then installed."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from clip_state_recognition.demo.config import CHECK_LAP, DemoConfig, DemoResult, check_inputs
from clip_state_recognition.demo.files import (DEFAULT_BAG, DEFAULT_LABELS, PROMPT_SPECS, SOURCE,
                                               demo_file, installed_node_prefix, source_checkout)
from clip_state_recognition.demo.loop import LoopRun, lap_window, summary_lines
from clip_state_recognition.demo import config as demo_config
from clip_state_recognition.demo import files as demo_files
from clip_state_recognition.errors import ClipStateError


def make_tree(root: Path, *relative: str) -> Path:
    for name in relative:
        (root / name).mkdir(parents=True, exist_ok=True)
    return root


def test_the_source_checkout_wins_and_the_share_folder_is_the_fallback(tmp_path):
    source = make_tree(tmp_path / "src", "data/demo_patrol")
    share = make_tree(tmp_path / "share", "data/demo_patrol", "recognizers/fixture")
    assert demo_file("data/demo_patrol", source=source, share=share) == \
        source / "data" / "demo_patrol"
    assert demo_file("recognizers/fixture", source=source, share=share) == \
        share / "recognizers" / "fixture"
    assert demo_file("data/demo_patrol", source=None, share=share) == \
        share / "data" / "demo_patrol"
    assert demo_file("data/other", source=None, share=share) == share / "data" / "other"


def test_a_source_checkout_is_recognised_by_its_package_files(tmp_path):
    assert source_checkout(tmp_path) is None
    (tmp_path / "package.xml").write_text("<package/>")
    (tmp_path / "setup.py").write_text("")
    assert source_checkout(tmp_path) == tmp_path
    assert SOURCE == Path(demo_files.__file__).resolve().parents[2], "tests run from a checkout"


def test_installed_without_its_bag_the_demo_says_where_it_looks(tmp_path, monkeypatch):
    monkeypatch.setattr(demo_config, "SOURCE", None)
    config = DemoConfig(bag=tmp_path / "data" / "demo_patrol" / "patrol_bag")
    with pytest.raises(ClipStateError) as caught:
        check_inputs(config)
    message = str(caught.value)
    assert "\n" not in message
    assert "share/clip_state_recognition/data/demo_patrol" in message
    assert "--bag DIR/patrol_bag --labels DIR/labels.yaml" in message


def test_installed_without_a_node_the_demo_fails_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "nothing_installed"))
    with pytest.raises(ClipStateError) as caught:
        installed_node_prefix()
    message = str(caught.value)
    assert "\n" not in message and "make demo" in message and "install/setup.bash" in message


def test_the_loop_replays_lap_2_of_the_demo_bag_and_fits_from_its_prompt_specs():
    from clip_state_recognition.bags.labels import load_labels
    from clip_state_recognition.offline.prompts import prompts_by_state

    truth = load_labels(DEFAULT_LABELS)
    assert lap_window(truth, DEFAULT_BAG, CHECK_LAP) == (35.0, 70.0)
    with pytest.raises(ClipStateError, match="the labels give 3 laps"):
        lap_window(truth, DEFAULT_BAG, 3)
    specs = prompts_by_state(sorted(PROMPT_SPECS.glob("*.yaml")), truth.names)
    for name in truth.names:
        assert name in specs and specs[name][0], name


def test_the_summary_compares_the_runs_and_says_whether_the_goal_is_met():
    from clip_state_recognition.ros.node_frame import NodeFrame
    from clip_state_recognition.usecases.bag_evaluation import StateAccuracy

    def run(key: str, correct: int, flips: int) -> LoopRun:
        frames = tuple(NodeFrame(stamp_ns=index, states={"door": index % 2 == 0},
                                 scores={}, raw_states={}) for index in range(flips + 1))
        per_state = {"door": StateAccuracy(name="door", true_positives=correct,
                                           false_negatives=24 - correct)}
        return LoopRun(key, key, DemoResult(frames, 24, per_state, {}))

    lines = summary_lines([run("fitted", 24, 5), run("fitted+filter", 22, 1)], ["door"])
    text = "\n".join(lines)
    assert "door    100.0%          91.7%" in text
    assert "changes        5              1" in text
    assert "filter off): met" in text
    missed = summary_lines([run("fitted", 20, 1)], ["door"])
    assert any(line.endswith("missed for door") for line in missed)
    assert "costs up to 2 frames at each change" in text
