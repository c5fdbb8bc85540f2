"""A seqlock over shared memory: one writer, any number of readers, a torn read is never used.

A region is a 64-bit version counter followed by ``n`` float64 values, inside a
``multiprocessing.shared_memory.SharedMemory`` block and seen through numpy views (no copies, no
pickling, no locks: the writer never waits for a reader).

Write (one writer only)::

    version += 1          # odd: a write is in progress
    payload[:] = values
    version += 1          # even again: the payload is consistent

Read::

    v1 = version          # odd -> retry
    out[:] = payload
    v2 = version          # changed -> retry (the copy may be torn)

A read that cannot get two equal even versions around its copy within ``max_tries`` attempts
reports failure and the caller keeps its previous sample: a torn payload is never handed out.

Memory ordering: the version and payload stores are plain stores issued in program order by the
interpreter. x86-64 (TSO) keeps stores in order and loads in order, which is what a seqlock needs;
on weakly ordered CPUs (ARM) this would need explicit fences, which numpy does not offer. The
8-byte aligned version is written by a single store, so it is never itself torn.
"""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np

from rt.errors import ChannelError, RtConfigError

CACHE_LINE = 64  # [bytes]


def region_nbytes(n_values: int) -> int:
    """Bytes taken by a region of ``n_values`` float64, rounded up to a cache line."""
    raw = 8 + 8 * n_values
    return -(-raw // CACHE_LINE) * CACHE_LINE


class SeqlockRegion:
    """A seqlock-protected array of float64 at ``offset`` in a shared buffer.

    Args:
        buf: The shared buffer (``SharedMemory.buf``).
        offset: Byte offset of the region (a multiple of 8; a cache line is best).
        n_values: Number of float64 values in the payload.
        max_tries: Attempts of :meth:`read` before it reports failure.

    Raises:
        RtConfigError: On an invalid size or offset.
        ChannelError: If the buffer is too small for the region.
    """

    def __init__(self, buf: memoryview, offset: int, n_values: int, max_tries: int = 1000) -> None:
        if n_values < 1:
            raise RtConfigError("n_values", n_values, "an integer >= 1")
        if offset % 8:
            raise RtConfigError("offset", offset, "a multiple of 8 bytes")
        if max_tries < 1:
            raise RtConfigError("max_tries", max_tries, "an integer >= 1")
        if offset + 8 + 8 * n_values > len(buf):
            raise ChannelError(f"shared buffer of {len(buf)} bytes is too small for a region of "
                               f"{n_values} values at offset {offset}")
        self.n_values = int(n_values)
        self.max_tries = int(max_tries)
        self._version = np.ndarray((1,), dtype=np.uint64, buffer=buf, offset=offset)
        self._payload = np.ndarray((n_values,), dtype=np.float64, buffer=buf, offset=offset + 8)
        self.failed_reads = 0
        self.retries = 0

    def __repr__(self) -> str:
        return f"SeqlockRegion(n_values={self.n_values}, version={int(self._version[0])})"

    def write(self, values: np.ndarray) -> None:
        """Publish ``values`` (n_values,); only one process may write a region."""
        v = self._version[0]
        self._version[0] = v + np.uint64(1)
        self._payload[:] = values
        self._version[0] = v + np.uint64(2)

    def begin_write(self) -> np.ndarray:
        """Start a write in place: mark the region as being written, return the payload view.

        Fill the view, then call :meth:`end_write`. Readers retry meanwhile.
        """
        self._version[0] = self._version[0] + np.uint64(1)
        return self._payload

    def end_write(self) -> None:
        """Finish a write started with :meth:`begin_write`."""
        self._version[0] = self._version[0] + np.uint64(1)

    def read(self, out: np.ndarray) -> int:
        """Copy a consistent payload into ``out``; allocate nothing.

        Returns:
            The (even) version read, or -1 if no consistent copy was obtained within
            ``max_tries`` attempts (``out`` may then hold a torn copy: do not use it).
        """
        ver = self._version
        payload = self._payload
        for _ in range(self.max_tries):
            v1 = ver[0]
            if v1 & np.uint64(1):
                self.retries += 1
                continue
            out[:] = payload
            if ver[0] == v1:
                return int(v1)
            self.retries += 1
        self.failed_reads += 1
        return -1


class SharedBlock:
    """A named shared-memory block, created by one side and attached by the other.

    Args:
        nbytes: Size to create; ignored when attaching.
        name: Name of an existing block to attach to, or None to create a new one.

    Attributes:
        shm: The ``SharedMemory`` object.
        owner: True on the side that created (and will unlink) the block.
    """

    def __init__(self, nbytes: int = 0, name: str | None = None) -> None:
        if name is None:
            if nbytes < 1:
                raise RtConfigError("nbytes", nbytes, "a positive size [bytes]")
            self.shm = shared_memory.SharedMemory(create=True, size=nbytes)
            self.buf[:nbytes] = b"\x00" * nbytes
            self.owner = True
        else:
            try:
                self.shm = shared_memory.SharedMemory(name=name, create=False)
            except FileNotFoundError:
                raise ChannelError(f"shared-memory block {name!r} does not exist") from None
            self.owner = False
            # Python 3.11 registers an attached block with the resource tracker as well. A child
            # started by multiprocessing shares its parent's tracker, where the name is already
            # registered, so this is harmless; the creator unlinks the block.
        self.name = self.shm.name

    def __repr__(self) -> str:
        return f"SharedBlock(name={self.name!r}, size={self.shm.size}, owner={self.owner})"

    @property
    def buf(self) -> memoryview:
        """The block's buffer."""
        buf = self.shm.buf
        assert buf is not None
        return buf

    def close(self) -> None:
        """Unmap the block, and unlink it on the owner's side. Idempotent."""
        try:
            self.shm.close()
        except (BufferError, OSError):
            pass  # views still exported: the OS frees the mapping at exit
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass
            self.owner = False
