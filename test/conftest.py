"""Shared test set-up: keep torch to one thread (two cores, node and publisher at once)."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config):
    """Register ``slow``: tests run by ``make test-slow`` (and ``.ci/run``), not ``make test``."""
    config.addinivalue_line("markers", "slow: long-running test (make test-slow)")
