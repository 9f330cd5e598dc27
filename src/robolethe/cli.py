"""The ``robolethe`` command line."""

from __future__ import annotations

import errno
import importlib
from typing import Any

import click

from robolethe.cli_util import fail


class RoboletheGroup(click.Group):
    """The command group; ends a command that the system refuses (a file that cannot be
    written, a full disk, too little memory) with one ``error:`` line and exit status 2,
    like every error a command reports itself, instead of a traceback."""

    def make_context(self, info_name: str | None, args: list[str],
                     parent: click.Context | None = None, **extra: Any) -> click.Context:
        try:
            return super().make_context(info_name, args, parent, **extra)
        except click.UsageError as err:
            raise _one_line(err) from None

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as err:
            # click quotes the offending argument as given: a newline in it would split the
            # one `Error:` line a script reads (`robolethe info nope $'\n'`)
            raise _one_line(err) from None
        except OSError as err:
            if err.errno == errno.EPIPE:  # stdout closed early (`| head`): click handles it
                raise
            fail(err)
        except MemoryError as err:
            fail(f"not enough memory{': ' + str(err) if str(err) else ''}; "
                 "ask for less (smaller sizes or fewer frames)")


def _one_line(err: click.UsageError) -> click.UsageError:
    """The same usage error with control characters of its message shown escaped."""
    text = err.format_message()
    clean = "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)
    return err if clean == text else click.UsageError(clean, ctx=err.ctx)


@click.group(cls=RoboletheGroup, context_settings={"help_option_names": ["-h", "--help"]})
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
    "robolethe.io.recording_cli",
    "robolethe.server.cli",
    "robolethe.sim.cli",
    "robolethe.viewer.cli",
]
# --- end of command modules ---

for _name in COMMAND_MODULES:
    for _command in importlib.import_module(_name).COMMANDS:
        cli.add_command(_command)


def main() -> None:
    cli()


if __name__ == "__main__":
    main()
