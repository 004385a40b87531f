"""Helpers of the labeler tests: the demo bag's paths, a server on it, the system Chromium."""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.fixture.demo_patrol import DEMO_BAG, DEMO_LABELS
from clip_state_recognition.bags.bag_files import IMAGE_MSGTYPE, read_bag_info, typestore
from clip_state_recognition.bags.image_encode import encode_image_fields
from clip_state_recognition.bags.labels import load_labels
from clip_state_recognition.labeler.label_json import LabelsFile
from clip_state_recognition.labeler.server import LabelerApp, LabelerServer
from clip_state_recognition.labeler.sources import RecognizerTrack, index_bag_frames

REPO = Path(__file__).resolve().parents[2]
FIXTURE_RECOGNIZERS = REPO / "recognizers" / "fixture"
DEMO_TRUTH = load_labels(DEMO_LABELS)
DOOR = DEMO_TRUTH.names[0]
"""The room door's state, the first stop of every lap and the first lane of the page."""
(DEMO_TOPIC,) = read_bag_info(DEMO_BAG).image_topics
FRAMES = DEMO_TOPIC.count
"""The demo bag's frames, as the bag's metadata counts them."""
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = ("no Chromium for the browser tests: install it with 'apt-get install chromium' "
                "(or set CHROMIUM=/path/to/chromium)")


def encode_image(rgb: np.ndarray, *, timestamp_ns: int, frame_id: str) -> Any:
    """A rosbags ``sensor_msgs/msg/Image`` (``rgb8``) of an HxWx3 uint8 RGB array."""
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](sec=timestamp_ns // 1_000_000_000,
                                                 nanosec=timestamp_ns % 1_000_000_000)
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    fields = encode_image_fields(rgb)
    return types[IMAGE_MSGTYPE](header=header,
                                **{**fields, "data": np.frombuffer(fields["data"], np.uint8)})


def find_chromium() -> str | None:
    """The system Chromium: ``$CHROMIUM`` if set, else the first of the usual names on PATH."""
    given = os.environ.get("CHROMIUM")
    if given:
        return given if Path(given).is_file() else None
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


class RunningLabeler:
    """A labeler server on an ephemeral loopback port, with its app and labels path."""

    def __init__(self, labels: Path, tracks: list[RecognizerTrack] | None = None):
        self.labels = labels
        self.app = LabelerApp(index_bag_frames(DEMO_BAG), LabelsFile(labels), tracks or [],
                              model="fixture-clip" if tracks else "")
        self.server = LabelerServer(self.app, host="127.0.0.1", port=0)  # a free port
        self._thread = threading.Thread(target=self.server.serve_forever, name="labeler",
                                        daemon=True)
        self._thread.start()
        self.url = self.server.url

    def close(self) -> None:
        """Stop serving and free the port."""
        self.server.shutdown()
        self.server.server_close()
        self._thread.join(timeout=5)
