"""The ``impedance`` console script: one sub-command per module.

Each module listed in :data:`COMMANDS` exposes ``add_parser(subparsers)``, which registers its
sub-parser with ``set_defaults(func=...)``; ``func(args)`` returns the exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Modules that contribute sub-commands, in the order of the help text.
COMMANDS = (
    "bench.paper",  # demo
    "bench.run_cmd",  # run
    "bench.bench_cmd",  # bench
    "bench.validate",  # validate
    "bench.contact",  # contact
    "bench.faults",  # faults
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="impedance",
        description="Torque-based impedance control with a PID endpoint-motion compensator.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # that sub-command is not part of this installation
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
