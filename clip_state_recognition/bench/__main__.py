"""Run every benchmark section and write ``doc/PERFORMANCE.md``."""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import platform
import sys
from pathlib import Path

from clip_state_recognition.bench import SECTIONS

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "doc" / "PERFORMANCE.md"


def machine_line() -> str:
    """One line describing the machine the figures were measured on."""
    import torch

    from clip_state_recognition.core.encoders.cpu_features import cpu_features

    cpu = cpu_features().describe()
    return (f"{platform.node()}: {os.cpu_count()} cores ({cpu}), Python "
            f"{platform.python_version()}, torch {torch.__version__} with "
            f"{torch.get_num_threads()} thread(s), "
            f"CUDA {'available' if torch.cuda.is_available() else 'not available'}")


def main(argv: list[str] | None = None) -> int:
    """Run the sections (or those named) and write the report."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("sections", nargs="*", help=f"subset of {SECTIONS}")
    parser.add_argument("--quick", action="store_true", help="smaller sizes, for a smoke run")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    chosen = args.sections or list(SECTIONS)
    parts = ["# Performance", "",
             f"Measured {datetime.date.today().isoformat()} by `make bench` on "
             f"{machine_line()}.", "",
             "Ratios compare runs measured side by side in the same process.", ""]
    for name in chosen:
        module = importlib.import_module(f"clip_state_recognition.bench.{name}")
        print(f"bench: {name} ...", file=sys.stderr, flush=True)
        parts += [module.run(quick=args.quick).rstrip(), ""]
    args.out.write_text("\n".join(parts))
    print(f"bench: wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
