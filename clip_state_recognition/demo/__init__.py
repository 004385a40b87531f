"""``make demo`` (``python -m clip_state_recognition.demo``): fit a recognizer and view gate per
labelled state on lap 1 of the demo patrol bag, replay lap 2 through the colcon-built node
over real DDS (filter off, on, with the gates; also with the shipped recognizers) and score
what it published. Installed, it uses ``share/clip_state_recognition/`` and its node.
"""

from __future__ import annotations

from clip_state_recognition.demo.files import (DEFAULT_BAG, DEFAULT_LABELS, DEFAULT_RECOGNIZERS,
                                               PROMPT_SPECS, SOURCE, demo_file,
                                               installed_node_prefix, source_checkout)
from clip_state_recognition.demo.config import (CHECK_LAP, CONSECUTIVE_FRAMES,
                                                GATE_FRAMES_TO_RIGHT, GOAL, IMAGE_TOPIC,
                                                DemoConfig, DemoResult, check_inputs)
from clip_state_recognition.demo.table import published_changes
from clip_state_recognition.demo.replay import run_demo
from clip_state_recognition.demo.loop import (LoopRun, gate_goal_misses, lap_window, run_loop,
                                              summary_lines)
from clip_state_recognition.demo.cli import main

__all__ = [
    "CHECK_LAP", "CONSECUTIVE_FRAMES", "DEFAULT_BAG", "DEFAULT_LABELS", "DEFAULT_RECOGNIZERS",
    "GATE_FRAMES_TO_RIGHT", "GOAL", "IMAGE_TOPIC", "PROMPT_SPECS", "SOURCE", "DemoConfig",
    "DemoResult", "LoopRun", "check_inputs", "demo_file", "gate_goal_misses",
    "installed_node_prefix", "lap_window", "main", "published_changes", "run_demo",
    "run_loop", "source_checkout", "summary_lines",
]
