"""``make demo``: the loop a robot user lives in, over real DDS, with the fixture model and
the demo patrol bag (three laps, ``data/demo_patrol/``).

::

    python -m clip_state_recognition.demo [--rate 4] [--fitted DIR] [--no-build] [--domain-id N]

1. builds the package with colcon into ``build/demo_ws`` (the repository stays clean);
2. fits one recognizer per labelled state on **lap 1** of the bag, as ``clip-state embed
   --bag ... --split lap:1`` and ``clip-state optimize`` would, and writes them with their
   reports to a temporary folder (kept; ``--fitted DIR`` to choose);
3. starts the installed ``state_recognizer`` node with them and replays only **lap 2** into
   it with ``clip-state replay --start --stop`` (a separate process, so every frame crosses
   DDS), printing a live table of states as they change (from the node's ``~/states``) and
   then each state's accuracy against ``labels.yaml`` on the frames the node processed;
4. does it again with the node's stability filter on (``consecutive_frames`` 3), and again
   with each state's **view gate** (fitted on lap 1 too: in-view frames against
   out-of-view ones, stored in the recognizer file): out of view the node holds the state;
5. and all three again with the recognizers shipped in ``recognizers/fixture/`` (fitted on
   renders, not on the patrol; their gates on renders of the other scene families); then
   prints the runs side by side, whether every state reached 90 % with the lap-1
   recognizers, filter off, and per state what the gate changes
   (:func:`~clip_state_recognition.demo.loop.format_gate_comparison`, scored as
   ``clip-state evaluate --bag`` scores).

:func:`run_demo` is one such replay (the whole bag by default); :func:`run_loop` the loop.

Ctrl-C stops the node and the replay and exits 130. Missing pieces (model, recognizers,
bag, colcon) are reported in one line with the command that makes them.

Installed (``colcon build`` puts the bag and the recognizers into
``share/clip_state_recognition/``), it reads its data there and runs the installed node
instead of building; with neither a checkout nor an installed node it says so in one line.
"""

from __future__ import annotations

# What tests and scripts reach as ``demo.NAME``; everything else lives in the submodules.
from clip_state_recognition.demo.files import (
    DEFAULT_BAG,
    DEFAULT_LABELS,
    DEFAULT_RECOGNIZERS,
    PROMPT_SPECS,
    SOURCE,
    demo_file,
    installed_node_prefix,
    source_checkout,
)
from clip_state_recognition.demo.config import (
    CHECK_LAP,
    CONSECUTIVE_FRAMES,
    GATE_FRAMES_TO_RIGHT,
    GOAL,
    IMAGE_TOPIC,
    DemoConfig,
    DemoResult,
    check_inputs,
)
from clip_state_recognition.demo.table import published_changes
from clip_state_recognition.demo.replay import run_demo
from clip_state_recognition.demo.loop import (
    LoopRun,
    gate_goal_misses,
    lap_window,
    run_loop,
    summary_lines,
)
from clip_state_recognition.demo.cli import main

__all__ = [
    "CHECK_LAP", "CONSECUTIVE_FRAMES", "DEFAULT_BAG", "DEFAULT_LABELS", "DEFAULT_RECOGNIZERS",
    "GATE_FRAMES_TO_RIGHT", "GOAL", "IMAGE_TOPIC", "PROMPT_SPECS", "SOURCE", "DemoConfig",
    "DemoResult", "LoopRun", "check_inputs", "demo_file", "gate_goal_misses",
    "installed_node_prefix", "lap_window", "main", "published_changes", "run_demo",
    "run_loop", "source_checkout", "summary_lines",
]
