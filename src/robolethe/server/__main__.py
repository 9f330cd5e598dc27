"""``python -m robolethe.server serve|names …``: the server commands without the full CLI."""

from __future__ import annotations

import click

from robolethe.server.cli import COMMANDS


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """robolethe memory servers."""


for _command in COMMANDS:
    main.add_command(_command)

if __name__ == "__main__":
    main()
