"""Where the demo finds its bag, labels, recognizers and node: the source checkout first,
then the installed ``share/clip_state_recognition`` folder."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from clip_state_recognition.fixture.demo_patrol import BAG_NAME, DEMO_PATROL, LABELS_NAME
from clip_state_recognition.errors import ClipStateError

PACKAGE = "clip_state_recognition"
REPO_ROOT = Path(__file__).resolve().parents[2]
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
    """Where the demo finds ``relative``: the source tree, else the installed share folder
    (when neither holds it, where it would be, so that :func:`check_inputs` names it)."""
    for root in (source, share):
        if root is not None and (root / relative).exists():
            return root / relative
    return (source or share or REPO_ROOT) / relative


def installed_node_prefix() -> Path:
    """The install prefix holding the ``state_recognizer`` executable (no source checkout)."""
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
DEMO_DATA = demo_file(DEMO_PATROL.as_posix(), source=SOURCE, share=SHARE)
DEFAULT_BAG = DEMO_DATA / BAG_NAME
DEFAULT_LABELS = DEMO_DATA / LABELS_NAME
DEFAULT_RECOGNIZERS = demo_file("recognizers/fixture", source=SOURCE, share=SHARE)
DEFAULT_WORKSPACE = (SOURCE / "build" / "demo_ws" if SOURCE is not None
                     else Path(tempfile.gettempdir()) / f"{PACKAGE}_demo")
PROMPT_SPECS = demo_file("recognizers/prompt_specs", source=SOURCE, share=SHARE)
