"""The one place that writes files.

Rules every write follows (``atomic_write`` and ``write_files``):

- A regular file (or a new one) is written to a temporary file in its folder, then renamed over
  it, so a failed or interrupted run never leaves a partial or corrupt output behind.
- Only regular files are ever replaced. A character device (``/dev/null``), a FIFO or ``-``
  (standard output) is streamed to: opened for writing without creating or truncating it. A
  folder, a block device or a socket as output is an error.
- A symbolic link is written through: its target (the whole chain resolved) is replaced, in
  the target's folder, and the link stays a link. A dangling link creates its target when the
  target's folder exists.
- Missing parent folders are created, at the moment of the first write into them.
- A temporary file is named ``.NAME.HOST-BOOT-PID-RANDOM.part`` and locked (``flock``) while
  it is written; :func:`remove_abandoned_parts` deletes one only when its writer is provably
  gone (this host, this boot, the process dead, the lock free).
- Within :func:`keep_replaced` (every command runs in one), a regular file that a write
  replaces is kept as ``.NAME.HOST-BOOT-PID-RANDOM.keep`` (a hard link to the old file, a copy
  where links are not supported) until the block ends: if it ends with an error, every kept
  file is put back; :func:`remove_outputs` puts a kept file back instead of deleting it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import stat
import sys
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from posecli.errors import PosecliError

__all__ = [
    "atomic_write", "check_output", "keep_files", "keep_replaced",
    "remove_abandoned_parts", "remove_outputs", "write_files", "write_stdout",
]

_PART_NAME = 100  # characters of the output's name kept in its temporary name


def _resolve(path: str | Path) -> tuple[str, os.stat_result | None]:
    """The file a write to ``path`` lands on (links followed) and its lstat (None: missing)."""
    text = str(path)
    real = os.path.realpath(text)
    try:
        st = os.lstat(real)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        raise PosecliError(f"{text}: cannot write: a file stands where a folder is expected "
                           "in the path") from None
    except OSError as exc:
        raise PosecliError(f"{text}: cannot write ({exc.strerror or exc})") from None
    if st is not None and stat.S_ISLNK(st.st_mode):
        raise PosecliError(f"{text}: cannot write: symbolic link loop")
    if st is None and os.path.islink(text):
        folder = os.path.dirname(real)
        if not os.path.isdir(folder):
            raise PosecliError(f"{text}: cannot write: a dangling symbolic link to '{real}', "
                               f"whose folder does not exist")
    return real, st


def _kind(text: str, st: os.stat_result | None) -> str:
    """"file" (replace atomically), "stream" (open and write) or an error."""
    if st is None or stat.S_ISREG(st.st_mode):
        return "file"
    if stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode):
        return "stream"
    if stat.S_ISDIR(st.st_mode):
        raise PosecliError(f"{text}: expected a file name, found a folder")
    what = "a block device" if stat.S_ISBLK(st.st_mode) else "a socket or special file"
    raise PosecliError(f"{text}: refused: the output is {what}; posecli writes regular files, "
                       "character devices and FIFOs")


def _check_folder(text: str, folder: str) -> None:
    """Raise unless ``folder`` is a folder or could be created (nothing is created here)."""
    probe = folder
    while True:
        try:
            st = os.stat(probe)
        except FileNotFoundError:
            parent = os.path.dirname(probe)
            if parent == probe:
                return
            probe = parent
            continue
        except NotADirectoryError:
            probe = os.path.dirname(probe)
            continue
        except OSError as exc:
            raise PosecliError(f"{text}: cannot write ({exc.strerror or exc})") from None
        if not stat.S_ISDIR(st.st_mode):
            raise PosecliError(f"{text}: cannot create the folder '{folder}': '{probe}' is a "
                               "file")
        return


def check_output(path: str | Path) -> None:
    """Raise the error a write to ``path`` would meet that can be told before writing (a
    folder, a block device, a link loop, a dangling link without a folder, a file in the way
    of a folder to create). Creates nothing."""
    if str(path) == "-":
        return
    real, st = _resolve(path)
    if _kind(str(path), st) == "file":
        _check_folder(str(path), os.path.dirname(real))


_HOST: list[str] = []


def _host_tag() -> str:
    """This machine and boot, as a name part: the host name (letters, digits, '-') and the
    start of the kernel's boot id."""
    if not _HOST:
        if hasattr(os, "uname"):
            name = os.uname().nodename  # what gethostname() returns, without importing socket
        else:
            import socket

            name = socket.gethostname()
        host = "".join(c if c.isascii() and c.isalnum() or c == "-" else "-" for c in name)[:40]
        _HOST.append(f"{host or 'host'}-{_boot_id()}")
    return _HOST[0]


def _boot_id() -> str:
    try:
        with open("/proc/sys/kernel/random/boot_id", "rb") as handle:
            return handle.read(8).decode("ascii", "replace").strip() or "0"
    except OSError:
        return "0"


def _part_prefix(name: str) -> str:
    return f".{name[:_PART_NAME]}."


def _makedirs(text: str, folder: str) -> None:
    try:
        os.makedirs(folder, exist_ok=True)
    except FileExistsError:
        raise PosecliError(f"{text}: cannot create the folder '{folder}': a file is in the "
                           "way") from None
    except NotADirectoryError:
        raise PosecliError(f"{text}: cannot create the folder '{folder}': a file is in the "
                           "way") from None
    except OSError as exc:
        raise PosecliError(f"{text}: cannot create the folder '{folder}' "
                           f"({exc.strerror or exc})") from None


@dataclass
class _Pending:
    """A write prepared but not committed: a locked temporary file (``tmp``) to rename over
    ``real``, or a stream target (``tmp`` None) written on commit."""

    text: str
    real: str
    data: bytes
    tmp: str | None = None
    fd: int | None = None
    existed: bool = False


def _prepare(path: str | Path, data: bytes) -> _Pending:
    text = str(path)
    real, st = _resolve(text)
    pending = _Pending(text, real, data, existed=st is not None)
    if _kind(text, st) == "stream":
        return pending
    folder = os.path.dirname(real)
    _makedirs(text, folder)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    tag = f"{_host_tag()}-{os.getpid()}"
    while True:
        tmp = os.path.join(folder, f"{_part_prefix(os.path.basename(real))}{tag}-"
                           f"{os.urandom(4).hex()}.part")
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:  # pragma: no cover - a 1 in 4 billion clash
            continue
    pending.tmp, pending.fd = tmp, fd
    try:
        _lock(fd)
        if st is not None:  # keep the mode of the file it replaces, as editors do
            os.fchmod(fd, stat.S_IMODE(st.st_mode) & 0o777)
        _write_all(fd, data, text)
    except BaseException:
        _abort(pending)
        raise
    return pending


def _lock(fd: int) -> None:
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (ImportError, OSError):  # no locks here: the pid in the name still protects it
        pass


def _write_all(fd: int, data: bytes, text: str) -> None:
    view = memoryview(data)
    try:
        while view:
            view = view[os.write(fd, view):]
    except OSError as exc:
        if exc.errno == errno.EPIPE:
            raise
        raise PosecliError(f"{text}: cannot write ({exc.strerror or exc})") from None


def _commit(pending: _Pending) -> None:
    if pending.tmp is None:
        _stream(pending.text, pending.real, pending.data)
        return
    try:
        os.close(pending.fd)
        pending.fd = None
        if pending.existed:
            keep_files([pending.real])
        try:
            os.replace(pending.tmp, pending.real)
        except BaseException:
            _forget(pending.real)  # not replaced: nothing to put back
            raise
        pending.tmp = None
    except BaseException:
        _abort(pending)
        raise


def _abort(pending: _Pending) -> None:
    if pending.fd is not None:
        os.close(pending.fd)
        pending.fd = None
    if pending.tmp is not None:
        Path(pending.tmp).unlink(missing_ok=True)
        pending.tmp = None


def _stream(text: str, real: str, data: bytes) -> None:
    """Write to a character device or FIFO as it stands: no O_CREAT, no O_TRUNC, and the node
    checked again once open (it may have been swapped for a file in between)."""
    flags = os.O_WRONLY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(real, flags)
    except OSError as exc:
        raise PosecliError(f"{text}: cannot open for writing ({exc.strerror or exc})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not (stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)):
            raise PosecliError(f"{text}: refused: the device or FIFO was replaced while "
                               "posecli was writing")
        _write_all(fd, data, text)
    finally:
        os.close(fd)


_HELD = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
              if hasattr(signal, name))


@contextlib.contextmanager
def _signals_deferred():
    """Hold Ctrl-C, SIGTERM and SIGHUP from the moment a temporary file is created until it
    is renamed or removed, so an interrupt never leaves a ``.part`` behind (the signal is
    delivered as soon as the write is done).

    In the main thread the signals' Python handlers are swapped for one that only notes them:
    a signal the kernel hands to any other thread of the process (BLAS's, posecli's) still runs
    its Python handler in the main thread, whatever the main thread's signal mask, so a mask
    alone would not hold it. In other threads (where handlers cannot be set) the thread's own
    mask holds them."""
    if threading.current_thread() is not threading.main_thread():
        block = getattr(signal, "pthread_sigmask", None)
        if block is None:  # pragma: no cover - not POSIX
            yield
            return
        previous = block(signal.SIG_BLOCK, set(_HELD))
        try:
            yield
        finally:
            block(signal.SIG_SETMASK, previous)
        return
    noted: list[int] = []
    handlers = {}
    for number in _HELD:
        if signal.getsignal(number) is not None:  # None: a handler set outside Python, kept
            handlers[number] = signal.signal(number, lambda signum, frame: noted.append(signum))
    try:
        yield
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
        for number in noted:
            signal.raise_signal(number)  # now, with the command's own handler


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` by the rules of this module ('-' is standard output)."""
    if str(path) == "-":
        write_stdout(data)
        return
    with _signals_deferred():
        pending = _prepare(path, data)
        if pending.tmp is not None:
            _commit(pending)
            return
    _commit(pending)  # a device or FIFO: streamed, and interruptible while it waits


def write_files(folder: str | Path, files: Mapping[str, bytes]) -> list[Path]:
    """Write ``{file name: bytes}`` into ``folder``: every file to its temporary first, then the
    renames, the main (first) file last, so that it only appears once the files it refers to
    are complete and a failure before the renames changes nothing. Returns the paths."""
    folder = Path(folder)
    names = list(files)
    order = names[1:] + names[:1]
    pending: list[_Pending] = []
    with _signals_deferred():
        _write_pending(folder, files, order, pending)
    return [folder / n for n in names]


def _write_pending(folder: Path, files: Mapping[str, bytes], order: list[str],
                   pending: list) -> None:
    try:
        for name in order:
            pending.append(_prepare(folder / name, files[name]))
        for k, item in enumerate(pending):
            try:
                _commit(item)
            except BaseException:
                for done in pending[:k]:  # undo the new files only; never a device
                    if not done.existed and done.tmp is None:
                        _remove_regular(done.real)
                raise
    finally:
        for item in pending:
            _abort(item)


def write_stdout(data: bytes) -> None:
    stream = sys.stdout.buffer
    stream.write(data)
    stream.flush()


def _remove_regular(path: str) -> None:
    try:
        if stat.S_ISREG(os.lstat(path).st_mode):
            os.unlink(path)
    except OSError:
        pass


def remove_outputs(paths: Iterable[str | Path]) -> None:
    """Delete written outputs (links followed to the file written); only regular files are
    removed, never a device, a FIFO or a folder. A file kept by :func:`keep_replaced` is put
    back as it was instead (and left alone once it has been)."""
    keeper = _KEEPERS[-1] if _KEEPERS else None
    for path in paths:
        if str(path) == "-":
            continue
        real = os.path.realpath(str(path))
        if keeper is None or not keeper.restore(real):
            _remove_regular(real)


class _Keeper:
    """The files replaced within one :func:`keep_replaced` block: real path -> its copy."""

    def __init__(self) -> None:
        self.kept: dict[str, str] = {}
        self.restored: set[str] = set()

    def hold(self, real: str) -> None:
        if real in self.kept or real in self.restored:
            return
        try:
            if not stat.S_ISREG(os.lstat(real).st_mode):
                return
        except OSError:
            return  # missing (a new file) or unreadable: nothing to keep
        folder, name = os.path.split(real)
        copy = os.path.join(folder, f"{_part_prefix(name)}{_host_tag()}-{os.getpid()}-"
                            f"{os.urandom(4).hex()}.keep")
        try:
            os.link(real, copy)
        except OSError:
            self._copy(real, copy)
        self.kept[real] = copy

    @staticmethod
    def _copy(real: str, copy: str) -> None:
        import shutil

        try:
            shutil.copy2(real, copy)
        except OSError as exc:
            Path(copy).unlink(missing_ok=True)
            raise PosecliError(f"{real}: cannot keep a copy of the file before replacing it "
                               f"({exc.strerror or exc})") from None

    def restore(self, real: str) -> bool:
        """Put the kept file back over ``real`` -> whether ``real`` was kept (or restored)."""
        if real in self.restored:
            return True
        copy = self.kept.pop(real, None)
        if copy is None:
            return False
        os.replace(copy, real)
        self.restored.add(real)
        return True

    def restore_all(self) -> None:
        for real in list(self.kept):
            with contextlib.suppress(OSError):
                self.restore(real)

    def release(self) -> None:
        """The run succeeded: drop the copies."""
        for copy in self.kept.values():
            with contextlib.suppress(OSError):
                os.unlink(copy)
        self.kept.clear()


_KEEPERS: list[_Keeper] = []


@contextlib.contextmanager
def keep_replaced():
    """Keep every regular file replaced within the block until it ends: put them all back if
    it raises, drop the copies if it returns. Nested blocks are one: the outermost decides.
    Yields the keeper, whose ``release()`` settles the run early (what was written stays)."""
    if _KEEPERS:
        yield _KEEPERS[-1]
        return
    keeper = _Keeper()
    _KEEPERS.append(keeper)
    try:
        yield keeper
    except BaseException:
        with _signals_deferred():
            keeper.restore_all()
        raise
    finally:
        _KEEPERS.remove(keeper)
        keeper.release()


def _forget(real: str) -> None:
    if _KEEPERS and real in _KEEPERS[-1].kept:
        with contextlib.suppress(OSError):
            os.unlink(_KEEPERS[-1].kept.pop(real))


def keep_files(paths: Iterable[str | Path]) -> None:
    """Keep the regular files among ``paths`` (links followed) as they are now, for the
    running :func:`keep_replaced` block (none: nothing is kept). For files that other
    processes will replace: take the copies before handing the work out."""
    if not _KEEPERS:
        return
    for path in paths:
        if str(path) != "-":
            _KEEPERS[-1].hold(os.path.realpath(str(path)))


def remove_abandoned_parts(folder: str | Path, names: Iterable[str]) -> int:
    """Delete the temporary files beside outputs ``names`` of ``folder`` whose writer is
    provably gone: written on this host since this boot by a process that no longer exists,
    and not locked. Another live run's temporary files, or any from another host, stay.
    Returns how many were removed."""
    prefixes = {_part_prefix(n) for n in names}
    mine = _host_tag()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    removed = 0
    for entry in entries:
        name = entry.name
        if not (name.startswith(".") and name.endswith(".part")):
            continue
        prefix, _, tag = name[: -len(".part")].rpartition(".")
        if prefix + "." not in prefixes:
            continue
        host, _, rest = tag.rpartition("-")  # rest: random
        host, _, pid = host.rpartition("-")
        if host != mine or not pid.isdigit() or _alive(int(pid)):
            continue
        if _unlink_unlocked(entry.path):
            removed += 1
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def _unlink_unlocked(path: str) -> bool:
    """Unlink ``path`` (a regular file) if no one holds its lock."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:
            pass
        except OSError:
            return False  # locked: a writer is alive after all
        os.unlink(path)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


