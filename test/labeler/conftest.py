"""Shared set-up of the labeler tests: a server on the demo bag, and a real Chromium.

The browser tests drive the system Chromium (Debian's ``chromium``, installed by
``.ci/run``) through Playwright; without one they skip with one line saying how to install
it. The server tests need no browser.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from labeler_support import (
    DEMO_LABELS,
    INSTALL_HINT,
    RunningLabeler,
    find_chromium,
)

from clip_state_recognition.labeler.sources import RecognizerTrack


@pytest.fixture
def start_labeler() -> Iterator:
    """``start_labeler(labels, tracks=None)`` starts a server on the demo bag; all are closed."""
    started: list[RunningLabeler] = []

    def start(labels: Path, tracks: list[RecognizerTrack] | None = None) -> RunningLabeler:
        running = RunningLabeler(labels, tracks)
        started.append(running)
        return running

    yield start
    for running in started:
        running.close()


@pytest.fixture
def demo_labels_copy(tmp_path: Path) -> Path:
    """A writable copy of the demo bag's labels."""
    target = tmp_path / "labels.yaml"
    shutil.copyfile(DEMO_LABELS, target)
    return target


@pytest.fixture(scope="module")
def chromium():
    """A headless system Chromium driven by Playwright (skips without one), per test module."""
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed: pip install -r "
        "requirements.txt")
    executable = find_chromium()
    if executable is None:
        pytest.skip(INSTALL_HINT)
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable,
                                             args=["--no-sandbox", "--disable-gpu"])
        yield browser
        browser.close()


class PageLog:
    """Console errors and uncaught exceptions of a page."""

    def __init__(self, page) -> None:
        self.errors: list[str] = []
        page.on("console", lambda message: self.errors.append(message.text)
                if message.type == "error" else None)
        page.on("pageerror", lambda error: self.errors.append(f"uncaught: {error}"))


@pytest.fixture
def browser_page(chromium):
    """A fresh 1280x800 page and its :class:`PageLog`."""
    context = chromium.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    page.set_default_timeout(10_000)
    log = PageLog(page)
    yield page, log
    context.close()
