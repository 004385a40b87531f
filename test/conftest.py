"""Shared test set-up: keep torch to one thread (two cores, node and publisher at once)."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config):
    """Register the ``triton`` marker (tests over a real Triton server: make test-triton)."""
    config.addinivalue_line("markers", "triton: starts a real Triton server (make test-triton)")
