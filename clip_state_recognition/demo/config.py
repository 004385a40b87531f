"""What a demo run is given (:class:`DemoConfig`), what it returns (:class:`DemoResult`),
the loop's constants and the early one-line checks of its inputs (:func:`check_inputs`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from clip_state_recognition.fixture.demo_patrol import DEMO_PATROL
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros.node_frame import NodeFrame
from clip_state_recognition.usecases.bag_evaluation import (
    StateAccuracy,
)
from clip_state_recognition.usecases.view_scoring import ViewScore
from clip_state_recognition.demo.files import (
    DEFAULT_BAG, DEFAULT_LABELS, DEFAULT_RECOGNIZERS, DEFAULT_WORKSPACE, NODE_NAME, PACKAGE,
    SOURCE)


IMAGE_TOPIC = "/camera/image_raw/compressed"
STATES_TOPIC = f"/{NODE_NAME}/states"


FIT_LAP = 0
"""Lap the demo fits on (from 0: lap 1)."""
CHECK_LAP = 1
"""Lap it replays through the node (lap 2)."""
CONSECUTIVE_FRAMES = 3
"""The stability filter of the filtered runs."""
GOAL = 0.9
"""Every state's accuracy on the check lap with the fitted recognizers, filter off."""
GATE_FRAMES_TO_RIGHT = 2
"""The gate's goal: every state right within this many frames of coming into view (and no
change while out of view, in-view accuracy no lower than without the gate)."""
DEMO_RATE = 4.0
"""Replay speed of ``make demo`` (the fixture model takes a few ms per frame)."""
NODE_START_TIMEOUT_S = 180.0
SETTLE_S = 3.0
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs.

    Attributes:
        bag: The bag to replay.
        labels: Its ground-truth intervals.
        recognizers: Recognizer folder or file for the node, or several.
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
        start_s: Replay from this many seconds after the bag's first message.
        stop_s: Replay up to this many seconds after it (``None``: to the end).
    """

    bag: Path = DEFAULT_BAG
    labels: Path = DEFAULT_LABELS
    recognizers: Path | tuple[Path, ...] = DEFAULT_RECOGNIZERS
    model: ModelSpec = field(default_factory=ModelSpec.fixture)
    workspace: Path = DEFAULT_WORKSPACE
    rate: float = 1.0
    domain_id: int | None = None
    build: bool = True
    live: bool = True
    node_parameters: tuple[str, ...] = ()
    start_s: float = 0.0
    stop_s: float | None = None

    @property
    def recognizer_paths(self) -> tuple[Path, ...]:
        """The recognizer files and folders, as a tuple."""
        paths = self.recognizers
        return tuple(Path(path) for path in paths) if isinstance(paths, tuple) \
            else (Path(paths),)


@dataclass(frozen=True)
class DemoResult:
    """The outcome of :func:`run_demo`.

    Attributes:
        frames: What the node published, per processed frame, in arrival order.
        bag_frames: Frames in the bag (in the replayed window).
        per_state: Accuracy of the published states against the ground truth.
        bag_time_of_stamp: Header stamp to bag time, for every bag frame.
        views: Per state, changes in and out of view, frames to the right value and (with
            a gate) the gate's accuracy.
    """

    frames: tuple[NodeFrame, ...]
    bag_frames: int
    per_state: dict[str, StateAccuracy]
    bag_time_of_stamp: dict[int, int]
    views: dict[str, ViewScore] = field(default_factory=dict)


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
    for recognizers in config.recognizer_paths:
        if not recognizers.exists() or (recognizers.is_dir()
                                        and not any(recognizers.glob("*.yaml"))):
            raise ClipStateError(f"no recognizer files in {recognizers}; fit them with "
                                 "'make fixture-model' (it writes recognizers/fixture/)")
    if not (Path(config.bag) / "metadata.yaml").is_file():
        if SOURCE is None:
            raise ClipStateError(
                f"the demo bag {config.bag} is missing: installed, the demo reads "
                f"share/{PACKAGE}/{DEMO_PATROL.as_posix()} (colcon build installs it); "
                "reinstall the package, or write a bag with 'python -m "
                "clip_state_recognition.fixture.patrol --out DIR' and pass --bag DIR/patrol_bag "
                "--labels DIR/labels.yaml")
        raise ClipStateError(f"the demo bag {config.bag} is missing; write it with "
                             "'python -m clip_state_recognition.fixture.patrol --out "
                             f"{Path(config.bag).parent}'")
    if not Path(config.labels).is_file():
        raise ClipStateError(f"the labels file {config.labels} is missing; write it with "
                             "'python -m clip_state_recognition.fixture.patrol --out "
                             f"{Path(config.labels).parent} --force'")
    if not config.rate > 0:
        raise ClipStateError(f"--rate must be positive, got {config.rate}")
