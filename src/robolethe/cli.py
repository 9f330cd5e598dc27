"""The ``robolethe`` command line."""

from __future__ import annotations

import importlib

import click


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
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
    "robolethe.io.cli",
    "robolethe.server.cli",
    "robolethe.sim.cli",
]
# --- end of command modules ---

for _name in COMMAND_MODULES:
    for _command in importlib.import_module(_name).COMMANDS:
        cli.add_command(_command)


def main() -> None:
    cli()


if __name__ == "__main__":
    main()
