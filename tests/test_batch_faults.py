"""Batches that meet faults: a worker killed, the parent killed, Ctrl-C, a Dask worker lost.

Each runs ``posecli batch`` as a real subprocess and sends the signal mid-run; the timeouts are
generous bounds (a hang fails the test), not speed measurements.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from posecli.run import executors

ROOT = Path(__file__).resolve().parent.parent
FRAMES = 1500
pytestmark = pytest.mark.skipif(not Path("/proc/self/task").is_dir(),
                                reason="finds worker processes through /proc")


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def motion(tmp_path_factory):
    folder = tmp_path_factory.mktemp("faults")
    rng = np.random.default_rng(0)
    np.savez(folder / "m.npz", poses=rng.normal(scale=0.3, size=(FRAMES, 72)),
             trans=rng.normal(scale=0.1, size=(FRAMES, 3)), mocap_framerate=np.array(30.0))
    return folder / "m.npz"


def _argv(motion, out, *extra):
    return [sys.executable, "-m", "posecli", "batch", "tiny", str(motion), "-o",
            str(out / "f_{frame:05d}.ply"), "-q", *extra]


@pytest.fixture(scope="module")
def complete(motion, tmp_path_factory):
    """The files of an uninterrupted run."""
    out = tmp_path_factory.mktemp("complete")
    done = subprocess.run(_argv(motion, out), env=_env(), capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return {p.name: p.read_bytes() for p in out.iterdir()}


def _children(pid):
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(argv, stderr=subprocess.PIPE):
    return subprocess.Popen(argv, env=_env(), stdout=subprocess.DEVNULL, stderr=stderr)


def _wait_for_files(proc, out, count, workers=2):
    """Wait until the run has written ``count`` files and has its pool -> the worker pids."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        pids = [p for p in _children(proc.pid) if _alive(p)]
        if len(pids) >= workers and len(list(out.glob("f_*.ply"))) >= count:
            return pids
        assert proc.poll() is None, "the run ended before the signal"
        time.sleep(0.02)
    raise AssertionError("the run did not start")


def _resume_and_compare(motion, out, complete):
    done = subprocess.run(_argv(motion, out, "--skip-existing"), env=_env(),
                          capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr
    files = {p.name: p.read_bytes() for p in out.iterdir()}
    assert sorted(files) == sorted(complete)  # no .part left either
    assert [n for n in files if files[n] != complete[n]] == []


def test_a_killed_worker_ends_the_run_with_one_line(motion, complete, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    proc = _start(_argv(motion, out, "--jobs", "2"))
    workers = _wait_for_files(proc, out, 50)
    os.kill(workers[0], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=60)
    lines = stderr.decode().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, stderr
    assert lines[0].startswith("posecli: error: ") and "worker process died" in lines[0]
    assert "killed by SIGKILL" in lines[0] and "--skip-existing" in lines[0]
    assert len(list(out.glob("f_*.ply"))) < FRAMES
    assert not any(_alive(p) for p in workers)
    _resume_and_compare(motion, out, complete)


def test_workers_of_a_killed_parent_exit_quietly(motion, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with open(tmp_path / "stderr", "wb") as err:
        proc = _start(_argv(motion, out, "--jobs", "2"), stderr=err)
        workers = _wait_for_files(proc, out, 50)
        proc.kill()
        proc.wait(timeout=60)
        deadline = time.monotonic() + 30
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
    assert not any(_alive(p) for p in workers)
    assert (tmp_path / "stderr").read_bytes() == b""  # no BrokenPipeError traceback


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_ctrl_c_ends_a_batch_with_status_130_and_whole_files(motion, complete, tmp_path, jobs):
    out = tmp_path / "out"
    out.mkdir()
    proc = _start(_argv(motion, out, "--jobs", jobs))
    workers = _wait_for_files(proc, out, 50, workers=int(jobs) if jobs != "1" else 0)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    lines = stderr.decode().splitlines()
    assert proc.returncode == 130 and len(lines) == 1, stderr
    assert lines[0].startswith("posecli: interrupted: ") and "--skip-existing" in lines[0]
    written = sorted(out.iterdir())
    assert len(written) < FRAMES
    assert all(p.read_bytes() == complete[p.name] for p in written)  # whole, no .part
    assert not any(_alive(p) for p in workers)
    _resume_and_compare(motion, out, complete)


@pytest.fixture(scope="module")
def cluster():
    """Two Dask workers (with nannies, which restart a worker that dies); a task may see one
    worker die under it and still be rescheduled, not two."""
    distributed = pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        yield cluster, client


def test_a_lost_dask_worker_is_replaced_and_the_run_completes(motion, complete, tmp_path,
                                                              cluster):
    cluster, client = cluster
    out = tmp_path / "out"
    out.mkdir()
    pids = list(client.run(os.getpid).values())
    proc = _start(_argv(motion, out, "--scheduler", cluster.scheduler_address))
    _wait_for_files(proc, out, 50, workers=0)
    os.kill(pids[0], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    # SIGKILL cannot be held off: the killed worker may leave the temporary file it was writing
    # (named with its pid), which a resume removes as abandoned; every output is whole.
    parts = sorted(p.name for p in out.iterdir() if p.name.endswith(".part"))
    assert all(f"-{pids[0]}-" in name for name in parts), parts
    files = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.endswith(".part")}
    assert sorted(files) == sorted(complete)
    assert [n for n in files if files[n] != complete[n]] == []
    if parts:
        _resume_and_compare(motion, out, complete)


def test_a_task_that_kills_every_dask_worker_ends_the_run_with_one_line(motion, tmp_path,
                                                                        cluster):
    import distributed

    cluster, client = cluster

    class Poison(distributed.WorkerPlugin):
        """Makes the second input's task kill whichever worker runs it (restarted ones too)."""

        def setup(self, worker):
            from posecli.run import executors as remote

            real = remote._work

            def work(model_arg, dtype, task, plan):
                if task.index == 1:
                    os.kill(os.getpid(), signal.SIGKILL)
                return real(model_arg, dtype, task, plan)

            remote._work = work

    out = tmp_path / "out"
    out.mkdir()
    argv = _argv(motion, out).copy()
    argv[5:5] = [str(motion)]  # a second input
    argv[argv.index("-o") + 1] = str(out / "f_{index}_{frame:05d}.ply")
    client.register_plugin(Poison(), name="poison")
    try:
        done = subprocess.run(argv + ["--scheduler", cluster.scheduler_address], env=_env(),
                              capture_output=True, timeout=120)
    finally:
        client.unregister_worker_plugin("poison")
    lines = done.stderr.decode().splitlines()
    assert done.returncode == 1 and len(lines) == 1, done.stderr
    assert lines[0].startswith(f"posecli: error: {motion}: the Dask workers running it died")
    assert "--skip-existing" in lines[0]
    assert len(list(out.glob("f_0_*.ply"))) == FRAMES  # the first input is done


# The waiting rules, on stand-in futures -----------------------------------------------------
class _Future:
    def __init__(self, result=None, error=None, delay=0.0):
        self.value, self.error, self.delay, self.cancelled, self.waited = result, error, delay, \
            False, 0

    def cancel(self):
        self.cancelled = True
        return False

    def result(self, timeout=None):
        self.waited += 1
        if self.delay:
            time.sleep(min(self.delay, timeout or self.delay))
        if self.error:
            raise self.error
        return self.value


def _tasks(n):
    from posecli.run.batch import Task

    return [Task(k, f"in{k}", targets=(f"out{k}.ply",)) for k in range(n)]


def test_results_come_in_input_order_with_a_bounded_window():
    submitted = []

    def submit(task):
        submitted.append(task.index)
        return _Future(result=(None, (1, 1, None)))

    results = executors._in_order(submit, iter(_tasks(10)), 3, lambda t, f: f.result()[1])
    first = next(results)
    assert first[0].index == 0 and submitted == [0, 1, 2]
    assert [t.index for t, _ in results] == list(range(1, 10))


def test_a_stop_cancels_what_waits_and_bounds_the_wait_for_work_in_flight(monkeypatch):
    monkeypatch.setattr(executors, "SETTLE_SECONDS", 0.2)
    futures = [_Future(result=(None, (1, 1, None)))] + [_Future(delay=5.0) for _ in range(3)]
    it = iter(futures)
    results = executors._in_order(lambda task: next(it), iter(_tasks(4)), 4,
                                  lambda t, f: f.result()[1])
    next(results)
    started = time.monotonic()
    results.close()
    assert all(f.cancelled for f in futures[1:])
    assert time.monotonic() - started < 4.0  # did not wait out the 5 s tasks


def test_lost_work_is_one_error_naming_the_first_task_not_done():
    def wait(task, future):
        raise executors._not_done(task, "a worker process died (killed by SIGKILL)")

    results = executors._in_order(lambda task: _Future(), iter(_tasks(5)), 2, wait)
    with pytest.raises(executors.PosecliError) as info:
        list(results)
    message = str(info.value)
    assert message.startswith("in0: a worker process died (killed by SIGKILL); not done: this "
                              "input (from out0.ply) and every later one")
    assert "\n" not in message


def test_relative_model_paths_become_absolute_and_builtin_names_stay(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "body.npz").write_bytes(b"")
    assert executors.absolute_model("body.npz") == str(tmp_path / "body.npz")
    assert executors.absolute_model("missing.npz") == str(tmp_path / "missing.npz")
    assert executors.absolute_model("tiny") == "tiny"
    from posecli.run.batch import Task

    task = executors._absolute(Task(0, "x", targets=("rel/a.ply", str(tmp_path / "b.ply"))))
    assert task.targets == (str(tmp_path / "rel" / "a.ply"), str(tmp_path / "b.ply"))


def test_a_pool_that_breaks_between_waits_names_the_first_task_not_done(monkeypatch):
    # a worker dies while the window is being filled: the pool's own submit then refuses new
    # work (BrokenProcessPool), which must end as the one-line error of the earliest task in
    # flight, not as a traceback from the submit
    import concurrent.futures
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    class Broken:
        def __init__(self, *args, **kwargs):
            self.submitted = 0
            self._processes = {}

        def submit(self, *args):
            self.submitted += 1
            if self.submitted > 2:
                raise BrokenProcessPool("A child process terminated abruptly, the process pool "
                                        "is not usable anymore")
            future = Future()
            future.set_exception(BrokenProcessPool("A process in the process pool was "
                                                   "terminated abruptly"))
            return future

        def shutdown(self, **kwargs):
            pass

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", Broken)
    monkeypatch.setattr(executors, "_deaths", lambda workers: "killed by SIGKILL")
    with pytest.raises(executors.PosecliError) as info:
        list(executors.run_processes("tiny", "float32", iter(_tasks(6)), None, 2))
    assert str(info.value).startswith("in0: a worker process died (killed by SIGKILL); not "
                                      "done: this input (from out0.ply) and every later one")
