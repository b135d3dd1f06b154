"""The one place that writes files: atomically (temporary file in the same folder, then rename),
so a failed or interrupted run never leaves a partial or corrupt output behind."""

from __future__ import annotations

import os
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


def read_bytes(path: str | Path, *, what: str = "file") -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise input_error(path, exc, what) from None


def read_text(path: str, *, what: str = "file") -> tuple[str, str]:
    """Text of ``path`` (``-`` reads standard input) and the name to use in messages.

    At most ``limits`` TEXT_BYTES are read (``/dev/zero`` or an endless FIFO as a spec stops
    there with one line); the text must be UTF-8.
    """
    from posecli import limits

    bound = limits.limit("TEXT_BYTES")
    name = "<stdin>" if path == "-" else str(path)
    try:
        if path == "-":
            if sys.stdin is None:
                raise PosecliError("<stdin>: standard input is closed")
            data = sys.stdin.buffer.read(bound + 1)
        else:
            with open(path, "rb") as handle:
                data = handle.read(bound + 1)
    except OSError as exc:
        raise input_error(path, exc, what) from None
    if len(data) > bound:
        raise PosecliError(f"{name}: more than {bound:,} bytes exceed the limit of "
                           f"{limits.DEFAULTS['TEXT_BYTES'][1]} (set POSECLI_MAX_TEXT_BYTES to "
                           "raise it)")
    try:
        return data.decode("utf-8"), name
    except UnicodeDecodeError as exc:
        raise PosecliError(f"{name}: expected UTF-8 text, found undecodable bytes at offset "
                           f"{exc.start}") from None
