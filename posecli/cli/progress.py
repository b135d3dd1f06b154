"""Progress bars on a terminal for the stages of ``posecli pose`` (and ``fit``'s outputs)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator

import click

__all__ = ["DELAY", "stage_bars"]

DELAY = 1.0  # seconds a run takes before its bars show: quick runs print nothing


class _Bars:
    """A click progress bar per stage, on stderr, once the run has taken :data:`DELAY`."""

    def __init__(self, command: str) -> None:
        self.command, self.started = command, time.monotonic()

    @contextlib.contextmanager
    def __call__(self, stage: str, total: int):
        state = {"bar": None, "done": 0}

        def advance(steps: int) -> None:
            state["done"] += steps
            if state["bar"] is None and time.monotonic() - self.started >= DELAY:
                state["bar"] = click.progressbar(length=max(total, 1), file=sys.stderr,
                                                 label=f"posecli {self.command}: {stage}")
                state["bar"].__enter__()
                state["bar"].update(state["done"] - steps)
            if state["bar"] is not None:
                state["bar"].update(steps)

        try:
            yield advance
        finally:
            if state["bar"] is not None:
                state["bar"].__exit__(None, None, None)


@contextlib.contextmanager
def stage_bars(command: str, enabled: bool = True) -> Iterator[None]:
    """Within the block, show the slow stages' progress when stderr is a terminal."""
    from posecli.progress import listening

    if not (enabled and sys.stderr.isatty()):
        yield
        return
    with listening(_Bars(command)):
        yield
