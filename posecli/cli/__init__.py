"""The ``posecli`` command line: click commands that parse, call, write and report."""

from posecli.cli import batch, fit, inspect, pose, render_sheet  # noqa: F401 - each registers a command
from posecli.cli.app import cli, main

__all__ = ["cli", "main"]
