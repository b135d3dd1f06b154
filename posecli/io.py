"""The one place that writes files: atomically (temporary file in the same folder, then rename),
so a failed or interrupted run never leaves a partial or corrupt output behind."""

from __future__ import annotations

import os
import stat
import sys
from collections.abc import Mapping
from pathlib import Path

from posecli.errors import PosecliError

__all__ = [
    "atomic_write", "input_error", "read_bytes", "read_text", "write_files", "write_stdout",
]


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    The temporary file is created with mode 0666 less the umask (as a plain ``open`` would),
    under the hidden name ``.NAME.XXXXXXXX.part``.
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise PosecliError(f"{path}: the output folder '{folder}' does not exist")
    if path.is_dir():
        raise PosecliError(f"{path}: expected a file name, found a folder")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = folder / f".{path.name}.{os.urandom(4).hex()}.part"
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:  # pragma: no cover - a 1 in 4 billion clash
            continue
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_files(folder: str | Path, files: Mapping[str, bytes]) -> list[Path]:
    """Write ``{file name: bytes}`` into ``folder``, the main (first) file last, so that it only
    appears once the files it refers to are complete. Returns the paths written."""
    folder = Path(folder)
    names = list(files)
    written = []
    try:
        for name in names[1:] + names[:1]:
            atomic_write(folder / name, files[name])
            written.append(folder / name)
    except BaseException:
        for done in written:
            done.unlink(missing_ok=True)
        raise
    return [folder / n for n in names]


def write_stdout(data: bytes) -> None:
    stream = sys.stdout.buffer
    stream.write(data)
    stream.flush()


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
            if self.regular:
                limits.check(bound, info.st_size, f"{path}: file size")
        except BaseException:
            os.close(self.fd)
            raise
        self.pos = 0

    def _refuse(self) -> PosecliError:
        from posecli import limits

        meaning = limits.DEFAULTS[self.bound][1]
        return PosecliError(f"{self.path}: more than {self.cap:,} bytes, the limit of {meaning} "
                            f"(set POSECLI_MAX_{self.bound} to raise it)")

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
                chunk = os.read(self.fd, min(want - got, 1 << 24))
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
    """Text of ``path`` (``-`` reads standard input) and the name to use in messages."""
    if path == "-":
        return sys.stdin.read(), "<stdin>"
    data = read_bytes(path, what=what)
    try:
        return data.decode("utf-8"), str(path)
    except UnicodeDecodeError as exc:
        raise PosecliError(f"{path}: expected UTF-8 text, found undecodable bytes at offset "
                           f"{exc.start}") from None
