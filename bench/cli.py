"""The ``impedance`` console script: one sub-command per module.

Each module listed in :data:`COMMANDS` exposes ``add_parser(subparsers)``, which registers its
sub-parser with ``set_defaults(func=...)``; ``func(args)`` returns the exit code.

Exit codes: 0 the command ran and its checks passed; 1 it ran and a check failed (e.g. unstable);
2 the command line is wrong (a flag's value, checked at parse time by the types of
:mod:`bench.args`, or a library :class:`~controller.errors.ImpedanceError` raised on the user's
input, such as an unknown robot or frame), printed as one line ``impedance <cmd>: error: ...``;
130 interrupted (Ctrl-C). Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from controller.errors import ImpedanceError

#: Modules that contribute sub-commands, in the order of the help text.
COMMANDS = (
    "bench.paper",  # demo
    "bench.run_cmd",  # run
    "bench.bench_cmd",  # bench
    "bench.validate",  # validate
    "bench.contact",  # contact
    "bench.faults",  # faults
)

#: Exit code of a wrong command line, and of Ctrl-C (128 + SIGINT).
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, ``impedance <cmd>: error: ...`` (exit 2),
    without the usage block (``--help`` shows it); sub-parsers inherit the class."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {_one_line(message)}\n")


def _one_line(text: object) -> str:
    return " ".join(str(text).splitlines())


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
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
        return EXIT_USAGE
    prog = f"{parser.prog} {args.command}"
    try:
        return int(args.func(args) or 0)
    except ImpedanceError as exc:  # the user's input, refused by the library: not a bug
        sys.stdout.flush()
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:  # a command that reports what finished returns 130 itself
        sys.stdout.flush()
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
