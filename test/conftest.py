"""Shared test set-up.

* Keep torch to one thread (two cores, node and publisher at once).
* Keep the weights fingerprint cache (``core.weights_fingerprint``) out of the user's home: one
  throw-away file per test session, inherited by the CLI and node processes the tests start.
* ``@pytest.mark.not_on_robot_stack("why")``: a test that cannot run on the robot's stack
  (``make test-robot-stack`` sets ``CLIP_STATE_ROBOT_STACK=1``; e.g. a lint tool that is only
  in requirements.txt) is skipped there, with its reason in the report.
* ``@pytest.mark.triton``: starts a real Triton server (``make test-triton``; ``make test``
  leaves these out).
* ``@pytest.mark.slow``: long-running (ViT-B-32 encoder export; ``make test-slow``).
* Hypothesis (the file readers' property-based tests): the ``make-test`` profile bounds the
  examples per test and each example's time, and keeps no example database in the tree;
  ``HYPOTHESIS_PROFILE=thorough`` runs ten times as many.
"""

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault(
    "CLIP_STATE_FINGERPRINT_CACHE",
    str(Path(tempfile.mkdtemp(prefix="clip_state_fingerprints_")) / "fingerprints.json"))

ROBOT_STACK = os.environ.get("CLIP_STATE_ROBOT_STACK", "") == "1"

FUZZ_EXAMPLES = 200
settings.register_profile(
    "make-test", max_examples=FUZZ_EXAMPLES, deadline=5000, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile(
    "thorough", parent=settings.get_profile("make-test"), max_examples=10 * FUZZ_EXAMPLES)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "make-test"))


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "not_on_robot_stack(reason): skip under make test-robot-stack, saying why")
    config.addinivalue_line("markers", "triton: starts a real Triton server (make test-triton)")
    config.addinivalue_line("markers", "slow: long-running test (make test-slow)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not ROBOT_STACK:
        return
    for item in items:
        marker = item.get_closest_marker("not_on_robot_stack")
        if marker is not None:
            reason = marker.args[0] if marker.args else marker.kwargs.get("reason", "")
            item.add_marker(pytest.mark.skip(
                reason=f"not on the robot's stack: {reason or 'no reason given'}"))
