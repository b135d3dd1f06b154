"""Progress bars on a terminal: ``batch``'s inputs, ``fit``'s frames, ``pose``'s slow stages."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator

import click

__all__ = ["DELAY", "DelayedBar", "stage_bars"]

DELAY = 1.0  # seconds a run takes before its bars show: quick runs print nothing


class DelayedBar:
    """A click progress bar on stderr, shown once ``started`` (a ``time.monotonic()``; now by
    default) is :data:`DELAY` old, and only when stderr is a terminal."""

    def __init__(self, label: str, total: int, *, started: float | None = None,
                 enabled: bool = True) -> None:
        self.label, self.total, self.bar = label, max(total, 1), None
        self.started = time.monotonic() if started is None else started
        self.enabled = enabled and sys.stderr.isatty()

    def __enter__(self):
        return self

    def show(self, done: int) -> None:
        """``done`` of the total are done."""
        if not self.enabled:
            return
        if self.bar is None and time.monotonic() - self.started >= DELAY:
            self.bar = click.progressbar(length=self.total, label=self.label, file=sys.stderr)
            self.bar.__enter__()
        if self.bar is not None:
            self.bar.update(min(done, self.total) - self.bar.pos)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)


class _Bars:
    """A bar per stage of a run (a listener of :mod:`posecli.progress`), timed from the run's
    start."""

    def __init__(self, command: str) -> None:
        self.command, self.started = command, time.monotonic()

    @contextlib.contextmanager
    def __call__(self, stage: str, total: int):
        done = [0]
        with DelayedBar(f"posecli {self.command}: {stage}", total,
                        started=self.started) as bar:

            def advance(steps: int) -> None:
                done[0] += steps
                bar.show(done[0])

            yield advance


@contextlib.contextmanager
def stage_bars(command: str, enabled: bool = True) -> Iterator[None]:
    """Within the block, show the slow stages' progress when stderr is a terminal."""
    from posecli.progress import listening

    if not (enabled and sys.stderr.isatty()):
        yield
        return
    with listening(_Bars(command)):
        yield
