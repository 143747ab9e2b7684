"""``sinref`` command line: one entry point, one sub-command module per job.

Each module in :data:`COMMAND_MODULES` (``sinref_app.cli.cmd_<name>``) defines
``register(subparsers)`` which adds its sub-parser and sets ``func=handler(args) -> int``.
Every expected failure (:class:`sinref_app.errors.SinrefError`) becomes a one-line message on
stderr and exit code 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from sinref_app.errors import SinrefError

#: sub-command modules, in the order shown by ``sinref --help``
COMMAND_MODULES = (
    "estimate",
    "predict",
    "evaluate",
    "bench",
    "synth",
    "train",
    "verifier",
    "calib",
    "device",
    "demo",
    "annotate",
    "grasp_all",
    "sim_cell",
)

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse exits with 2 on usage errors already; keep its message to one line plus usage."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sinref", description="SinRef Studio: single-reference 6-DoF pose estimation and robot cell tools")
    from sinref_app import __version__

    parser.add_argument("--version", action="version", version=f"sinref {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"sinref_app.cli.cmd_{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SinrefError as e:
        print(f"sinref {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"sinref {args.command}: cancelled", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
