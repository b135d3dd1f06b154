"""The ``posecli`` command: parse, call, write, report. No maths here."""

from __future__ import annotations

import sys

import click

from posecli import __version__
from posecli.errors import PosecliError


class InputError(click.ClickException):
    """Bad input: one line on stderr, exit status 1."""

    exit_code = 1

    def show(self, file=None) -> None:
        click.echo(f"posecli: error: {self.format_message()}", err=True, file=file)


def _run(func):
    """Turn the project's errors (and OS errors on I/O) into one-line messages."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except PosecliError as exc:
            raise InputError(str(exc)) from None
        except BrokenPipeError:  # the reader went away (| head): stop quietly
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise SystemExit(1) from None
        except OSError as exc:
            name = f"{exc.filename}: " if exc.filename else ""
            raise InputError(f"{name}{exc.strerror or exc}") from None

    return wrapper


MODEL_HELP = "MODEL is a model file (.npz) or the name of a built-in model (see `posecli models`)."


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "-V", "--version", prog_name="posecli")
def cli() -> None:
    """Pose parametric body meshes (SMPL family, built-in bodies) from YAML pose specs.

    \b
    Examples:
      posecli models
      posecli info makehuman
      posecli pose makehuman configs/makehuman_wave.yaml -o wave.obj
      cat pose.yaml | posecli pose model.npz - -o - --format ply > posed.ply
      posecli batch model.npz poses/*.yaml -o 'out/{stem}.ply' --jobs 2
    """


def main(argv: list[str] | None = None) -> None:
    """Entry point (``argv`` defaults to ``sys.argv[1:]``)."""
    cli.main(args=argv, prog_name="posecli")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
