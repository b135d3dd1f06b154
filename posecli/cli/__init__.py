"""The ``posecli`` command line: click commands that parse, call, write and report."""

from posecli.cli import batch, inspect, pose  # noqa: F401 - each module registers its command
from posecli.cli.app import cli, main

__all__ = ["cli", "main"]
