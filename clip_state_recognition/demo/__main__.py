"""``python -m clip_state_recognition.demo``."""

from clip_state_recognition.demo.cli import main

raise SystemExit(main())
