"""CLI: ``robolethe view`` (the memory viewer in the browser).

Starlette, uvicorn and the app are imported inside the command, so ``robolethe --help`` does
not load them.
"""

from __future__ import annotations

import errno
from pathlib import Path

import click

from robolethe.cli_util import fail
from robolethe.errors import RoboletheError
from robolethe.extras import require

#: The viewer's default address (loopback only).
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


@click.command("view")
@click.argument("memory", required=False, metavar="[LTM|EPISODE]",
                type=click.Path(path_type=Path))
@click.option("--connect", "name", metavar="NAME",
              help="View the memory a running `robolethe serve --memory NAME` keeps (its LTM "
                   "file is read alongside the server, refreshed as it grows).")
@click.option("--episode", type=click.Path(file_okay=False, exists=True, path_type=Path),
              help="The simulated episode folder an LTM was made from (default: the LTM's "
                   "folder, if it is one): enables 'where did I last see X?' and the map.")
@click.option("--host", default=DEFAULT_HOST, show_default=True,
              help="Address to bind. Anything but loopback needs --allow-remote and a token.")
@click.option("--port", default=DEFAULT_PORT, show_default=True, type=click.IntRange(0, 65535),
              help="TCP port; 0 picks a free one.")
@click.option("--allow-remote", is_flag=True,
              help="Allow binding a non-loopback address; the page then asks for the token "
                   "(sent in clear text: use a trusted network), and requests addressed to "
                   "the --host value, the --allow-host names and (bound to 0.0.0.0 or ::) "
                   "any IP address are answered besides loopback ones.")
@click.option("--allow-host", "allow_hosts", metavar="NAME", multiple=True,
              help="A further host name (or IP address) the page is reached by, e.g. the "
                   "robot's DNS name; repeatable. Needs --allow-remote and the token.")
@click.option("--token-file", type=click.Path(dir_okay=False, exists=True),
              help="File holding the token (default: $ROBOLETHE_TOKEN): for --connect, and "
                   "what remote browsers must give.")
@click.option("--registry", type=click.Path(file_okay=False),
              help="Name registry folder for --connect (default: $ROBOLETHE_REGISTRY or the "
                   "user's runtime folder).")
@click.option("--policy", metavar="P",
              help="A policy (preset or TOML) whose budgets the page draws against the bytes "
                   "held.")
@click.option("--live/--no-live", default=None,
              help="Reload when the file changes (default: on with --connect).")
@click.option("--open", "open_browser", is_flag=True,
              help="Also open the page in this machine's web browser.")
@click.option("-q", "--quiet", is_flag=True, help="Print only the URL (no request log).")
def view_cmd(memory: Path | None, name: str | None, episode: Path | None, host: str,
             port: int, allow_remote: bool, allow_hosts: tuple[str, ...], token_file: str | None,
             registry: str | None, policy: str | None, live: bool | None, open_browser: bool,
             quiet: bool) -> None:
    """Look into a memory in the browser: what was kept, what was forgotten, and why.

    Starts a local web app and prints its URL; Ctrl-C stops it. The memory is opened
    read-only. The page shows a zoomable timeline per entity (kept and forgotten snapshots
    coloured by mechanism, sleep runs, bytes held), the kept camera frames around the
    cursor, each snapshot's fields and, for a forgotten one, the ledger's reason. On a
    simulated episode it answers "where did I last see X?" and draws the robot's kept poses.

    It answers only requests addressed to its own names (the Host header), so that a web
    page cannot read the memory through DNS rebinding: by default localhost, 127.x.y.z and
    [::1], any port; others get 403 with no data. With --allow-remote (which needs the
    token) also the --host value, each --allow-host NAME, and any IP address when bound to
    0.0.0.0 or ::.

    Examples:

    \b
        robolethe view data/episodes/ep1             # an episode folder (raw.ltm)
        robolethe view robot.ltm --episode data/ep1 --port 8800
        robolethe view --connect Vision              # a memory being served
        robolethe view robot.ltm --host 0.0.0.0 --allow-remote    # needs the token
    """
    if (memory is None) == (name is None):
        fail("give either an LTM file or episode folder, or --connect NAME (one of them)")
    try:
        require(["viewer", "server"] if name is not None else "viewer", "robolethe view")
    except RoboletheError as err:
        fail(err)
    from robolethe.viewer.server import ViewerOptions, run_viewer

    options = ViewerOptions(memory=memory, connect=name, episode=episode, host=host,
                            port=port, allow_remote=allow_remote, allow_hosts=allow_hosts,
                            token_file=token_file,
                            registry=registry, live=live, quiet=quiet, policy=policy)
    try:
        prepared = options.prepare()
    except UnicodeDecodeError:
        fail(f"token file {token_file or '$ROBOLETHE_TOKEN_FILE'} is not UTF-8 text")
    except RoboletheError as err:
        fail(err)
    except OSError as err:
        if err.errno == errno.EADDRINUSE:
            fail(f"port {port} on {host} is in use (another viewer?): pick another with "
                 "--port, or --port 0 for a free one")
        fail(f"cannot listen on {host}:{port}: {err.strerror or err}")
    click.echo(prepared.banner())
    if open_browser:
        import webbrowser

        webbrowser.open(prepared.url)
    run_viewer(prepared)
    if not quiet:
        click.echo("viewer stopped", err=True)


COMMANDS = [view_cmd]

__all__ = ["COMMANDS", "view_cmd"]
