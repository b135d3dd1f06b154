"""Where a batch's tasks run: in this process, in a pool of processes, or on Dask.

Each executor turns tasks into (task without its arrays, result) pairs in input order,
keeping at most a few tasks in flight so memory stays bounded however many inputs.

Faults end a run in bounded time with one line: a pool worker that dies (killed by a signal or
the out-of-memory killer) breaks the pool at once; a Dask task whose workers keep dying ends as
``KilledWorker`` (the scheduler's ``allowed-failures``), and a cluster left with no workers for
``DASK_NO_WORKERS_SECONDS`` ends the run. The message names the first task not done; files
already written are whole (atomic writes), so ``--skip-existing`` finishes the set. On a stop
(Ctrl-C, a failure) work in flight gets ``SETTLE_SECONDS`` to finish writing, then is
abandoned. Pool workers exit quietly when their parent dies.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from typing import Any

from posecli.errors import PosecliError
from posecli.run.batch import Task, run_task
from posecli.run.outputs import OutputPlan

__all__ = ["absolute_model", "run_dask", "run_processes", "run_serial"]

SETTLE_SECONDS = 10.0  # on a stop, how long work in flight may take to finish its files
DASK_NO_WORKERS_SECONDS = 30.0  # a cluster with no worker for this long ends the run
_POLL_SECONDS = 1.0


def _light(task: Task) -> Task:
    return Task(task.index, task.name, targets=task.targets, error=task.error)


def _absolute(task: Task) -> Task:
    """Output paths made absolute here, so a worker elsewhere (another working folder) writes
    where the command runs."""
    if not task.targets:
        return task
    return replace(task, targets=tuple(os.path.abspath(t) for t in task.targets))


def absolute_model(model_arg: str) -> str:
    """A model given as a path -> its absolute path (a built-in model's name is kept)."""
    from pathlib import Path

    from posecli.readers import READERS

    path = Path(model_arg)
    if path.suffix.lower() in READERS or path.exists():
        return os.path.abspath(model_arg)
    return model_arg


def run_serial(model, tasks: Iterable[Task], plan: OutputPlan) -> Iterator[tuple]:
    for task in tasks:
        yield _light(task), run_task(model, task, plan)


_WORKER: dict[str, Any] = {}


def _model_for(model_arg: str, dtype: str):
    key = f"{model_arg}|{dtype}"
    if _WORKER.get("key") != key:
        from posecli.readers import load_model

        _WORKER["key"], _WORKER["model"] = key, load_model(model_arg, dtype=dtype)
    return _WORKER["model"]


def _exit_with_parent(parent: int) -> None:
    """End this worker process, silently, when ``parent`` dies: the kernel's parent-death
    signal on Linux, and everywhere a thread that watches the parent process id."""
    import signal
    import threading
    import time

    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux
        pass
    if os.getppid() != parent:  # died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="posecli-parent-watch", daemon=True).start()


def _init_worker(model_arg: str, dtype: str, parent: int) -> None:
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _exit_with_parent(parent)
    # One thread per worker process, posecli's and BLAS's: N workers on N cores (the bits are
    # the same whatever the thread count).
    from posecli.kernels import parallel

    parallel.set_threads(1)
    _WORKER["limits"] = threadpool_limits(limits=1)
    _model_for(model_arg, dtype)


def _work(model_arg: str, dtype: str, task: Task, plan: OutputPlan) -> tuple:
    return _light(task), run_task(_model_for(model_arg, dtype), task, plan)


def _not_done(task: Task, why: str) -> PosecliError:
    where = f" (from {task.targets[0]})" if task.targets else ""
    return PosecliError(f"{task.name}: {why}; not done: this input{where} and every later one; "
                        "files written are whole: run again with --skip-existing to finish")


def _in_order(submit: Callable, tasks: Iterable[Task], window: int,
              wait: Callable) -> Iterator[tuple]:
    """Submit tasks with ``submit(task) -> future``, ``window`` at a time, and yield their
    results in input order, each waited for by ``wait(task, future)`` (which raises
    :class:`PosecliError` when its work is lost). On a stop, a failure or Ctrl-C, futures not
    started are cancelled and those in flight get ``SETTLE_SECONDS`` to finish writing."""
    pending: deque = deque()
    try:
        for task in tasks:
            pending.append((_light(task), submit(task)))
            if len(pending) >= window:
                task, future = pending[0]
                result = wait(task, future)
                pending.popleft()
                yield task, result
        while pending:
            task, future = pending[0]
            result = wait(task, future)
            pending.popleft()
            yield task, result
    finally:
        _settle([future for _, future in pending])


def _settle(futures: list) -> None:
    import time

    for future in reversed(futures):  # the later ones are the least likely to have started
        future.cancel()
    deadline = time.monotonic() + SETTLE_SECONDS
    for future in futures:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        try:
            future.result(timeout=left)
        except KeyboardInterrupt:  # a second Ctrl-C: stop waiting
            raise
        except BaseException:  # noqa: BLE001 - only letting work in flight finish (or cancelled)
            pass


# A pool of processes ----------------------------------------------------------------------
def run_processes(model_arg: str, dtype: str, tasks: Iterable[Task], plan: OutputPlan,
                  jobs: int) -> Iterator[tuple]:
    import multiprocessing
    from concurrent.futures import Future, ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context(),
                               initializer=_init_worker,
                               initargs=(model_arg, dtype, os.getpid()))

    workers: dict = {}  # pid -> process, kept to say how one ended

    def submit(task):
        try:
            future = pool.submit(_work, model_arg, dtype, _absolute(task), plan)
        except BrokenProcessPool as exc:  # a worker died since the last wait: the error is
            future = Future()  # told by the earliest task in flight, when it is waited for
            future.set_exception(exc)
            return future
        workers.update(getattr(pool, "_processes", None) or {})
        return future

    def wait(task, future):
        try:
            return future.result()[1]
        except BrokenProcessPool:
            raise _not_done(task, f"a worker process died ({_deaths(workers)})") from None

    try:
        yield from _in_order(submit, tasks, 2 * jobs, wait)
    finally:
        _stop_pool(pool)


def _deaths(workers: dict) -> str:
    """How the pool's dead worker ended, e.g. 'killed by SIGKILL' (the pool terminates the
    others with SIGTERM once one has died)."""
    import signal
    import time

    for _ in range(40):  # the pool's own thread may be reaping it at this very moment
        codes = [p.exitcode for p in workers.values() if p.exitcode not in (None, 0)]
        if codes:
            break
        time.sleep(0.05)
    else:
        return "ended abruptly"
    code = sorted(codes, key=lambda c: c == -signal.SIGTERM)[0]
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _stop_pool(pool) -> None:
    """Shut the pool down; workers still busy after the settling time are terminated."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.join(timeout=2.0)
        if process.is_alive():
            process.terminate()
            process.join(timeout=2.0)
            if process.is_alive():
                process.kill()
    pool.shutdown(wait=True)


# Dask ---------------------------------------------------------------------------------------
def run_dask(address: str, model_arg: str, dtype: str, tasks: Iterable[Task],
             plan: OutputPlan) -> Iterator[tuple]:
    try:
        from dask.distributed import Client
    except ImportError:
        raise PosecliError("--scheduler needs Dask: pip install 'posecli[dask]'") from None
    _quiet_dask_logs()
    try:
        client = Client(address, timeout="10s")
    except OSError as exc:
        raise PosecliError(f"--scheduler {address}: cannot reach the scheduler ({exc})") from None
    model_arg = absolute_model(model_arg)
    with client:
        workers = max(1, sum(client.nthreads().values()))

        def submit(task):
            return client.submit(_work, model_arg, dtype, _absolute(task), plan, pure=False)

        yield from _in_order(submit, tasks, 2 * workers, lambda t, f: _wait_dask(client, t, f))


def _quiet_dask_logs() -> None:
    """Dask's client logs its recoveries (a lost worker, a rescheduled task) on stderr; the run
    reports what matters in its own one line."""
    import logging

    names = [n for n in logging.root.manager.loggerDict if n.startswith(("distributed", "tornado"))]
    for name in ["distributed", "tornado", "asyncio", *names]:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _wait_dask(client, task: Task, future) -> tuple:
    """The result of one Dask future; a task whose workers keep dying, or a cluster with no
    worker left, ends the run."""
    import time

    from distributed import KilledWorker

    alone_since = None
    while True:
        try:
            return future.result(timeout=_POLL_SECONDS)[1]
        except KilledWorker:
            raise _not_done(task, "the Dask workers running it died, the scheduler gave up on "
                            "it (distributed.scheduler.allowed-failures)") from None
        except TimeoutError:
            pass
        except OSError as exc:  # the scheduler went away
            raise _not_done(task, f"lost the Dask scheduler ({exc})") from None
        if client.nthreads():
            alone_since = None
            continue
        alone_since = alone_since or time.monotonic()
        if time.monotonic() - alone_since > DASK_NO_WORKERS_SECONDS:
            raise _not_done(task, f"the Dask cluster has had no worker for "
                            f"{DASK_NO_WORKERS_SECONDS:.0f} s")
