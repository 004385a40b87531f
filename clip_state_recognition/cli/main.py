"""``clip-state``: the offline tool, one module per subcommand (``register``, ``run``). Package
errors are one line on standard error and exit code 2; a closed pipe exits quietly with 141."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from clip_state_recognition.errors import ClipStateError

SUBCOMMANDS: tuple[str, ...] = ("embed", "dataset", "optimize", "evaluate", "prompts", "render",
                                "replay", "label", "export", "serve", "triton-repo")
EXIT_USAGE = 2
EXIT_BROKEN_PIPE = 128 + 13  # 128 + SIGPIPE


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``clip-state`` parser; with ``only``, just that subcommand's module is imported
    (``serve`` runs in ``.venv-triton``, which cannot import what ``optimize`` needs)."""
    parser = argparse.ArgumentParser(
        prog="clip-state", description="CLIP-based robot state recognition: embed, optimise and "
        "evaluate recognizers offline.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in (only,) if only in SUBCOMMANDS else SUBCOMMANDS:
        module = importlib.import_module(f"clip_state_recognition.cli.{name.replace('-', '_')}")
        sub = module.register(subparsers)
        sub.set_defaults(handler=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``clip-state``; returns the process exit code."""
    arguments = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in arguments:
        arguments = arguments[:arguments.index("--ros-args")]
    args = build_parser(arguments[0] if arguments else None).parse_args(arguments)
    try:
        return int(args.handler(args))
    except ClipStateError as error:
        print(f"clip-state {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)  # the closed pipe's final flush is quiet
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
