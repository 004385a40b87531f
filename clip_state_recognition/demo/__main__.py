"""``python -m clip_state_recognition.demo``."""

import sys

from clip_state_recognition.demo.cli import main

sys.exit(main())
