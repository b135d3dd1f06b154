"""The one exception type posecli raises for bad input."""

from __future__ import annotations


class PosecliError(ValueError):
    """Bad input: the message is one line naming the file, the key, what was expected and what
    was found. The CLI prints it as ``posecli: error: <message>`` and exits with status 1."""


def where(source: str | None, key: str | None = None) -> str:
    """Prefix ``"file: key: "`` for a message (either part may be missing)."""
    parts = [p for p in (source, key) if p]
    return "".join(f"{p}: " for p in parts)
