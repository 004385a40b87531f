"""Shared test set-up: keep torch to one thread (two cores, node and publisher at once)."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
