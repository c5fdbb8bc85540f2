"""The simulated arm in its own process, linked to the controller through shared memory.

This is the PC / motor-driver split of the paper's set-up (and of libfranka's): the *arm server*
runs in a separate process on its own fixed-period clock, like a motor driver's cycle. Every cycle
it takes the newest torque command, steps the simulated arm by one period and publishes the new
sensor sample. The controller side (:class:`ShmDriver`) reads the newest sample and writes the
newest command. Both directions go through a seqlock (:mod:`rt.shm`), so neither side ever waits
for the other and a torn sample or command is never used.

Late commands. The arm server keeps applying the last torque when no new command has arrived by
its cycle (a missed command), and after ``max_missed_commands`` consecutive missed commands it
faults: it reports ``DriverStatus.COMMAND_TIMEOUT`` in every sample and puts the arm in its safe
state (libfranka stops the robot after 20 ms without commands at 1 kHz: the default here is 20
cycles). The safe state is ``"brake"`` (the arm's holding brakes and zero torque; on an arm
without brakes, a stiff spring-damper holding the position at the fault) or ``"zero_torque"``. A
command with the ``RECOVER`` flag clears the fault.

Brakes. Every command carries the controller's brake request (``BRAKE`` flag, a level: the
watchdog's stop sets it, :meth:`ShmDriver.set_brake`); the server engages or releases the arm's
brakes accordingly and reports whether they hold in every sample.

Echo. Every sample carries the sequence number of the command the server applied and the torque
it applied. :meth:`ShmDriver.read` checks both against the commands it wrote (a ring of the last
:data:`ECHO_DEPTH`): a command it never wrote, or a torque that differs bit for bit from the one
it wrote under that number, means something else wrote into the command block (another process
of the same user can map it) and is reported as ``DriverStatus.COMMAND_MISMATCH``, which the
watchdog latches. (This catches injected commands; it cannot authenticate the samples: a process
that can write the block can forge a sample too, which the watchdog's plausibility monitors
check.)

The server does not step the arm until the first command arrives, so that simulated time 0 is the
start of control. From then on simulated time follows wall time: a server cycle that comes late
steps the arm by every period since the previous step (up to 20), as a real arm keeps moving
while its driver is late. It exits when told to (``SHUTDOWN`` flag), or when its parent process dies.

Shared block layout (all little-endian, 8-byte aligned)::

    [0, 64)      int64 header: magic, nq, nv, ready, server pid, server t0 [ns], brakes, -
    [64, 320)    UTF-8 error text written by the server if it fails to start
    [320, ...)   state seqlock region: t, seq, status, last command seq applied,
                 server deadline misses, consecutive missed commands, brakes engaged,
                 q (nq), v (nv), wrench (6), torque applied (nv), endpoint position (3)
    [...]        command seqlock region: command seq, flags, tau (nv)
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rt.clock import NS_PER_S, MonotonicClock
from rt.driver import Driver, DriverStatus, RobotState, arm_has_brakes
from rt.errors import DriverError, RtConfigError
from rt.loop import PeriodicSchedule
from rt.realtime import RealtimeConfig, RealtimeSession
from rt.shm import SeqlockRegion, SharedBlock, region_nbytes

MAGIC = 0x494D_5044  # "IMPD"
ERROR_OFFSET = 64
ERROR_BYTES = 256
STATE_OFFSET = ERROR_OFFSET + ERROR_BYTES  # 320, a cache-line multiple

H_MAGIC, H_NQ, H_NV, H_READY, H_PID, H_T0, H_BRAKES = range(7)
READY_NO, READY_YES, READY_FAILED = 0, 1, -1

# State payload indices (before the arrays).
S_T, S_SEQ, S_STATUS, S_CMD_SEQ, S_MISSES, S_MISSED_CMDS, S_BRAKE = range(7)
S_ARRAYS = 7
# Command payload.
C_SEQ, C_FLAGS = 0, 1
C_ARRAYS = 2
FLAG_SHUTDOWN = 1
FLAG_RECOVER = 2
FLAG_BRAKE = 4
ECHO_DEPTH = 64  # commands remembered for the echo check
MAX_CATCH_UP = 20  # at most this many periods of simulated time in one server cycle


def state_size(nq: int, nv: int) -> int:
    """Number of float64 in a state sample."""
    return S_ARRAYS + nq + nv + 6 + nv + 3


def command_size(nv: int) -> int:
    """Number of float64 in a command."""
    return C_ARRAYS + nv


class _Layout:
    """Views of one shared block, the same on both sides."""

    def __init__(self, buf: memoryview, nq: int, nv: int) -> None:
        self.nq, self.nv = nq, nv
        self.header = np.ndarray((8,), dtype=np.int64, buffer=buf, offset=0)
        self.error = buf[ERROR_OFFSET:ERROR_OFFSET + ERROR_BYTES]
        ns = state_size(nq, nv)
        self.state = SeqlockRegion(buf, STATE_OFFSET, ns)
        self.command = SeqlockRegion(buf, STATE_OFFSET + region_nbytes(ns), command_size(nv))

    def release(self) -> None:
        """Drop every view of the buffer, so that the block can be unmapped."""
        self.error.release()
        del self.header, self.state, self.command

    @staticmethod
    def nbytes(nq: int, nv: int) -> int:
        return STATE_OFFSET + region_nbytes(state_size(nq, nv)) + region_nbytes(command_size(nv))


class _StateView:
    """Named views into a local copy of a state payload."""

    def __init__(self, nq: int, nv: int) -> None:
        self.buf = np.zeros(state_size(nq, nv))
        i = S_ARRAYS
        # q, v and the wrench, contiguous as in RobotState.data: one copy reads all three.
        self.qvw = self.buf[i:i + nq + nv + 6]
        self.q = self.buf[i:i + nq]
        i += nq
        self.v = self.buf[i:i + nv]
        i += nv
        self.wrench = self.buf[i:i + 6]
        i += 6
        self.tau_applied = self.buf[i:i + nv]
        i += nv
        self.endpoint = self.buf[i:i + 3]


@dataclass(frozen=True)
class ArmServerConfig:
    """How the arm server (the motor-driver side) runs.

    Attributes:
        period_s: The server's cycle [s] (the simulated time stepped per cycle).
        max_missed_commands: Consecutive cycles without a new command before the arm faults to
            its safe state (20 at 1 kHz is libfranka's 20 ms).
        safe_state: ``"brake"`` (the arm's brakes and zero torque; an arm without brakes is
            held at the fault position by a stiff spring-damper) or ``"zero_torque"``.
        brake_stiffness: Stiffness of the spring-damper hold of an arm without brakes [N·m/rad].
        brake_damping: Its damping [N·m·s/rad].
        torque_limit: Brake torques are clipped to ± this [N·m] (None: no clipping).
        payload_events: ``(t [s], mass [kg])`` pairs: at simulated time t the payload becomes
            ``mass`` (0 detaches it), through ``arm.attach_payload`` / ``arm.detach_payload``.
        realtime: Real-time settings of the server process.
        busy_wait_s: Busy-wait tail of the server's sleeps [s].
    """

    period_s: float = 1e-3
    max_missed_commands: int = 20
    safe_state: str = "brake"
    brake_stiffness: float = 2000.0  # [N·m/rad]
    brake_damping: float = 50.0  # [N·m·s/rad]
    torque_limit: float | tuple[float, ...] | None = None
    payload_events: tuple[tuple[float, float], ...] = ()
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    busy_wait_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and 1e-5 <= self.period_s <= 1.0):
            raise RtConfigError("period_s", self.period_s, "a period in [1e-5, 1] s")
        if not isinstance(self.max_missed_commands, int) or self.max_missed_commands < 1:
            raise RtConfigError("max_missed_commands", self.max_missed_commands,
                                "an integer >= 1 (cycles)")
        if self.safe_state not in ("brake", "zero_torque"):
            raise RtConfigError("safe_state", self.safe_state, "'brake' or 'zero_torque'")
        for name in ("brake_stiffness", "brake_damping"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0):
                raise RtConfigError(name, val, "a finite value >= 0")
        for ev in self.payload_events:
            if len(ev) != 2 or not (ev[0] >= 0 and ev[1] >= 0):
                raise RtConfigError("payload_events", self.payload_events,
                                    "(t >= 0 [s], mass >= 0 [kg]) pairs")
        object.__setattr__(self, "payload_events",
                           tuple(sorted((float(t), float(m)) for t, m in self.payload_events)))


ArmFactory = Callable[[], Any]
"""A picklable callable returning the simulated arm, already reset (runs in the server)."""


def _write_error(layout: _Layout, text: str) -> None:
    data = text.encode("utf-8", "replace")[:ERROR_BYTES - 1]
    layout.error[:len(data)] = data
    layout.error[len(data):len(data) + 1] = b"\x00"


def arm_server_main(block_name: str, factory: ArmFactory, config: ArmServerConfig) -> None:
    """The arm server process: step the arm every period, publish samples, take commands.

    Args:
        block_name: The shared block created by :class:`ShmDriver`.
        factory: Builds the arm (a ``rt.sim.SimulatedArm`` or anything with ``read``, ``step``
            and optionally ``attach_payload``, ``detach_payload``, ``endpoint_position``).
        config: The server's configuration.
    """
    block = SharedBlock(name=block_name)
    hdr = np.ndarray((8,), dtype=np.int64, buffer=block.buf, offset=0)
    nq, nv = int(hdr[H_NQ]), int(hdr[H_NV])
    lay = _Layout(block.buf, nq, nv)
    parent = os.getppid()
    try:
        arm = factory()
        r = arm.read()
        if np.shape(r.q) != (nq,) or np.shape(r.v) != (nv,):
            raise DriverError(f"arm has nq={np.size(r.q)}, nv={np.size(r.v)}; the driver "
                              f"expects nq={nq}, nv={nv}")
    except Exception as exc:  # noqa: BLE001 - reported to the parent, then exit
        _write_error(lay, f"arm factory failed: {type(exc).__name__}: {exc}")
        hdr[H_READY] = READY_FAILED
        return
    try:
        _serve(arm, lay, config, parent)
    except Exception as exc:
        _write_error(lay, f"arm server failed: {type(exc).__name__}: {exc}")
        hdr[H_READY] = READY_FAILED
        raise
    finally:
        lay.release()
        del lay, hdr
        block.close()


def _serve(arm: Any, lay: _Layout, cfg: ArmServerConfig, parent: int) -> None:
    nq, nv = lay.nq, lay.nv
    out = _StateView(nq, nv)
    cmd = np.zeros(command_size(nv))
    tau_hold = np.zeros(nv)
    tau_apply = np.zeros(nv)
    q_brake = np.zeros(nv)
    tmp = np.zeros(nv)
    limit = None if cfg.torque_limit is None else np.broadcast_to(
        np.asarray(cfg.torque_limit, dtype=float), (nv,)).copy()
    neg_limit = None if limit is None else -limit
    has_endpoint = hasattr(arm, "endpoint_position")
    has_brakes = arm_has_brakes(arm)
    lay.header[H_BRAKES] = int(has_brakes)
    events = list(cfg.payload_events)

    def sample(status: int, last_cmd: float, misses: int, missed: int) -> None:
        r = arm.read()
        out.buf[S_T] = r.t
        out.buf[S_SEQ] = r.seq
        out.buf[S_STATUS] = status
        out.buf[S_CMD_SEQ] = last_cmd
        out.buf[S_MISSES] = misses
        out.buf[S_MISSED_CMDS] = missed
        out.buf[S_BRAKE] = float(has_brakes and arm.brake_engaged)
        out.q[:] = r.q
        out.v[:] = r.v
        out.wrench[:] = r.wrench
        out.tau_applied[:] = tau_apply
        if has_endpoint:
            out.endpoint[:] = arm.endpoint_position()
        lay.state.write(out.buf)

    period_ns = round(cfg.period_s * NS_PER_S)
    clock = MonotonicClock(busy_wait_s=cfg.busy_wait_s)
    sched = PeriodicSchedule(period_ns, "skip")
    status = int(DriverStatus.OK)
    last_cmd = 0.0
    misses = 0
    missed = 0
    started = False
    faulted = False
    last_index = -1
    sample(status, last_cmd, misses, missed)
    with RealtimeSession(cfg.realtime):
        sched.start(clock.now_ns())
        lay.header[H_T0] = sched.t0_ns
        lay.header[H_READY] = READY_YES
        cycle = 0
        while True:
            deadline = sched.deadline_ns
            clock.sleep_until_ns(deadline)
            fresh = False
            if lay.command.read(cmd) >= 0:
                flags = int(cmd[C_FLAGS])
                if flags & FLAG_SHUTDOWN:
                    return
                if cmd[C_SEQ] != last_cmd and cmd[C_SEQ] > 0:
                    last_cmd = float(cmd[C_SEQ])
                    fresh = True
                    if flags & FLAG_RECOVER and faulted:
                        faulted = False
                        status = int(DriverStatus.OK)
                    tau_hold[:] = cmd[C_ARRAYS:]
                    if has_brakes and not faulted:
                        arm.set_brake(bool(flags & FLAG_BRAKE))
            if fresh:
                missed = 0
                started = True
            elif started:
                missed += 1
            if started and status == DriverStatus.OK and missed >= cfg.max_missed_commands:
                faulted = True
                status = int(DriverStatus.COMMAND_TIMEOUT)
                q_brake[:] = out.q
                if has_brakes and cfg.safe_state == "brake":
                    arm.set_brake(True)
            if started and status != DriverStatus.ARM_ERROR:
                if faulted:
                    if cfg.safe_state == "brake" and has_brakes:
                        tau_apply[:] = 0.0
                    elif cfg.safe_state == "brake":
                        np.subtract(out.q, q_brake, out=tau_apply)
                        tau_apply *= -cfg.brake_stiffness
                        np.multiply(out.v, cfg.brake_damping, out=tmp)
                        tau_apply -= tmp
                        if limit is not None:
                            np.clip(tau_apply, neg_limit, limit, out=tau_apply)
                    else:
                        tau_apply[:] = 0.0
                else:
                    tau_apply[:] = tau_hold
                while events and out.buf[S_T] + 1e-12 >= events[0][0]:
                    _, mass = events.pop(0)
                    if mass > 0:
                        arm.attach_payload(mass)
                    elif hasattr(arm, "detach_payload"):
                        arm.detach_payload()
                # Simulated time follows wall time: after a late cycle whose skipped periods the
                # arm would have lived through, step by all of them (at most MAX_CATCH_UP).
                n_periods = min(sched.index - last_index, MAX_CATCH_UP) if last_index >= 0 else 1
                last_index = sched.index
                try:
                    arm.step(tau_apply, n_periods * cfg.period_s)
                except Exception as exc:  # noqa: BLE001 - reported in every sample
                    status = int(DriverStatus.ARM_ERROR)
                    _write_error(lay, f"arm.step failed: {type(exc).__name__}: {exc}")
            done = clock.now_ns()
            if done > sched.next_deadline_ns:
                misses += 1
            sample(status, last_cmd, misses, missed)
            cycle += 1
            if cycle % 100 == 0 and os.getppid() != parent:
                return  # orphaned: the controller process is gone
            sched.advance(clock.now_ns())


class ShmDriver(Driver):
    """Controller side of the shared-memory link to an arm server in its own process.

    Use as a context manager (``with ShmDriver(...) as drv:``): :meth:`start` creates the shared
    block, spawns the server and waits until it has published its first sample; :meth:`close`
    tells it to stop, joins it and frees the block.

    Args:
        factory: Picklable callable building the arm in the server (see :data:`ArmFactory`).
        nq: Size of q the controller expects.
        nv: Size of v and of the torque.
        config: The server's configuration.
        start_timeout_s: How long :meth:`start` waits for the first sample [s].
        alive_check_every: Check that the server process is alive every this many reads.

    Attributes:
        process: The server process (after :meth:`start`).
        tau_applied: The torque the server applied in its last cycle (nv,) [N·m].
        endpoint: The arm's true endpoint position published by the server (3,) [m] (for
            evaluation only: a controller must not use it).
        server_misses: The server's own deadline misses so far.
        missed_commands: The server's current count of consecutive missed commands.
        last_command_applied: Sequence number of the last command the server took.
        failed_reads: Reads that found no consistent sample (the previous one was kept).
        has_brakes: Whether the server's arm has holding brakes (known after :meth:`start`).
        mismatch: The first echo mismatch seen (a command this driver did not write was
            applied), or ''; from then on every sample reports ``COMMAND_MISMATCH``.
    """

    def __init__(self, factory: ArmFactory, nq: int, nv: int,
                 config: ArmServerConfig | None = None, start_timeout_s: float = 60.0,
                 alive_check_every: int = 16) -> None:
        if nq < 1 or nv < 1:
            raise RtConfigError("nq, nv", (nq, nv), "positive sizes")
        self.factory = factory
        self.nq, self.nv = int(nq), int(nv)
        self.config = config if config is not None else ArmServerConfig()
        self.start_timeout_s = float(start_timeout_s)
        self.alive_check_every = max(1, int(alive_check_every))
        self.process: Any = None
        self._block: SharedBlock | None = None
        self._lay: _Layout | None = None
        self._in = _StateView(self.nq, self.nv)
        self.tau_applied = self._in.tau_applied
        self.endpoint = self._in.endpoint
        self.server_misses = 0
        self.missed_commands = 0
        self.last_command_applied = 0
        self._cmd_seq = 0
        self.failed_reads = 0
        self._reads = 0
        self._dead = False
        self.has_brakes = False
        self._brake_flag = 0
        self._sent = np.zeros((ECHO_DEPTH, self.nv))  # the last commands written, by seq
        self._differs = np.zeros(self.nv, dtype=np.bool_)
        self.mismatch = ""

    def __repr__(self) -> str:
        pid = self.process.pid if self.process is not None else None
        return (f"ShmDriver(nq={self.nq}, nv={self.nv}, server_pid={pid}, "
                f"period={self.config.period_s * 1e3:g} ms, "
                f"max_missed_commands={self.config.max_missed_commands})")

    @property
    def server_t0_ns(self) -> int:
        """The server's first deadline on ``CLOCK_MONOTONIC`` [ns] (its cycle grid's origin)."""
        if self._lay is None:
            raise DriverError("ShmDriver not started")
        return int(self._lay.header[H_T0])

    def aligned_start_ns(self, now_ns: int, period_s: float, phase: float = 0.5) -> int:
        """The first time after ``now_ns`` that is ``phase`` of a period after a server cycle.

        Starting the control loop there puts its cycles between the server's, so that each
        command is written well before the server next reads it.
        """
        p = round(period_s * NS_PER_S)
        base = self.server_t0_ns + int(phase * p)
        k = -(-(now_ns - base) // p)
        return base + max(k, 0) * p

    def start(self) -> None:
        """Create the block, spawn the server and wait for its first sample.

        Raises:
            DriverError: If the server fails to start (with its reason) or times out.
        """
        if self.process is not None:
            return
        self._block = SharedBlock(_Layout.nbytes(self.nq, self.nv))
        self._lay = lay = _Layout(self._block.buf, self.nq, self.nv)
        lay.header[H_MAGIC], lay.header[H_NQ], lay.header[H_NV] = MAGIC, self.nq, self.nv
        lay.header[H_READY] = READY_NO
        ctx = mp.get_context("spawn")
        self.process = ctx.Process(target=arm_server_main, name="arm-server", daemon=True,
                                   args=(self._block.name, self.factory, self.config))
        try:
            self.process.start()
        except Exception as exc:
            del lay
            self.process = None
            self.close()
            raise DriverError(f"could not start the arm server process: {exc}") from exc
        lay.header[H_PID] = self.process.pid
        t_end = time.monotonic() + self.start_timeout_s
        while lay.header[H_READY] == READY_NO and self.process.is_alive():
            if time.monotonic() > t_end:
                break
            time.sleep(0.005)
        ready = int(lay.header[H_READY])
        self.has_brakes = bool(lay.header[H_BRAKES])
        del lay
        if ready != READY_YES:
            if ready == READY_NO and self.process.is_alive():
                reason = f"arm server did not start within {self.start_timeout_s} s"
            else:
                reason = self.server_error() or (
                    f"arm server exited with code {self.process.exitcode} before its first "
                    f"sample")
            self.close()
            raise DriverError(reason)

    def server_error(self) -> str:
        """The error text the server wrote, or ''."""
        if self._lay is None:
            return ""
        raw = bytes(self._lay.error)
        return raw.split(b"\x00", 1)[0].decode("utf-8", "replace")

    def read(self, state: RobotState) -> bool:
        """Copy the newest consistent sample into ``state``.

        Returns False if no consistent sample could be read this time (the writer kept changing
        it: ``state`` keeps its previous sample, whose sequence number the watchdog then counts as
        stale), or if the server process is gone (``state.status`` is then ``PEER_DEAD``).
        """
        lay = self._lay
        if lay is None:
            raise DriverError("ShmDriver.read before start()")
        self._reads += 1
        if self._dead or (self._reads % self.alive_check_every == 0
                          and not self.process.is_alive()):
            self._dead = True
            state.status = int(DriverStatus.PEER_DEAD)
            return False
        if lay.state.read(self._in.buf) < 0:
            self.failed_reads += 1
            return False
        buf = self._in.buf
        state.data[:] = self._in.qvw  # q, v, wrench
        state.t = float(buf[S_T])
        state.seq = int(buf[S_SEQ])
        state.status = int(buf[S_STATUS])
        state.brake_engaged = bool(buf[S_BRAKE])
        self.server_misses = int(buf[S_MISSES])
        self.missed_commands = int(buf[S_MISSED_CMDS])
        self.last_command_applied = int(buf[S_CMD_SEQ])
        if state.status == DriverStatus.OK and not self.mismatch:
            self._check_echo()
        if self.mismatch:
            state.status = int(DriverStatus.COMMAND_MISMATCH)
        return True

    def _check_echo(self) -> None:
        """Compare the command the server says it applied with the one written under its
        number; record the first mismatch."""
        seq = self.last_command_applied
        if seq <= 0:
            return
        if seq > self._cmd_seq:
            self.mismatch = (f"the arm applied command {seq}, but this driver has written "
                             f"only {self._cmd_seq}: another writer on the command block")
        elif seq > self._cmd_seq - ECHO_DEPTH and np.not_equal(
                self.tau_applied, self._sent[seq % ECHO_DEPTH], out=self._differs).any():
            j = int(np.argmax(self._differs))
            self.mismatch = (f"the arm applied tau[{j}] = {self.tau_applied[j]:.6g} N·m under "
                             f"command {seq}, which said {self._sent[seq % ECHO_DEPTH, j]:.6g}: "
                             f"another writer on the command block")

    def write(self, tau: np.ndarray, flags: int = 0) -> None:
        """Publish a torque command (nv,) [N·m] with the next command sequence number."""
        lay = self._lay
        if lay is None:
            raise DriverError("ShmDriver.write before start()")
        self._cmd_seq += 1
        self._sent[self._cmd_seq % ECHO_DEPTH] = tau
        payload = lay.command.begin_write()
        payload[C_SEQ] = self._cmd_seq
        payload[C_FLAGS] = flags | self._brake_flag
        payload[C_ARRAYS:] = tau
        lay.command.end_write()

    def set_brake(self, engage: bool) -> None:
        """Carry the brake request (``BRAKE`` flag) in every command from the next one on."""
        if not self.has_brakes:
            super().set_brake(engage)
        self._brake_flag = FLAG_BRAKE if engage else 0

    def recover(self, tau: np.ndarray) -> None:
        """Write ``tau`` with the ``RECOVER`` flag: clears a command-timeout fault on the server."""
        self.write(tau, FLAG_RECOVER)

    @property
    def is_alive(self) -> bool:
        """True while the server process runs."""
        return self.process is not None and self.process.is_alive()

    def close(self) -> None:
        """Stop the server (politely, then by force) and free the shared block. Idempotent."""
        try:
            if self.process is not None:
                if self.process.is_alive() and self._lay is not None:
                    # A failed polite stop still ends in terminate/kill below.
                    with contextlib.suppress(Exception):
                        ShmDriver.write(self, np.zeros(self.nv), FLAG_SHUTDOWN)
                    self.process.join(timeout=3.0)
                if self.process.is_alive():
                    self.process.terminate()
                    self.process.join(timeout=3.0)
                if self.process.is_alive():
                    self.process.kill()
                    self.process.join(timeout=3.0)
        finally:
            self.process = None
            if self._block is not None:
                if self._lay is not None:
                    self._lay.release()
                self._lay = None
                self._block.close()
                self._block = None
