"""The node's own modules import no torch: a node on an exported backend or a bundle runs
without it.

``test_node_without_torch.py`` and ``test_node_encoders.py`` (slow) check running nodes'
memory maps; this is the fast guard of the same promise, for the modules every node imports
at start-up.
"""

from __future__ import annotations

import subprocess
import sys

MODULES = ("clip_state_recognition.ros.node_main", "clip_state_recognition.ros.recognition",
           "clip_state_recognition.usecases.encoder_setup",
           "clip_state_recognition.usecases.prepared_encoder",
           "clip_state_recognition.core.encoders.exported")


def test_the_node_modules_import_no_torch():
    probe = ("import sys\n" + "".join(f"import {name}\n" for name in MODULES)
             + "print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch')[:5])")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "[]", (
        f"importing the node's modules imported torch: {done.stdout.strip()}")
