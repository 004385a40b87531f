"""Run the installed ``state_recognizer`` and record the package files its frames pass through.

``python frame_path_probe.py OUT.json --ros-args ...`` starts the node as its executable does
(``node_main.main``), with a profile hook on every thread it starts. On exit it writes, per
thread name, the package's source files (relative to the package) whose functions that thread
called. The inference thread (``"inference"``) does nothing but take frames, score them and
publish their states, so its files are the files a frame passes through from the subscription
to the published ``Bool`` (``test_frame_path.py``).
"""

from __future__ import annotations

import json
import sys
import threading
from collections import defaultdict
from pathlib import Path
from types import FrameType

PACKAGE = "clip_state_recognition"


def main() -> int:
    out = Path(sys.argv.pop(1))
    seen: dict[str, set[str]] = defaultdict(set)

    def profile(frame: FrameType, event: str, arg: object) -> None:
        if event != "call":
            return
        parts = Path(frame.f_code.co_filename).parts
        if PACKAGE in parts:
            relative = parts[len(parts) - parts[::-1].index(PACKAGE):]
            seen[threading.current_thread().name].add("/".join(relative))

    threading.setprofile(profile)
    from clip_state_recognition.ros.node_main import main as node_main

    try:
        return node_main()
    finally:
        threading.setprofile(None)  # type: ignore[arg-type]
        out.write_text(json.dumps({name: sorted(files) for name, files in seen.items()}))


if __name__ == "__main__":
    sys.exit(main())
