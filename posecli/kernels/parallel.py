"""posecli's own threads: the forward pass splits its work over them, never over BLAS's.

Work is split into pieces whose results do not depend on how it was split (whole frames, or
whole vertices and whole columns of one frame, each computed by the same fixed-order code, see
:mod:`posecli.kernels.ordered`), so the thread count changes the speed, never the bits. The
compiled kernels release the GIL; NumPy's element-wise loops do too for large arrays.

``POSECLI_THREADS`` sets the count (default: the CPUs this process may run on, at most 8);
:func:`set_threads` changes it, as batch workers do (one thread each, the workers being the
parallelism there).
"""

from __future__ import annotations

import os
import queue
import signal
import threading
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["one_blas_thread", "run", "set_threads", "thread_count"]

_MAX_DEFAULT = 8
_state: dict = {"count": None, "pool": None}
_lock = threading.Lock()
_inside = threading.local()


def _default() -> int:
    text = os.environ.get("POSECLI_THREADS", "").strip()
    if text.isascii() and text.isdigit() and 0 < len(text) <= 3 and int(text) > 0:
        return int(text)
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, _MAX_DEFAULT))


def thread_count() -> int:
    """Threads the forward pass may use (1: the caller's thread only)."""
    if _state["count"] is None:
        _state["count"] = _default()
    return _state["count"]


def set_threads(count: int) -> None:
    """Use ``count`` threads from now on (at least 1)."""
    with _lock:
        _state["count"] = max(1, int(count))
        pool = _state["pool"]
        _state["pool"] = None
    if pool is not None:
        pool.shutdown()


def one_blas_thread() -> Any:
    """A context in which BLAS and LAPACK run on one thread (for the parts of posecli that still
    call them: the solves of inverse kinematics and fitting), so their sums do not depend on the
    thread count; threadpoolctl's controller is made once."""
    controller = _state.get("blas")
    if controller is None:
        from threadpoolctl import ThreadpoolController

        controller = _state["blas"] = ThreadpoolController()
    return controller.limit(limits=1, user_api="blas")


def _forget_pool() -> None:
    """In a forked child: the parent's pool threads do not exist here."""
    global _lock
    _state["pool"] = None
    _lock = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


class _Pool:
    """Worker threads taking tasks from one queue (lighter to start and to import than
    concurrent.futures, which a one-pose command would otherwise pay for)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        for k in range(size):
            threading.Thread(target=self._work, name=f"posecli-{k}", daemon=True).start()

    def _work(self) -> None:
        _inside.active = True
        # Signals go to the main thread alone, which holds them while it writes a file (see
        # posecli.io.write): a worker that took one would interrupt it mid-write.
        if hasattr(signal, "pthread_sigmask"):
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM,
                                                      getattr(signal, "SIGHUP", signal.SIGTERM)})
        while True:
            item = self.queue.get()
            if item is None:
                return
            task, box = item
            try:
                task()
            except BaseException as exc:  # handed to the caller
                box.append(exc)
            box.append(None)
            box[0].set()

    def submit(self, task: Callable[[], None]) -> list:
        box: list = [threading.Event()]
        self.queue.put((task, box))
        return box

    def shutdown(self) -> None:
        for _ in range(self.size):
            self.queue.put(None)


def _pool(size: int) -> _Pool:
    with _lock:
        pool = _state["pool"]
        if pool is None or pool.size != size:
            if pool is not None:
                pool.shutdown()
            pool = _state["pool"] = _Pool(size)
        return pool


def run(tasks: Sequence[Callable[[], None]]) -> None:
    """Run ``tasks`` (independent, each writing its own part of the outputs) and wait for all;
    the first exception is raised. The caller's thread takes a share; from inside a task they
    run one after the other (no nested pools)."""
    if len(tasks) <= 1 or thread_count() == 1 or getattr(_inside, "active", False):
        for task in tasks:
            task()
        return
    pool = _pool(thread_count() - 1)
    boxes = [pool.submit(task) for task in tasks[1:]]
    error = None
    _inside.active = True
    try:
        tasks[0]()
    except BaseException as exc:  # wait for the others before raising
        error = exc
    finally:
        _inside.active = False
    for box in boxes:
        box[0].wait()
        error = error or box[1]
    if error is not None:
        raise error
