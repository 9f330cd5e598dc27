"""The ``robolethe`` command line."""

from __future__ import annotations

import errno
import functools
import importlib
import os
import sqlite3
import warnings
from collections.abc import Callable
from typing import IO, Any

import click

from robolethe.cli_util import describe_error, fail, refuse_outputs_over_inputs
from robolethe.errors import RoboletheError


class RoboletheGroup(click.Group):
    """The command group; ends a command that the system refuses (a file that cannot be
    written, a full disk, too little memory) with one ``error:`` line and exit status 2,
    like every error a command reports itself, instead of a traceback."""

    def make_context(self, info_name: str | None, args: list[str],
                     parent: click.Context | None = None, **extra: Any) -> click.Context:
        given = list(args)
        try:
            ctx = super().make_context(info_name, args, parent, **extra)
        except click.UsageError as err:
            raise _one_line(err) from None
        ctx.meta[_ARGV_KEY] = given
        return ctx

    def invoke(self, ctx: click.Context) -> Any:
        try:
            with warnings.catch_warnings():
                warnings.showwarning = _show_warning
                return super().invoke(ctx)
        except click.UsageError as err:
            raise _one_line(err) from None
        except click.ClickException as err:
            raise _OneLineError(err.format_message()) from None
        except OSError as err:
            if err.errno == errno.EPIPE:  # stdout closed early (`| head`): click handles it
                raise
            fail(err)
        except MemoryError as err:
            fail(f"not enough memory{': ' + str(err) if str(err) else ''}; "
                 "ask for less (smaller sizes or fewer frames)")
        except RoboletheError as err:
            fail(err)
        except sqlite3.Error as err:
            # The store names the file in its own errors; this is the last resort for one
            # that escaped it.
            files = _named_files(ctx)
            where = f"{', '.join(files)}: " if files else ""
            fail(f"{where}SQLite: {describe_error(err)} (the file may be damaged: "
                 f"robolethe check {files[0] if files else 'FILE'})")


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: IO[str] | None = None, line: str | None = None) -> None:
    """A warning while a command runs, as one ``warning: …`` line on stderr (Python's own
    form adds the warning's class, source file and line, which say nothing to a user)."""
    text = " ".join(str(message).split())
    click.echo(f"warning: {text}", err=True, file=file)


#: Where the group keeps the command line it was given (in ``ctx.meta``).
_ARGV_KEY = "robolethe.argv"

_NO_ARGS_IS_HELP: type[Exception] | tuple[()] = getattr(click.exceptions, "NoArgsIsHelpError", ())


class _OneLineError(click.ClickException):
    """A click error shown as one ``error: ...`` line on stderr (exit status 2)."""

    exit_code = 2

    def show(self, file: IO[Any] | None = None) -> None:
        click.echo(f"error: {self.format_message()}", err=True, file=file)


class _OneLineUsageError(click.UsageError):
    """A usage error shown as one ``error: ...`` line, then where the usage is explained.

    click's own form (``Usage: …``, ``Try …``, a blank line, ``Error: …``) is four lines
    that a script cannot tell from other output; every command's errors look alike instead.
    """

    def show(self, file: IO[Any] | None = None) -> None:
        click.echo(f"error: {self.format_message()}", err=True, file=file)
        if self.ctx is not None:
            click.echo(f"usage: {self.ctx.command_path} --help", err=True, file=file)


def _one_line(err: click.UsageError) -> click.UsageError:
    """The usage error as :class:`_OneLineUsageError`, control characters shown escaped (a
    newline in an argument click quotes would split the one line a script reads)."""
    if isinstance(err, (_OneLineUsageError, _NO_ARGS_IS_HELP)):
        return err  # a group without its subcommand shows its help (click 8.2+)
    text = err.format_message()
    clean = "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)
    return _OneLineUsageError(clean, ctx=err.ctx)


def _named_files(ctx: click.Context) -> list[str]:
    """The existing files among a command line's arguments (for an error that lost them)."""
    args = ctx.meta.get(_ARGV_KEY, [])
    return [a for a in args if isinstance(a, str) and not a.startswith("-")
            and os.path.isfile(a)]


def _guarded(callback: Callable[..., Any]) -> Callable[..., Any]:
    """The command's callback, first refusing outputs that would destroy an input."""

    @functools.wraps(callback)
    def run(*args: Any, **kwargs: Any) -> Any:
        refuse_outputs_over_inputs(click.get_current_context())
        return callback(*args, **kwargs)

    return run


def _guard_outputs(command: click.Command) -> None:
    if isinstance(command, click.Group):
        for sub in command.commands.values():
            _guard_outputs(sub)
    if command.callback is not None:
        command.callback = _guarded(command.callback)


@click.group("robolethe", cls=RoboletheGroup,
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="robolethe")
def cli() -> None:
    """robolethe: an episodic long-term memory for robots that forgets on purpose.

    A robot records far more than it can keep. robolethe filters snapshots online while
    they move from working memory into the long-term memory (LTM, one SQLite file), and
    forgets more offline while the robot is idle (`sleep`). Every decision is written to a
    ledger, so you can always ask why something is gone.
    """


# Commands live beside the code they drive; each module below exports `COMMANDS`.
# --- command modules (one line each) ---
COMMAND_MODULES = [
    "robolethe.cli_core",
    "robolethe.encoders.cli",
    "robolethe.eval.cli",
    "robolethe.fleet.cli",
    "robolethe.io.cli",
    "robolethe.judge.cli",
    "robolethe.ros.cli",
    "robolethe.server.cli",
    "robolethe.sim.cli",
    "robolethe.viewer.cli",
]
# --- end of command modules ---

for _name in COMMAND_MODULES:
    for _command in importlib.import_module(_name).COMMANDS:
        _guard_outputs(_command)
        cli.add_command(_command)


def main() -> None:
    cli(prog_name="robolethe")


if __name__ == "__main__":
    main()
