"""``clip-state render``: write rendered fixture scenes as ``DIR/<family>_<state>_<seed>.png``
(image ``i`` has seed ``SEED + i``; a seed gives the same room in both states)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import cv2

from clip_state_recognition.errors import DatasetError
from clip_state_recognition.fixture.families import FAMILIES, render_frame, render_scene

STATE_WORDS = {"true": True, "false": False}


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``render`` subcommand."""
    parser = subparsers.add_parser(
        "render", help="render fixture scenes (PNG) of one family and state",
        description="Render procedural scenes of one family in one state, deterministic per "
        "seed, as PNG files (RGB).")
    parser.add_argument("--family", required=True, choices=FAMILIES, help="scene family")
    parser.add_argument("--state", required=True, choices=sorted(STATE_WORDS),
                        help="true (open / on / running / clean) or false")
    parser.add_argument("--n", type=int, default=10, help="number of images (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first image")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder to write into (created if missing)")
    parser.add_argument("--shift", action="store_true",
                        help="render the shifted evaluation domain")
    parser.add_argument("--difficulty", type=float, default=0.0,
                        help="0 (easy) to 1 (small, occluded, cluttered); default 0")
    parser.add_argument("--size", type=int, default=128, help="square image side (default 128)")
    parser.add_argument("--frame", action="store_true",
                        help="write 640x480 camera frames with the scene in the centre")
    return parser


def run(args: argparse.Namespace) -> int:
    """Render and write the images; returns 0."""
    if args.n < 1:
        raise DatasetError(f"--n must be at least 1, got {args.n}")
    if not 0.0 <= args.difficulty <= 1.0:
        raise DatasetError(f"--difficulty must lie in [0, 1], got {args.difficulty}")
    if args.size < 16:
        raise DatasetError(f"--size must be at least 16 pixels, got {args.size}")
    state = STATE_WORDS[args.state]
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DatasetError(f"{args.out}: cannot create the output folder ({error})") from error
    for index in range(args.n):
        seed = args.seed + index
        if args.frame:
            image = render_frame(args.family, state, seed=seed, shift=args.shift,
                                 difficulty=args.difficulty)
        else:
            image = render_scene(args.family, state, seed=seed, shift=args.shift,
                                 difficulty=args.difficulty, size=args.size)
        path = args.out / f"{args.family}_{args.state}_{seed}.png"
        if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
            raise DatasetError(f"{path}: cannot write the image")
    print(f"wrote {args.n} images to {args.out}")
    return 0
