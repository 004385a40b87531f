"""Shared test set-up.

Keep torch to one thread (two cores, node and publisher at once), and keep the weights
fingerprint cache (``core.model_identity``) out of the user's home: one throw-away file per
test session, inherited by the CLI and node processes the tests start.
"""

import os
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault(
    "CLIP_STATE_FINGERPRINT_CACHE",
    str(Path(tempfile.mkdtemp(prefix="clip_state_fingerprints_")) / "fingerprints.json"))
