"""Validated ``argparse`` types for the ``impedance`` sub-commands: a bad value fails at parse time.

Every type here is a factory: ``type=positive_float(maximum=1e4, unit="Hz")`` gives argparse a
callable that turns the flag's text into the value or raises :class:`argparse.ArgumentTypeError`,
which argparse reports as one line, ``impedance <cmd>: error: argument --flag: <why>``, with exit
code 2, before the sub-command runs. Exit code 1 stays "the experiment ran and failed its check".

- :func:`bounded_float`, :func:`positive_float`, :func:`nonnegative_float`: finite numbers (``nan``
  and ``inf`` are refused) within optional bounds, open or closed.
- :func:`int_range`: integers within optional bounds.
- :func:`float_list`: comma-separated finite numbers (``--home 0,1.2,-0.4``).
- :func:`joint_lock`: ``NAME`` or ``NAME=VALUE`` (``--lock gripper --lock torso=0.1``).
- :func:`output_file`, :func:`output_dir`: where ``--json`` / ``--npz`` / ``--plot`` write; the
  directory must exist or be creatable, and be writable, checked by creating (and removing) a
  probe file in the nearest existing directory, so that a run does not end, minutes later, in an
  ``OSError``. Nothing is created that the command would not create anyway.
- :func:`input_file`: a file that exists and can be read (``--urdf``, ``--compare``).
- :func:`scheduler_address`: a Dask scheduler address, ``tcp://HOST:PORT``.

Choices need no type here: argparse's ``choices=`` already refuses anything else with the list.

Errors found after parsing that are still the user's (two flags that do not go together, a
library :class:`~controller.errors.ImpedanceError` such as an unknown frame) are raised as
:class:`UsageError` or left as they are; ``bench.cli.main`` prints either as one line and exits 2.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from urllib.parse import urlsplit

from controller.errors import ImpedanceError

__all__ = [
    "FIGURE_SUFFIXES",
    "UsageError",
    "bounded_float",
    "float_list",
    "input_file",
    "int_range",
    "joint_lock",
    "nonnegative_float",
    "output_dir",
    "output_file",
    "positive_float",
    "scheduler_address",
]


class UsageError(ImpedanceError, ValueError):
    """A command line that parses but cannot run (e.g. ``--urdf`` without ``--frame``)."""


def _fmt(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _range_text(minimum: float | None, maximum: float | None, min_open: bool, max_open: bool,
                unit: str) -> str:
    parts = []
    if minimum is not None:
        parts.append(f"{'>' if min_open else '>='} {_fmt(minimum)}")
    if maximum is not None:
        parts.append(f"{'<' if max_open else '<='} {_fmt(maximum)}")
    text = " and ".join(parts)
    return f"{text} [{unit}]" if text and unit else text


def bounded_float(minimum: float | None = None, maximum: float | None = None, *,
                  min_open: bool = False, max_open: bool = False,
                  unit: str = "") -> Callable[[str], float]:
    """A finite float in ``[minimum, maximum]`` (``min_open`` / ``max_open``: strict bounds).

    Args:
        minimum: Lower bound, or None for none.
        maximum: Upper bound, or None for none.
        min_open: The lower bound itself is refused (``> minimum``).
        max_open: The upper bound itself is refused (``< maximum``).
        unit: Shown in the message, e.g. ``"Hz"``.

    Returns:
        The argparse ``type``: text to float, :class:`argparse.ArgumentTypeError` otherwise.
    """
    valid = "a finite number" + (f" {rng}" if (rng := _range_text(minimum, maximum, min_open,
                                                                   max_open, unit)) else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; give {valid}") from None
        ok = math.isfinite(value)
        if ok and minimum is not None:
            ok = value > minimum if min_open else value >= minimum
        if ok and maximum is not None:
            ok = value < maximum if max_open else value <= maximum
        if not ok:
            raise argparse.ArgumentTypeError(f"{text!r} is out of range: give {valid}")
        return value

    parse.__name__ = "float"
    return parse


def positive_float(maximum: float | None = None, *, unit: str = "") -> Callable[[str], float]:
    """A finite float ``> 0`` (and ``<= maximum``)."""
    return bounded_float(0.0, maximum, min_open=True, unit=unit)


def nonnegative_float(maximum: float | None = None, *, unit: str = "") -> Callable[[str], float]:
    """A finite float ``>= 0`` (and ``<= maximum``)."""
    return bounded_float(0.0, maximum, unit=unit)


def int_range(minimum: int | None = None, maximum: int | None = None, *,
              unit: str = "") -> Callable[[str], int]:
    """An integer in ``[minimum, maximum]`` (decimal text; ``1e3`` and ``2.5`` are refused)."""
    valid = "an integer" + (f" {rng}" if (rng := _range_text(minimum, maximum, False, False, unit))
                            else "")

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer; give {valid}") from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"{text!r} is out of range: give {valid}")
        return value

    parse.__name__ = "int"
    return parse


def _finite(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def float_list(*, unit: str = "") -> Callable[[str], tuple[float, ...]]:
    """Comma-separated finite numbers, at least one (``0,1.2,-0.4``)."""
    what = f"comma-separated finite numbers{f' [{unit}]' if unit else ''}, e.g. 0,1.2,-0.4"

    def parse(text: str) -> tuple[float, ...]:
        parts = [p.strip() for p in text.split(",")]
        values = [_finite(p) for p in parts]
        if not parts or any(v is None for v in values):
            bad = [p for p, v in zip(parts, values, strict=True) if v is None]
            raise argparse.ArgumentTypeError(f"{text!r}: {bad} not finite numbers; give {what}")
        return tuple(float(v) for v in values if v is not None)

    parse.__name__ = "float list"
    return parse


def joint_lock() -> Callable[[str], tuple[str, float | None]]:
    """``NAME`` (locked at its neutral value) or ``NAME=VALUE`` [rad or m]."""

    def parse(text: str) -> tuple[str, float | None]:
        name, sep, value = text.partition("=")
        name = name.strip()
        if not name:
            raise argparse.ArgumentTypeError(f"{text!r}: give NAME or NAME=VALUE (a joint name)")
        if not sep:
            return name, None
        v = _finite(value)
        if v is None:
            raise argparse.ArgumentTypeError(
                f"{text!r}: the value of {name!r} must be a finite number [rad or m]")
        return name, v

    parse.__name__ = "joint lock"
    return parse


def _unwritable(directory: Path) -> str | None:
    """Why files cannot be written into ``directory`` (created if missing), or None if they can.

    The nearest existing ancestor must be a directory in which a file can be created: a probe
    file is created there and removed (``os.access`` says yes to root even on ``/proc``).
    """
    existing = directory
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        return f"{str(existing)!r} is not a directory"
    try:
        fd, probe = tempfile.mkstemp(prefix=".impedance-write-check-", dir=existing)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if existing == directory:
            return f"cannot write into {str(directory)!r}: {reason}"
        return f"cannot create {str(directory)!r}: {reason}"
    os.close(fd)
    os.unlink(probe)
    return None


#: File name suffixes matplotlib's ``savefig`` writes (the format follows the suffix).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".pgf", ".jpg", ".jpeg",
                   ".tif", ".tiff", ".webp")


def output_file(suffixes: Iterable[str] | None = None) -> Callable[[str], Path]:
    """A file to write: not a directory, writable if it exists, its directory creatable.

    Args:
        suffixes: Accepted file name suffixes (lower case, with the dot), or None for any.

    Returns:
        The argparse ``type``: text to :class:`~pathlib.Path`.
    """
    allowed = None if suffixes is None else tuple(suffixes)

    def parse(text: str) -> Path:
        if not text:
            raise argparse.ArgumentTypeError("empty path")
        path = Path(text).expanduser()
        if allowed is not None and path.suffix.lower() not in allowed:
            raise argparse.ArgumentTypeError(
                f"{text!r}: the file name must end in one of {', '.join(allowed)}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
        if path.exists() and not os.access(path, os.W_OK):
            raise argparse.ArgumentTypeError(f"{text!r} exists and is not writable")
        if (why := _unwritable(path.parent)) is not None:
            raise argparse.ArgumentTypeError(f"cannot write {text!r}: {why}")
        return path

    parse.__name__ = "output file"
    return parse


def output_dir() -> Callable[[str], Path]:
    """A directory to write files into (``--plot DIR``): a directory or creatable as one."""

    def parse(text: str) -> Path:
        if not text:
            raise argparse.ArgumentTypeError("empty path")
        path = Path(text).expanduser()
        if path.exists() and not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} exists and is not a directory")
        if (why := _unwritable(path)) is not None:
            raise argparse.ArgumentTypeError(f"cannot write files into {text!r}: {why}")
        return path

    parse.__name__ = "output directory"
    return parse


def input_file() -> Callable[[str], Path]:
    """A file that exists and can be read."""

    def parse(text: str) -> Path:
        path = Path(text).expanduser()
        if not path.exists():
            raise argparse.ArgumentTypeError(f"{text!r}: no such file")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file")
        try:
            with path.open("rb"):
                pass
        except OSError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {exc.strerror or exc}") from None
        return path

    parse.__name__ = "input file"
    return parse


#: Protocols of a Dask scheduler address.
SCHEDULER_PROTOCOLS = ("tcp", "tls", "ucx", "ws", "wss", "inproc")


def scheduler_address() -> Callable[[str], str]:
    """A Dask scheduler address: ``tcp://HOST:PORT`` (or ``tls://``, ``ws://``, ...; ``HOST:PORT``
    means ``tcp://``), with a port in 1–65535. Whether it answers is known only on connecting."""

    def parse(text: str) -> str:
        url = urlsplit(text if "://" in text else f"tcp://{text}")
        try:
            port = url.port
        except ValueError:
            port = None
        if url.scheme not in SCHEDULER_PROTOCOLS or not url.hostname or (
                url.scheme != "inproc" and not port) or url.path not in ("", "/"):
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a scheduler address: give tcp://HOST:PORT "
                f"(protocols: {', '.join(SCHEDULER_PROTOCOLS)})")
        return text

    parse.__name__ = "scheduler address"
    return parse
