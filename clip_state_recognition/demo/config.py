"""The demo's constants, what a run is given and returns, and the checks of its inputs."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from clip_state_recognition.fixture.demo_patrol import DEMO_PATROL
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros.node_frame import NodeFrame
from clip_state_recognition.usecases.bag_evaluation import StateAccuracy
from clip_state_recognition.usecases.view_scoring import ViewScore
from clip_state_recognition.demo.files import (
    DEFAULT_BAG, DEFAULT_LABELS, DEFAULT_RECOGNIZERS, DEFAULT_WORKSPACE, NODE_NAME, PACKAGE,
    SOURCE)

IMAGE_TOPIC = "/camera/image_raw/compressed"
STATES_TOPIC = f"/{NODE_NAME}/states"
FIT_LAP = 0  # laps from 0: the demo fits on lap 1 and replays lap 2
CHECK_LAP = 1
CONSECUTIVE_FRAMES = 3  # the stability filter of the filtered runs
GOAL = 0.9  # every state's accuracy on the check lap, fitted recognizers, filter off
GATE_FRAMES_TO_RIGHT = 2  # the gate's goal: right within this many frames of coming into view
DEMO_RATE = 4.0
NODE_START_TIMEOUT_S = 180.0
SETTLE_S = 3.0
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs: ``workspace`` holds colcon's folders (``build``: run colcon first),
    ``domain_id`` ``None`` is the environment's, ``node_parameters`` are ``name:=value``, and
    ``start_s``/``stop_s`` (``None``: the end) are seconds after the bag's first message."""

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
        return tuple(map(Path, paths)) if isinstance(paths, tuple) else (Path(paths),)


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` saw: the node's frames in arrival order, the replayed window's
    frame count, per state its accuracy and view scores, header stamp to bag time."""

    frames: tuple[NodeFrame, ...]
    bag_frames: int
    per_state: dict[str, StateAccuracy]
    bag_time_of_stamp: dict[int, int]
    views: dict[str, ViewScore] = field(default_factory=dict)


def check_inputs(config: DemoConfig) -> None:
    """Fail early, naming the missing piece and the command that makes it."""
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
