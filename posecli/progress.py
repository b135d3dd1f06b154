"""Progress of the slow stages of a run (contacts, rendering, encoding, meshes), for a listener
to show (the command line's progress bar). Without a listener (the Python API) a stage costs
one check; with one, a step costs a call.

A listener is a callable ``(stage, total)`` returning a context manager that yields
``advance(steps)``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

__all__ = ["counted", "listening"]

T = TypeVar("T")
_LISTENERS: list[Callable] = []


@contextlib.contextmanager
def listening(listener: Callable) -> Iterator[None]:
    """Report the stages run within the block to ``listener``."""
    _LISTENERS.append(listener)
    try:
        yield
    finally:
        _LISTENERS.remove(listener)


def counted(items: Iterable[T], stage: str, total: int) -> Iterator[T]:
    """``items`` as they are, each one reported as a step of ``stage`` (of ``total``)."""
    if not _LISTENERS:
        yield from items
        return
    with _LISTENERS[-1](stage, total) as advance:
        for item in items:
            yield item
            advance(1)
