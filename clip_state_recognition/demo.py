"""``make demo``: the whole loop over real DDS, with the fixture model and the demo patrol bag.

::

    python -m clip_state_recognition.demo [--rate 2] [--no-build] [--domain-id N]

1. builds the package with colcon into ``build/demo_ws`` (the repository stays clean);
2. starts the installed ``state_recognizer`` node with the fixture CLIP model
   (``clip_state_recognition/models/fixture_clip``) and ``recognizers/fixture/``;
3. replays ``data/demo_patrol/patrol_bag`` into it with ``clip-state replay`` (a separate
   process, so every frame crosses DDS);
4. prints a live table of states as they change (from the node's ``~/states``), then each
   state's accuracy against ``data/demo_patrol/labels.yaml`` on the frames the node
   processed, and exits 0.

Ctrl-C stops the node and the replay and exits 130. Missing pieces (model, recognizers,
bag, colcon) are reported in one line with the command that makes them.

From a source checkout the demo builds the package first. Installed (``colcon build``
installs the bag and the recognizers into ``share/clip_state_recognition/``), it finds its
data in the package's share folder and runs the installed node instead of building; with
neither a checkout nor an installed node it says so in one line.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from clip_state_recognition.bags.bag_files import header_stamp_ns, iter_image_messages
from clip_state_recognition.bags.labels import GroundTruth, load_labels
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros.node_frame import NodeFrame
from clip_state_recognition.usecases.bag_evaluation import (
    StateAccuracy,
    format_accuracy_table,
    score_decisions,
)

PACKAGE = "clip_state_recognition"
REPO_ROOT = Path(__file__).resolve().parents[1]
"""The source checkout this module sits in, when it does (see :func:`source_checkout`)."""
NODE_NAME = "state_recognizer"


def source_checkout(root: Path = REPO_ROOT) -> Path | None:
    """``root`` when it is this package's source tree (``package.xml`` and ``setup.py``)."""
    return root if (root / "package.xml").is_file() and (root / "setup.py").is_file() else None


def installed_share() -> Path | None:
    """The installed ``share/clip_state_recognition`` folder, if the package is installed."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, OSError, ValueError):
        pass
    share = Path(sys.prefix) / "share" / PACKAGE
    return share if share.is_dir() else None


def demo_file(relative: str, *, source: Path | None, share: Path | None) -> Path:
    """Where the demo finds ``relative``: the source tree, else the installed share folder.

    When neither holds it, the path it would have in the source tree (or the share folder
    without a checkout), so that :func:`check_inputs` names it.
    """
    for root in (source, share):
        if root is not None and (root / relative).exists():
            return root / relative
    return (source or share or REPO_ROOT) / relative


def installed_node_prefix() -> Path:
    """The install prefix holding the ``state_recognizer`` executable (no source checkout).

    Raises:
        ClipStateError: the package is neither a source checkout nor installed with its node.
    """
    candidates: list[Path] = []
    try:
        from ament_index_python.packages import get_package_prefix

        candidates.append(Path(get_package_prefix(PACKAGE)))
    except (ImportError, LookupError, OSError, ValueError):
        pass
    candidates.append(Path(sys.prefix))
    for prefix in candidates:
        if (prefix / "lib" / PACKAGE / NODE_NAME).is_file():
            return prefix
    raise ClipStateError(
        f"the demo needs the state_recognizer node: {REPO_ROOT} is no source checkout to "
        f"build it from, and no installed {PACKAGE} has lib/{PACKAGE}/{NODE_NAME}; run "
        "'make demo' in a checkout, or source a colcon install (install/setup.bash)")


SOURCE = source_checkout()
SHARE = None if SOURCE is not None else installed_share()
DEMO_DATA = demo_file("data/demo_patrol", source=SOURCE, share=SHARE)
DEFAULT_BAG = DEMO_DATA / "patrol_bag"
DEFAULT_LABELS = DEMO_DATA / "labels.yaml"
DEFAULT_RECOGNIZERS = demo_file("recognizers/fixture", source=SOURCE, share=SHARE)
DEFAULT_WORKSPACE = (SOURCE / "build" / "demo_ws" if SOURCE is not None
                     else Path(tempfile.gettempdir()) / f"{PACKAGE}_demo")
"""colcon's build, install and log folders from a checkout; installed, only the logs."""
IMAGE_TOPIC = "/camera/image_raw/compressed"
STATES_TOPIC = f"/{NODE_NAME}/states"
NODE_START_TIMEOUT_S = 180.0
SETTLE_S = 3.0
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs.

    Attributes:
        bag: The bag to replay.
        labels: Its ground-truth intervals.
        recognizers: Recognizer folder (or file) for the node.
        model: The CLIP model the recognizers were made for.
        workspace: Where colcon builds and installs (``build``, ``install``, ``log``); the
            node's log goes to its ``log`` folder.
        rate: Replay speed factor.
        domain_id: ``ROS_DOMAIN_ID`` for the node, the replay and the monitor (``None``:
            the environment's).
        build: Run colcon first from the source checkout (otherwise use the install in
            ``workspace``); without a checkout, the installed package is used.
        live: Print the live table of state changes.
        node_parameters: Extra ``name:=value`` node parameters.
    """

    bag: Path = DEFAULT_BAG
    labels: Path = DEFAULT_LABELS
    recognizers: Path = DEFAULT_RECOGNIZERS
    model: ModelSpec = field(default_factory=ModelSpec.fixture)
    workspace: Path = DEFAULT_WORKSPACE
    rate: float = 1.0
    domain_id: int | None = None
    build: bool = True
    live: bool = True
    node_parameters: tuple[str, ...] = ()


@dataclass(frozen=True)
class DemoResult:
    """The outcome of :func:`run_demo`.

    Attributes:
        frames: What the node published, per processed frame, in arrival order.
        bag_frames: Frames in the bag.
        per_state: Accuracy of the published states against the ground truth.
        bag_time_of_stamp: Header stamp to bag time, for every bag frame.
    """

    frames: tuple[NodeFrame, ...]
    bag_frames: int
    per_state: dict[str, StateAccuracy]
    bag_time_of_stamp: dict[int, int]


def check_inputs(config: DemoConfig) -> None:
    """Fail early, in one line each, on what the demo needs and does not find.

    Raises:
        ClipStateError: naming the missing piece and the command that makes it.
    """
    model = config.model
    if model.config is not None and not Path(model.config).exists():
        raise ClipStateError(f"the fixture model is missing ({model.config}); train it with "
                             "'make fixture-model'")
    if model.config is not None and Path(model.config).is_dir() and model.weights_path() is None:
        raise ClipStateError(f"the fixture model folder {model.config} has no weights file; "
                             "train it with 'make fixture-model'")
    recognizers = Path(config.recognizers)
    if not recognizers.exists() or (recognizers.is_dir() and not any(recognizers.glob("*.yaml"))):
        raise ClipStateError(f"no recognizer files in {recognizers}; fit them with "
                             "'make fixture-model' (it writes recognizers/fixture/)")
    if not (Path(config.bag) / "metadata.yaml").is_file():
        if SOURCE is None:
            raise ClipStateError(
                f"the demo bag {config.bag} is missing: installed, the demo reads "
                f"share/{PACKAGE}/data/demo_patrol (colcon build installs it); reinstall the "
                "package, or write a bag with 'python -m clip_state_recognition.fixture."
                "patrol --out DIR' and pass --bag DIR/patrol_bag --labels DIR/labels.yaml")
        raise ClipStateError(f"the demo bag {config.bag} is missing; write it with "
                             "'python -m clip_state_recognition.fixture.patrol --out "
                             f"{Path(config.bag).parent}'")
    if not Path(config.labels).is_file():
        raise ClipStateError(f"the labels file {config.labels} is missing; write it with "
                             "'python -m clip_state_recognition.fixture.patrol --out "
                             f"{Path(config.labels).parent} --force'")
    if not config.rate > 0:
        raise ClipStateError(f"--rate must be positive, got {config.rate}")


def _colcon() -> list[str]:
    candidate = Path(sys.executable).parent / "colcon"
    if candidate.is_file():
        return [str(candidate)]
    try:
        import colcon_core  # noqa: F401
    except ImportError as err:
        raise ClipStateError("colcon is not installed; run 'make venv' (it installs "
                             "colcon-common-extensions)") from err
    return [sys.executable, "-m", "colcon"]


def build_workspace(workspace: Path, *, source: Path = REPO_ROOT) -> Path:
    """Build and install the package with colcon; returns the package's install prefix.

    Raises:
        ClipStateError: colcon is missing or the build fails (with the end of its output).
    """
    workspace.mkdir(parents=True, exist_ok=True)
    command = [*_colcon(), "--log-base", str(workspace / "log"), "build",
               "--base-paths", str(source), "--build-base", str(workspace / "build"),
               "--install-base", str(workspace / "install"), "--packages-select", PACKAGE]
    result = subprocess.run(command, cwd=source, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).strip().splitlines()[-15:])
        raise ClipStateError(f"colcon build failed (exit {result.returncode}):\n{tail}")
    return installed_prefix(workspace)


def installed_prefix(workspace: Path) -> Path:
    """The install prefix of the package in ``workspace``.

    Raises:
        ClipStateError: the package is not installed there.
    """
    prefix = workspace / "install" / PACKAGE
    if not (prefix / "lib" / PACKAGE / NODE_NAME).is_file():
        raise ClipStateError(f"no installed {NODE_NAME} under {prefix}; build first (drop "
                             "--no-build)")
    return prefix


def node_environment(prefix: Path, *, domain_id: int | None) -> dict[str, str]:
    """The environment of an installed package's processes (what ``setup.bash`` would set)."""
    environment = dict(os.environ)
    site = sorted((prefix / "lib").glob("python3*/site-packages"))
    paths = [str(path) for path in site] + [environment.get("PYTHONPATH", "")]
    environment["PYTHONPATH"] = os.pathsep.join(path for path in paths if path)
    environment["AMENT_PREFIX_PATH"] = os.pathsep.join(
        path for path in (str(prefix), environment.get("AMENT_PREFIX_PATH", "")) if path)
    environment.setdefault("OMP_NUM_THREADS", "1")
    environment["PYTHONUNBUFFERED"] = "1"
    if domain_id is not None:
        environment["ROS_DOMAIN_ID"] = str(domain_id)
    return environment


def node_command(prefix: Path, config: DemoConfig) -> list[str]:
    """The command line that starts the installed node for the demo."""
    model = config.model
    parameters = [
        f"image_topic:={IMAGE_TOPIC}", "compressed:=true", "image_reliability:=reliable",
        f"recognizers:=['{Path(config.recognizers).resolve()}']",
        f"model_name:={model.name}", f"model_pretrained:={model.pretrained or 'none'}",
        "device:=cpu"]
    if model.config is not None:
        parameters.append(f"model_config:={Path(model.config).resolve()}")
    if model.checkpoint is not None:
        parameters.append(f"model_checkpoint:={Path(model.checkpoint).resolve()}")
    parameters += config.node_parameters
    command = [str(prefix / "lib" / PACKAGE / NODE_NAME), "--ros-args"]
    for parameter in parameters:
        command += ["-p", parameter]
    return command


def replay_command(config: DemoConfig) -> list[str]:
    """The command line of the replay (``clip-state replay`` as a module)."""
    return [sys.executable, "-m", "clip_state_recognition.ros.replay_node", str(config.bag),
            "--topic", IMAGE_TOPIC, "--rate", f"{config.rate:g}", "--wait-for-subscribers",
            "1", "--wait-timeout", "60", "--start-delay", "1.0", "--quiet"]


def bag_stamps(bag: Path) -> dict[int, int]:
    """Header stamp to bag time of every image frame of ``bag``."""
    return {header_stamp_ns(message): bag_time
            for bag_time, _, message in iter_image_messages(bag, topic=IMAGE_TOPIC)}


class LiveTable:
    """Prints one row whenever one of its published states changes, with the state in view."""

    def __init__(self, names: Sequence[str], truth: GroundTruth, stamps: dict[int, int],
                 printer: Callable[[str], None]):
        self._names = list(names)
        self._truth = truth
        self._stamps = stamps
        self._printer = printer
        self._last: dict[str, bool | None] | None = None
        self._widths = [max(len(name), 5) for name in self._names]

    def header(self) -> None:
        """Print the column names."""
        cells = "  ".join(f"{name:^{width}}" for name, width in zip(self._names, self._widths))
        self._printer(f"{'bag t':>7}  {cells}  in view (truth)")

    def update(self, frame: NodeFrame) -> None:
        """Print a row if any of the table's states differs from the last row."""
        shown = {name: frame.states.get(name) for name in self._names}
        if self._last == shown:
            return
        bag_time = self._stamps.get(frame.stamp_ns, frame.stamp_ns)
        cells = []
        for name, width in zip(self._names, self._widths):
            value = frame.states.get(name)
            text = "-" if value is None else ("ON" if value else "off")
            if self._last is not None and self._last.get(name) != value:
                text = f"*{text}*"
            cells.append(f"{text:^{width}}")
        in_view = []
        for name in self._names:
            label = self._truth.label(name, bag_time) if name in self._truth.states else None
            if label is not None:
                verdict = "ok" if frame.states.get(name) == (label > 0) else "WRONG"
                in_view.append(f"{name} ({'ON' if label > 0 else 'off'}, {verdict})")
        seconds = self._truth.seconds(bag_time)
        self._printer(f"{seconds:6.2f}s  {'  '.join(cells)}  {', '.join(in_view) or '-'}")
        self._last = shown


def _stop(process: subprocess.Popen[Any] | None, *, timeout_s: float = 15.0) -> None:
    if process is None or process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)


def _log_tail(path: Path, lines: int = 12) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").strip().splitlines()[-lines:])
    except OSError:
        return "(no log)"


def run_demo(config: DemoConfig, *, printer: Callable[[str], None] = print) -> DemoResult:
    """Build, start the node, replay the bag into it over DDS and score what it published.

    Args:
        config: What to run.
        printer: Where progress and the live table go.

    Returns:
        The :class:`DemoResult`.

    Raises:
        ClipStateError: an input is missing, the build fails, the node does not start or
            publishes nothing.
    """
    try:
        from clip_state_recognition.ros.states_monitor import StatesMonitor
    except ImportError as err:
        raise ClipStateError(f"the demo needs rclpy (ROS 2 Jazzy): {err}; run 'make venv' "
                             "(it installs the ROS 2 wheels) or source your ROS 2 set-up"
                             ) from err

    check_inputs(config)
    truth = load_labels(config.labels)
    stamps = bag_stamps(Path(config.bag))
    if SOURCE is None and not (Path(config.workspace) / "install" / PACKAGE).is_dir():
        prefix = installed_node_prefix()
        printer(f"no source checkout: using the installed {PACKAGE} in {prefix}")
    elif config.build and SOURCE is not None:
        printer(f"building {PACKAGE} into {config.workspace} ...")
        prefix = build_workspace(Path(config.workspace), source=SOURCE)
    else:
        prefix = installed_prefix(Path(config.workspace))
    environment = node_environment(prefix, domain_id=config.domain_id)
    log_dir = Path(config.workspace) / "log"
    log_dir.mkdir(parents=True, exist_ok=True)
    node_log = log_dir / "demo_state_recognizer.log"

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
                f"recognizers {config.recognizers}) ...")
        with open(node_log, "w", encoding="utf-8") as log:
            node_process = subprocess.Popen(node_command(prefix, config), env=environment,
                                            stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + NODE_START_TIMEOUT_S
        while monitor.publisher_count() < 1:
            if node_process.poll() is not None:
                raise ClipStateError(f"{NODE_NAME} exited with {node_process.returncode} "
                                     f"before it was ready:\n{_log_tail(node_log)}")
            if time.monotonic() > deadline:
                raise ClipStateError(f"{NODE_NAME} did not come up within "
                                     f"{NODE_START_TIMEOUT_S:.0f} s:\n{_log_tail(node_log)}")
            monitor.spin_once(0.1)
        printer(f"replaying {config.bag} ({len(stamps)} frames) at {config.rate:g}x over DDS")
        replay_process = subprocess.Popen(replay_command(config), env=environment,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True)
        while replay_process.poll() is None:
            monitor.spin_once(0.05)
            if node_process.poll() is not None:
                raise ClipStateError(f"{NODE_NAME} stopped during the replay (exit "
                                     f"{node_process.returncode}):\n{_log_tail(node_log)}")
        replay_output = replay_process.communicate()[0]
        if replay_process.returncode != 0:
            raise ClipStateError(f"the replay failed (exit {replay_process.returncode}):\n"
                                 f"{replay_output.strip()}")
        last_stamp = max(stamps) if stamps else None
        settle = time.monotonic() + SETTLE_S
        while time.monotonic() < settle:
            monitor.spin_once(0.05)
            if frames and frames[-1].stamp_ns == last_stamp:
                break
    finally:
        _stop(replay_process)
        _stop(node_process)
        monitor.close()
    if not frames:
        raise ClipStateError(f"{NODE_NAME} published nothing on {STATES_TOPIC}:\n"
                             f"{_log_tail(node_log)}")
    names = [name for name in truth.names if name in frames[0].states]
    per_state = score_decisions(
        ((stamps.get(frame.stamp_ns, frame.stamp_ns), frame.states) for frame in frames),
        truth, names=names)
    return DemoResult(tuple(frames), len(stamps), per_state, stamps)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m clip_state_recognition.demo``; returns the exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m clip_state_recognition.demo",
        description="Replay the demo patrol bag through the state_recognizer node over DDS "
        "and score the published states against the ground truth.")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed (default 1)")
    parser.add_argument("--bag", type=Path, default=DEFAULT_BAG)
    parser.add_argument("--labels", type=Path, default=DEFAULT_LABELS)
    parser.add_argument("--recognizers", type=Path, default=DEFAULT_RECOGNIZERS)
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID for the demo's processes (default: environment)")
    parser.add_argument("--no-build", action="store_true",
                        help="use the existing build/demo_ws install")
    args = parser.parse_args(argv)
    config = DemoConfig(bag=args.bag, labels=args.labels, recognizers=args.recognizers,
                        rate=args.rate, domain_id=args.domain_id, build=not args.no_build)
    try:
        result = run_demo(config)
    except ClipStateError as error:
        print(f"demo: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    print()
    print(f"the node processed {len(result.frames)} of {result.bag_frames} frames; accuracy "
          "of its published states against the ground truth (frames where the state is in "
          "view):")
    print(format_accuracy_table(result.per_state))
    return 0


if __name__ == "__main__":
    sys.exit(main())
