"""The ``posecli`` command: parse, call, write, report. No maths here."""

from __future__ import annotations

import sys

import click

from posecli import __version__
from posecli.errors import PosecliError
from posecli.textdocs import printable

MESSAGE_CHARS = 500  # an error message longer than this is cut, with an ellipsis


def one_line(text: str, width: int | None = MESSAGE_CHARS) -> str:
    """``text`` safe to print as one line: newlines, control characters, ANSI escape sequences,
    bidirectional overrides and undecodable bytes escaped (``\\n``, ``\\x1b``), cut to
    ``width`` characters (None: no cut)."""
    if width is not None and len(text) > 4 * width:
        text = text[: 4 * width]
    text = printable(text)
    if width is not None and len(text) > width:
        text = text[: width - 3] + "..."
    return text


class InputError(click.ClickException):
    """Bad input: one line on stderr, exit status 1."""

    exit_code = 1

    def show(self, file=None) -> None:
        click.echo(f"posecli: error: {one_line(self.format_message())}", err=True, file=file)


def _usage_line(exc: click.UsageError) -> str:
    """A usage error as one line: the message, the command's usage and where to find help."""
    ctx = exc.ctx
    hint = ""
    if ctx is not None:
        pieces = " ".join(ctx.command.collect_usage_pieces(ctx))
        hint = f" (Usage: {ctx.command_path} {pieces}; see '{ctx.command_path} --help')"
    return f"posecli: error: {one_line(exc.format_message(), MESSAGE_CHARS - 100)}{hint}"


class Group(click.Group):
    """The ``posecli`` group: usage errors print as one line (exit 2), like input errors."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            click.echo(_usage_line(exc), err=True)
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("posecli: error: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


def _run(func):
    """Turn the project's errors (and OS errors on I/O) into one-line messages. A command
    that fails puts back every file it replaced (:func:`posecli.io.keep_replaced`); one that
    ends by an exit status of its own has settled its files itself."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from posecli.io import keep_replaced

        with keep_replaced() as keeper:
            try:
                return _one_line_errors(func, args, kwargs)
            except click.exceptions.Exit:
                keeper.release()
                raise

    return wrapper


def _one_line_errors(func, args, kwargs):
    """Call ``func``; the project's errors and OS errors become one-line input errors."""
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
    except MemoryError:  # the limits are set for this machine's memory: say so, briefly
        raise InputError("out of memory: the input asks for more than this machine has "
                         "(see the POSECLI_MAX_<NAME> bounds in posecli/limits.py)") from None


MODEL_HELP = "MODEL is a model file (.npz) or the name of a built-in model (see `posecli models`)."


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]})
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
    """Entry point (``argv`` defaults to ``sys.argv[1:]``).

    No Python warning reaches stderr (bad input is reported as one line by the checks, never
    as a warning), and a closed standard output (``>&-``) becomes the null device, so that
    nothing the program opens takes its descriptor and output meant for it is dropped
    quietly.
    """
    import os
    import warnings

    warnings.simplefilter("ignore")
    os.environ.setdefault("PYTHONWARNINGS", "ignore")  # worker processes too
    if sys.stdout is None:
        fd = os.open(os.devnull, os.O_WRONLY)  # the lowest free descriptor: 1
        sys.stdout = open(fd, "w", closefd=False) if fd == 1 else open(os.devnull, "w")
    cli.main(args=argv, prog_name="posecli")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
