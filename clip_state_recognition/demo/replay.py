"""One demo replay: :func:`run_demo`."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from clip_state_recognition.bags.labels import load_labels
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros.node_frame import NodeFrame
from clip_state_recognition.usecases.bag_evaluation import score_decisions
from clip_state_recognition.usecases.view_scoring import score_views
from clip_state_recognition.demo.files import NODE_NAME, PACKAGE, SOURCE, installed_node_prefix
from clip_state_recognition.demo.config import (
    DemoConfig, DemoResult, NODE_START_TIMEOUT_S, SETTLE_S, STATES_TOPIC, check_inputs)
from clip_state_recognition.demo.processes import (
    build_workspace, installed_prefix, log_tail, node_command, node_environment,
    replay_command, stop_process)
from clip_state_recognition.demo.table import LiveTable, bag_stamps, describe_paths


def run_demo(config: DemoConfig, *, printer: Callable[[str], None] = print) -> DemoResult:
    """Build, start the node, replay the bag into it over DDS and score what it published."""
    try:
        from clip_state_recognition.ros.states_monitor import StatesMonitor
    except ImportError as err:
        raise ClipStateError(f"the demo needs rclpy (ROS 2 Jazzy): {err}; run 'make venv' "
                             "(it installs the ROS 2 wheels) or source your ROS 2 set-up") from err

    check_inputs(config)
    truth = load_labels(config.labels)
    stamps = bag_stamps(Path(config.bag))
    first = min(stamps.values(), default=0)
    stop_ns = None if config.stop_s is None else first + int(config.stop_s * 1e9)
    window = {stamp: bag_time for stamp, bag_time in stamps.items()
              if bag_time >= first + int(config.start_s * 1e9)
              and (stop_ns is None or bag_time < stop_ns)}
    if SOURCE is None and not (Path(config.workspace) / "install" / PACKAGE).is_dir():
        prefix = installed_node_prefix()
        printer(f"no source checkout: using the installed {PACKAGE} in {prefix}")
    elif config.build and SOURCE is not None:
        printer(f"building {PACKAGE} into {config.workspace} ...")
        prefix = build_workspace(Path(config.workspace), source=SOURCE)
    else:
        prefix = installed_prefix(Path(config.workspace))
    environment = node_environment(prefix, domain_id=config.domain_id)
    node_log = Path(config.workspace) / "log" / "demo_state_recognizer.log"
    node_log.parent.mkdir(parents=True, exist_ok=True)
    node_process = replay_process = None
    frames: list[NodeFrame] = []
    table: LiveTable | None = None

    def on_frame(frame: NodeFrame) -> None:
        nonlocal table
        frames.append(frame)
        if config.live:
            if table is None:
                names = [name for name in truth.names if name in frame.states]
                others = [name for name in frame.states if name not in truth.states]
                if others:
                    printer(f"(the node also runs {', '.join(others)}: not labelled in "
                            f"{config.labels}, not shown)")
                table = LiveTable(names or list(frame.states), truth, stamps, printer)
                table.header()
            table.update(frame)

    monitor = StatesMonitor(STATES_TOPIC, on_frame, domain_id=config.domain_id)
    try:
        printer(f"starting {NODE_NAME} (model {config.model.model_ref().describe()}, "
                f"recognizers {describe_paths(config.recognizer_paths)}) ...")
        with open(node_log, "w", encoding="utf-8") as log:
            node_process = subprocess.Popen(node_command(prefix, config), env=environment,
                                            stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + NODE_START_TIMEOUT_S
        while monitor.publisher_count() < 1:
            if node_process.poll() is not None:
                raise ClipStateError(f"{NODE_NAME} exited with {node_process.returncode} "
                                     f"before it was ready:\n{log_tail(node_log)}")
            if time.monotonic() > deadline:
                raise ClipStateError(f"{NODE_NAME} did not come up within "
                                     f"{NODE_START_TIMEOUT_S:.0f} s:\n{log_tail(node_log)}")
            monitor.spin_once(0.1)
        span = ("" if len(window) == len(stamps) else
                f" from {truth.seconds(min(window.values())):.2f} to "
                f"{truth.seconds(max(window.values())):.2f} s")
        printer(f"replaying {config.bag}{span} ({len(window)} frames) at {config.rate:g}x "
                "over DDS")
        replay_process = subprocess.Popen(replay_command(config), env=environment,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True)
        while replay_process.poll() is None:
            monitor.spin_once(0.05)
            if node_process.poll() is not None:
                raise ClipStateError(f"{NODE_NAME} stopped during the replay (exit "
                                     f"{node_process.returncode}):\n{log_tail(node_log)}")
        replay_output = replay_process.communicate()[0]
        if replay_process.returncode != 0:
            raise ClipStateError(f"the replay failed (exit {replay_process.returncode}):\n"
                                 f"{replay_output.strip()}")
        last_stamp = max(window, key=window.__getitem__) if window else None
        settle = time.monotonic() + SETTLE_S
        while time.monotonic() < settle:
            monitor.spin_once(0.05)
            if frames and frames[-1].stamp_ns == last_stamp:
                break
    finally:
        stop_process(replay_process)
        stop_process(node_process)
        monitor.close()
    if not frames:
        raise ClipStateError(f"{NODE_NAME} published nothing on {STATES_TOPIC}:\n"
                             f"{log_tail(node_log)}")
    names = [name for name in truth.names if name in frames[0].states]
    per_state = score_decisions(
        ((stamps.get(frame.stamp_ns, frame.stamp_ns), frame.states) for frame in frames),
        truth, names=names)
    views = score_views(((stamps.get(frame.stamp_ns, frame.stamp_ns), frame.states,
                          frame.in_view) for frame in frames), truth, names=names)
    return DemoResult(tuple(frames), len(window), per_state, stamps, views)
