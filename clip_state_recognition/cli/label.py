"""``clip-state label BAG``: serve the labelling page (:mod:`clip_state_recognition.labeler`)
until Ctrl-C; with ``--recognizers`` each frame is first decided as ``evaluate --bag`` does."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.model_options import (add_batch_size_argument, add_model_arguments,
                                                      embedder_from_args, model_spec_from_args)
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.labeler.label_json import LabelsFile
from clip_state_recognition.labeler.server import LabelerApp, LabelerServer, is_loopback
from clip_state_recognition.labeler.sources import (BagFrames, RecognizerTrack, index_bag_frames,
                                                    recognizer_tracks)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
EXIT_REJECTED = 2
DESCRIPTION = ("Serve a local web page to label when each state holds in a bag (saved as the "
               "labels.yaml that 'evaluate --bag' and 'embed --bag' read) and, with "
               "--recognizers, to see where each recognizer disagrees with the labels.")


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``label`` subcommand."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "label", help="label a bag's states in a local web page", description=DESCRIPTION)
    parser.add_argument("bag", type=Path, help="rosbag2 folder (or .mcap / .db3 file)")
    parser.add_argument("--labels", type=Path, default=None, metavar="LABELS.yaml",
                        help="labels file to load and save (default: labels.yaml beside the "
                        "bag; created on the first save)")
    parser.add_argument("--recognizers", nargs="+", type=Path, default=[], metavar="DIR",
                        help="recognizer files or folders to draw in the lanes")
    parser.add_argument("--topic", default=None, metavar="TOPIC",
                        help="image topic (needed when the bag has several)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"port to listen on (default {DEFAULT_PORT}; 0 picks a free one)")
    parser.add_argument("--host", default=None, metavar="HOST",
                        help=f"address to listen on (default {DEFAULT_HOST}; anything else "
                        "lets other machines read the bag and overwrite the labels)")
    add_model_arguments(parser)
    add_batch_size_argument(parser)
    return parser


def decide_tracks(args: argparse.Namespace, frames: BagFrames
                  ) -> tuple[list[RecognizerTrack], int]:
    """The ``--recognizers`` decided on ``frames``, and how many files failed to load."""
    from clip_state_recognition.core.recognizer_file import load_recognizers

    expected = model_spec_from_args(args).model_ref()
    recognizers, errors = load_recognizers(args.recognizers, expected_model=expected)
    for error in errors:
        print(f"clip-state label: error: {error}", file=sys.stderr)
    if not recognizers:
        return [], len(errors) or 1
    print(f"deciding {len(recognizers)} recognizers on {frames.count} frames "
          f"({expected.describe()}) ...", flush=True)
    embedder = embedder_from_args(args, parity_recognizers=recognizers, check_source=args.bag)
    return recognizer_tracks(frames, recognizers, embedder, batch_size=args.batch_size), 0


def run(args: argparse.Namespace) -> int:
    """Serve the labelling page until Ctrl-C; returns the exit code."""
    host = DEFAULT_HOST if args.host is None else args.host
    frames = index_bag_frames(args.bag, topic=args.topic)
    labels = LabelsFile(args.labels or args.bag.resolve().parent / "labels.yaml")
    truth = labels.read()
    tracks: list[RecognizerTrack] = []
    model = ""
    if args.recognizers:
        tracks, failures = decide_tracks(args, frames)
        if not tracks:
            print("clip-state label: no recognizer loaded; fix the files above or leave out "
                  "--recognizers", file=sys.stderr)
            return EXIT_REJECTED
        model = model_spec_from_args(args).model_ref().describe()
    app = LabelerApp(frames, labels, tracks, model=model)
    try:
        server = LabelerServer(app, host=host, port=args.port)
    except OSError as err:
        raise ClipStateError(f"cannot listen on {host}:{args.port} ({err.strerror}); choose "
                             "another --port (0 picks a free one)") from err
    if not is_loopback(host):
        print(f"warning: listening on {host}: anyone who reaches it can read the bag and "
              "overwrite the labels", file=sys.stderr)
    state = "new file" if truth is None else f"{len(truth.states)} states"
    print(f"{args.bag}: {frames.count} frames on {frames.topic}; labels {labels.path} ({state})")
    print(f"open {server.url}  (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0
