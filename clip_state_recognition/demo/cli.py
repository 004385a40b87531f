"""``python -m clip_state_recognition.demo``: options, the loop, the summary, the exit code."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from clip_state_recognition.bags.labels import load_labels
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.demo.files import DEFAULT_BAG, DEFAULT_LABELS, DEFAULT_RECOGNIZERS
from clip_state_recognition.demo.config import DEMO_RATE, DemoConfig, EXIT_INTERRUPTED
from clip_state_recognition.demo.loop import run_loop, summary_lines


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m clip_state_recognition.demo``; returns the exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m clip_state_recognition.demo",
        description="Fit recognizers on lap 1 of the demo patrol bag, replay lap 2 through the "
        "state_recognizer node over DDS with them and with the shipped ones, with the stability "
        "filter off and on, and score the published states against the ground truth.")
    parser.add_argument("--rate", type=float, default=DEMO_RATE,
                        help=f"replay speed (default {DEMO_RATE:g})")
    parser.add_argument("--bag", type=Path, default=DEFAULT_BAG)
    parser.add_argument("--labels", type=Path, default=DEFAULT_LABELS)
    parser.add_argument("--recognizers", type=Path, default=DEFAULT_RECOGNIZERS,
                        help="the shipped recognizers to compare with (default "
                        "recognizers/fixture)")
    parser.add_argument("--fitted", type=Path, default=None, metavar="DIR",
                        help="where the fitted recognizers go (default: a new temporary folder, "
                        "kept)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID for the demo's processes (default: environment)")
    parser.add_argument("--no-build", action="store_true",
                        help="use the existing build/demo_ws install")
    args = parser.parse_args(argv)
    config = DemoConfig(bag=args.bag, labels=args.labels, recognizers=args.recognizers,
                        rate=args.rate, domain_id=args.domain_id, build=not args.no_build)
    started = time.monotonic()
    try:
        runs = run_loop(config, fitted_dir=args.fitted)
        names = load_labels(config.labels).names
    except ClipStateError as error:
        print(f"demo: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    print("\n".join(summary_lines(runs, names)))
    print(f"demo: {time.monotonic() - started:.0f} s")
    return 0
