"""Where a batch's tasks run: in this process, in a pool of processes, or on Dask.

Each executor turns tasks into (task without its arrays, result) pairs in input order,
keeping at most a few tasks in flight so memory stays bounded however many inputs.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from posecli.errors import PosecliError
from posecli.run.batch import Task, run_task
from posecli.run.outputs import OutputPlan

__all__ = ["run_dask", "run_processes", "run_serial"]


def _light(task: Task) -> Task:
    return Task(task.index, task.name, targets=task.targets, error=task.error)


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


def _init_worker(model_arg: str, dtype: str) -> None:
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    # One BLAS thread per worker process: N workers on N cores, not N times the BLAS pool.
    _WORKER["limits"] = threadpool_limits(limits=1)
    _model_for(model_arg, dtype)


def _work(model_arg: str, dtype: str, task: Task, plan: OutputPlan) -> tuple:
    return _light(task), run_task(_model_for(model_arg, dtype), task, plan)


def _in_order(submit, tasks: Iterable[Task], window: int) -> Iterator[tuple]:
    """Submit tasks with ``submit(task) -> handle`` (``handle()`` waits for the result),
    ``window`` at a time; on stop or Ctrl-C, wait for those in flight so no write is cut."""
    from collections import deque

    pending: deque = deque()
    try:
        for task in tasks:
            pending.append(submit(task))
            if len(pending) >= window:
                yield pending.popleft()()
        while pending:
            yield pending.popleft()()
    finally:
        for handle in pending:  # a stopped run: let work in flight finish writing
            try:
                handle()
            except BaseException:  # noqa: BLE001 - only draining
                pass


def run_processes(model_arg: str, dtype: str, tasks: Iterable[Task], plan: OutputPlan,
                  jobs: int) -> Iterator[tuple]:
    import multiprocessing

    with multiprocessing.get_context().Pool(jobs, initializer=_init_worker,
                                            initargs=(model_arg, dtype)) as pool:
        def submit(task):
            return pool.apply_async(_work, (model_arg, dtype, task, plan)).get

        yield from _in_order(submit, tasks, 2 * jobs)


def run_dask(address: str, model_arg: str, dtype: str, tasks: Iterable[Task],
             plan: OutputPlan) -> Iterator[tuple]:
    try:
        from dask.distributed import Client
    except ImportError:
        raise PosecliError("--scheduler needs Dask: pip install 'posecli[dask]'") from None
    try:
        client = Client(address, timeout="10s")
    except OSError as exc:
        raise PosecliError(f"--scheduler {address}: cannot reach the scheduler ({exc})") from None
    with client:
        workers = max(1, sum(client.nthreads().values()))

        def submit(task):
            return client.submit(_work, model_arg, dtype, task, plan, pure=False).result

        yield from _in_order(submit, tasks, 2 * workers)
