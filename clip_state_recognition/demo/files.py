"""Where the demo finds its bag, labels, recognizers and node: source checkout, else share."""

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


def _ament_path(lookup: str) -> Path | None:
    try:
        from ament_index_python import packages

        return Path(getattr(packages, lookup)(PACKAGE))
    except (ImportError, LookupError, OSError, ValueError):
        return None


def installed_share() -> Path | None:
    """The installed ``share/clip_state_recognition`` folder, if the package is installed."""
    share = Path(sys.prefix) / "share" / PACKAGE
    return _ament_path("get_package_share_directory") or (share if share.is_dir() else None)


def demo_file(relative: str, *, source: Path | None, share: Path | None) -> Path:
    """``relative`` in the source tree, else in the share folder, else where it would be."""
    for root in (source, share):
        if root is not None and (root / relative).exists():
            return root / relative
    return (source or share or REPO_ROOT) / relative


def installed_node_prefix() -> Path:
    """The install prefix holding the ``state_recognizer`` executable (no source checkout)."""
    for prefix in (_ament_path("get_package_prefix"), Path(sys.prefix)):
        if prefix is not None and (prefix / "lib" / PACKAGE / NODE_NAME).is_file():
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
