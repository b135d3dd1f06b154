"""Reading input files within bounds: a regular file's size is checked before it is read, a
FIFO or device is read up to the bound, text must be UTF-8.

Reads ask for chunks (at most :data:`CHUNK` bytes, or what a regular file holds), never for a
buffer of the whole bound: Python allocates what ``read(n)`` asks for before it reads, and a
4 GiB request fails on a machine with little memory, strict overcommit or ``ulimit -v``.
"""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

from posecli.errors import PosecliError

__all__ = ["CHUNK", "BoundedReader", "input_error", "read_bytes", "read_text"]

CHUNK = 1 << 24  # bytes asked of the OS at once


def input_error(path: str | Path, exc: OSError, what: str = "file") -> PosecliError:
    """The one-line message for an input that cannot be opened."""
    if isinstance(exc, FileNotFoundError):
        return PosecliError(f"{path}: no such {what}")
    if isinstance(exc, IsADirectoryError):
        return PosecliError(f"{path}: expected a {what}, found a folder")
    if isinstance(exc, PermissionError):
        return PosecliError(f"{path}: permission denied")
    return PosecliError(f"{path}: cannot be read ({exc.strerror or exc})")


class BoundedReader:
    """A binary input that never reads past a bound: a regular file's size is checked against
    the bound when it is opened; other files (pipes, FIFOs, devices such as ``/dev/zero``) are
    read up to the bound and refused beyond it. ``read(n)`` never allocates more than what is
    left under the bound, whatever ``n`` a file's header asks for."""

    def __init__(self, path: str | Path, *, what: str = "file", bound: str = "FILE_BYTES"):
        from posecli import limits

        self.path, self.bound = str(path), bound
        self.cap = limits.limit(bound)
        flags = os.O_RDONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0)
        try:
            # O_NONBLOCK: opening a FIFO nobody writes to returns at once (and reads as empty)
            # instead of waiting forever; it is cleared again for the reads.
            self.fd = os.open(path, flags)
        except OSError as exc:
            raise input_error(path, exc, what) from None
        try:
            info = os.fstat(self.fd)
            if stat.S_ISDIR(info.st_mode):
                raise PosecliError(f"{path}: expected a {what}, found a folder")
            if hasattr(os, "set_blocking"):
                os.set_blocking(self.fd, True)
            self.regular = stat.S_ISREG(info.st_mode)
            self.size = info.st_size if self.regular else None
            if self.regular and info.st_size > self.cap:
                raise self._refuse(info.st_size)
        except BaseException:
            os.close(self.fd)
            raise
        self.pos = 0

    def _refuse(self, size: int | None = None) -> PosecliError:
        from posecli import limits

        meaning = limits.DEFAULTS[self.bound][1]
        found = f": its size {size:,} exceeds" if size is not None else ","
        return PosecliError(f"{self.path}: more than {self.cap:,} bytes{found} the limit of "
                            f"{meaning} (set POSECLI_MAX_{self.bound} to raise it)")

    def read(self, n: int = -1) -> bytes:
        """Up to ``n`` bytes (all that is left with ``n < 0``); an error past the bound."""
        left = self.cap - self.pos
        if self.regular:  # a regular file holds no more than its size (+1 to notice growth)
            left = min(left, max(self.size - self.pos, 0) + 1)
        elif n is not None and n > left:  # asks for more than the bound allows: do not read it
            raise self._refuse()
        want = left + 1 if n is None or n < 0 or n > left else n
        chunks = []
        got = 0
        try:
            while got < want:
                chunk = os.read(self.fd, min(want - got, CHUNK))
                if not chunk:
                    break
                chunks.append(chunk)
                got += len(chunk)
        except OSError as exc:
            raise input_error(self.path, exc) from None
        self.pos += got
        if self.pos > self.cap:
            raise self._refuse()
        return b"".join(chunks)

    @property
    def left(self) -> int:
        """Bytes that may still be read under the bound."""
        return max(self.cap - self.pos, 0)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> BoundedReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_bytes(path: str | Path, *, what: str = "file", bound: str = "FILE_BYTES") -> bytes:
    """All bytes of ``path``, refused with one line beyond the limit ``bound`` (a name in
    :mod:`posecli.limits`) and never read unbounded (``/dev/zero``, FIFOs)."""
    with BoundedReader(path, what=what, bound=bound) as reader:
        try:
            return reader.read()
        except MemoryError:
            raise PosecliError(f"{path}: too big to hold in memory") from None


def read_text(path: str, *, what: str = "file") -> tuple[str, str]:
    """Text of ``path`` (``-`` reads standard input) and the name to use in messages.

    At most ``limits`` TEXT_BYTES are read, in chunks (``/dev/zero`` or an endless FIFO as a
    spec stops there with one line; nothing is allocated for the bound itself); the text must
    be UTF-8.
    """
    name = "<stdin>" if path == "-" else str(path)
    if path == "-":
        data = _read_stdin()
    else:
        with BoundedReader(path, what=what, bound="TEXT_BYTES") as reader:
            data = reader.read()
    try:
        return data.decode("utf-8"), name
    except UnicodeDecodeError as exc:
        raise PosecliError(f"{name}: expected UTF-8 text, found undecodable bytes at offset "
                           f"{exc.start}") from None


def _read_stdin() -> bytes:
    """Standard input up to TEXT_BYTES, read in chunks; one line beyond it."""
    from posecli import limits

    if sys.stdin is None:
        raise PosecliError("<stdin>: standard input is closed")
    bound = limits.limit("TEXT_BYTES")
    chunks, got = [], 0
    try:
        while got <= bound:
            chunk = sys.stdin.buffer.read(min(bound + 1 - got, CHUNK))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
    except OSError as exc:
        raise input_error("-", exc) from None
    if got > bound:
        raise PosecliError(f"<stdin>: more than {bound:,} bytes exceed the limit of "
                           f"{limits.DEFAULTS['TEXT_BYTES'][1]} (set POSECLI_MAX_TEXT_BYTES to "
                           "raise it)")
    return b"".join(chunks)
