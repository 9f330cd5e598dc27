"""CLI: ``robolethe serve`` (one memory as a server) and ``robolethe names`` (the registry).

gRPC and the server are imported inside the commands, so ``robolethe --help`` does not load
them. The two defaults the options show are spelled out here for the same reason;
``tests/test_cli.py`` checks that they match the server's.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import click

from robolethe.cli_util import FiniteFloat, OutputPath, fail
from robolethe.errors import RoboletheError
from robolethe.extras import require

#: :data:`robolethe.server.memory_server.DEFAULT_HOST`.
DEFAULT_HOST = "127.0.0.1"
#: :data:`robolethe.server.auth.TOKEN_ENV`.
TOKEN_ENV = "ROBOLETHE_TOKEN"


@click.command("serve")
@click.option("--memory", "name", required=True, metavar="NAME",
              help="The memory's name, which clients connect to (e.g. Vision).")
@click.option("--ltm", required=True, type=OutputPath(dir_okay=False, suffix_room=8),
              help="The LTM file; created if missing, continued if it exists.")
@click.option("--policy", default="none", show_default=True,
              help="Forgetting policy: a preset (robolethe policy list) or a TOML file.")
@click.option("--capacity", default=100, show_default=True, type=click.IntRange(min=0),
              help="Working-memory capacity per entity, in snapshots.")
@click.option("--host", default=DEFAULT_HOST, show_default=True,
              help="Address to bind. Anything but loopback needs --allow-remote.")
@click.option("--port", default=0, type=click.IntRange(0, 65535),
              help="TCP port; 0 (default) picks a free one, published in the registry.")
@click.option("--allow-remote", is_flag=True,
              help="Allow binding a non-loopback address (the token crosses the network in "
                   "clear text: use a trusted network).")
@click.option("--token-file", type=click.Path(dir_okay=False, exists=True),
              help=f"File holding the token clients must send (default: ${TOKEN_ENV}).")
@click.option("--registry", type=click.Path(file_okay=False),
              help="Name registry folder (default: $ROBOLETHE_REGISTRY or the user's runtime "
                   "folder).")
@click.option("--grace", default=5.0, show_default=True, type=FiniteFloat(min=0),
              help="Seconds running calls may take to finish on shutdown.")
@click.option("--workers", default=16, show_default=True, type=click.IntRange(min=2),
              help="Threads serving calls (each open subscription holds one).")
@click.option("-v", "--verbose", is_flag=True, help="Log every start and stop step.")
def serve_cmd(name: str, ltm: str, policy: str, capacity: int, host: str, port: int,
              allow_remote: bool, token_file: str | None, registry: str | None, grace: float,
              workers: int, verbose: bool) -> None:
    """Serve one memory over gRPC until SIGTERM or Ctrl-C.

    The server registers NAME in the name registry, so clients connect by name (robolethe
    names lists the served names).

    \b
    Example:
      export ROBOLETHE_TOKEN=$(python -c 'import secrets; print(secrets.token_urlsafe(32))')
      robolethe serve --memory Vision --ltm vision.ltm --policy table1-6 &
      robolethe names
      python -c 'import robolethe; print(robolethe.connect("Vision").entities())'

    On SIGTERM or SIGINT it unregisters, stops accepting calls, lets running ones finish,
    and flushes working memory through the policy into the LTM. Started again on the same
    file, it continues that LTM.
    """
    require("server", "robolethe serve")
    from robolethe.memory import Memory
    from robolethe.policy import Policy
    from robolethe.server.auth import check_server_token, load_token
    from robolethe.server.memory_server import MemoryServer
    from robolethe.server.registry import Registry

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        loaded = Policy.load(policy)  # every cheap check before the LTM is opened
        token = check_server_token(load_token(token_file=token_file))
        if not Path(ltm).parent.is_dir():
            fail(f"folder {Path(ltm).parent} does not exist")
        memory = Memory(ltm, policy=loaded, capacity=capacity)
    except UnicodeDecodeError:
        fail(f"token file {token_file or '$ROBOLETHE_TOKEN_FILE'} is not UTF-8 text")
    except RoboletheError as err:
        fail(err)
    try:
        server = MemoryServer(name, memory, token, host=host, port=port,
                              registry=Registry(registry), allow_remote=allow_remote,
                              max_workers=workers)
        address = server.start()
    except RoboletheError as err:
        memory.close()
        fail(err)
    click.echo(f"serving memory {name} ({ltm}, policy {memory.policy.name}) at {address}; "
               f"registry {server.registry.folder if server.registry else '-'}", err=True)
    server.serve_forever(grace=grace)
    click.echo(f"stopped memory {name}; working memory flushed into {ltm}", err=True)


@click.command("names")
@click.option("--registry", type=click.Path(file_okay=False),
              help="Name registry folder (default: $ROBOLETHE_REGISTRY or the user's runtime "
                   "folder).")
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def names_cmd(registry: str | None, as_json: bool) -> None:
    """List the memory servers in the name registry (entries of dead servers are removed)."""
    require("server", "robolethe names")
    from robolethe.server.registry import Registry

    try:
        reg = Registry(registry)
        entries = reg.entries(prune=True)
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps([e.__dict__ for e in entries], indent=2))
        return
    if not entries:
        click.echo(f"no memory servers registered in {reg.folder}")
        return
    width = max(len(e.name) for e in entries)
    for e in entries:
        state = {True: "alive", False: "dead", None: "remote"}[e.alive()]
        click.echo(f"{e.name:<{width}}  {e.address:<21}  pid {e.pid:<7} {state:<6}  "
                   f"policy {e.policy}  {e.ltm}")


COMMANDS = [serve_cmd, names_cmd]

__all__ = ["COMMANDS", "names_cmd", "serve_cmd"]
