"""Errors raised by ``rt/``: a branch of the library's one exception tree.

Inside the hot path nothing is raised on purpose: a cycle records a status or a fault
(:class:`rt.watchdog.FaultRecord`). Exceptions are for configuration mistakes found before the loop
starts and for a loop that is asked to abort, in which case the exception carries the records
(libfranka's ``ControlException.log`` is the model).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from controller.errors import ImpedanceError, InvalidValueError

if TYPE_CHECKING:  # pragma: no cover
    from rt.watchdog import FaultRecord


class RtError(ImpedanceError):
    """Base class of the errors raised by the real-time layer."""


class RtConfigError(RtError, InvalidValueError):
    """A loop, driver, channel or watchdog parameter is invalid (``name``, ``value`` and
    ``valid`` as in :class:`controller.errors.InvalidValueError`)."""


class DriverError(RtError, RuntimeError):
    """A driver could not start, lost its peer, or was used in the wrong state."""


class ChannelError(RtError, RuntimeError):
    """A shared-memory channel is missing, of the wrong size or layout."""


class LoopAbortedError(RtError, RuntimeError):
    """A control loop stopped on a fault and was asked to raise.

    Attributes:
        faults: The fault records, first fault first.
        timing: The timing summary of the cycles that ran (``TimingRecorder.summary()``).
    """

    def __init__(self, message: str, faults: list[FaultRecord], timing: dict[str, Any]) -> None:
        self.faults = list(faults)
        self.timing = timing
        super().__init__(message)
