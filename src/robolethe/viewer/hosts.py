"""Which ``Host`` headers the viewer answers: the defence against DNS rebinding.

A web page from ``evil.example.com`` can make its browser's name for that site resolve to
127.0.0.1 and then read ``http://evil.example.com:8765/api/...`` as its own origin: the
browser connects to the viewer on this machine, but the request still says
``Host: evil.example.com``. :class:`HostCheck` answers every request (every route, the page,
its assets, WebSocket handshakes) whose ``Host`` is not one of the viewer's own names with
403 and a one-line text body, before anything reads the memory.

The names (:class:`HostPolicy`), compared case-insensitively, with any port or none:

* always the loopback names: ``localhost``, any ``127.x.y.z`` in dotted-decimal form, and
  ``[::1]`` (any spelling of it);
* with ``--allow-remote`` (which requires the token) also the bound address (``--host``, a
  name or an address), every name given with ``--allow-host``, and, when bound to every
  interface (``0.0.0.0``, ``::``), every IP literal: a rebinding page's ``Host`` is always
  its own DNS name, never an address, and the token guards those requests anyway.

The port is not compared: a tunnel (``ssh -L 9000:127.0.0.1:8765``) or a proxy makes the
browser send its own port, and a rebinding page can choose the viewer's port, so the name
is what tells the two apart. Refused as malformed: a missing or repeated ``Host`` (every
browser sends exactly one; HTTP/1.0 clients that send none are refused too, since a missing
name cannot be told from a forged one), non-ASCII, userinfo (``a@127.0.0.1``), a trailing
dot, shortened or zero-padded addresses (``127.1``, ``127.0.0.01``), IPv6 zones, an empty
or out-of-range port, and anything over 300 characters.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Iterable
from dataclasses import dataclass

from starlette.types import ASGIApp, Receive, Scope, Send

#: Longest ``Host`` value looked at (a DNS name is at most 253 characters, plus a port).
MAX_HOST_CHARS = 300
#: The body of a refusal (no memory data, no echo of the request).
REFUSAL = ("refused: this viewer answers only requests addressed to its own names (the Host "
           "header): localhost, 127.0.0.1 or [::1]; for other names see "
           "`robolethe view --help` (--allow-remote, --allow-host)\n")

_NAME = re.compile(r"[a-z0-9](?:[a-z0-9-]{0,61}[a-z0-9])?(?:\.[a-z0-9](?:[a-z0-9-]{0,61}"
                   r"[a-z0-9])?)*")
_DOTTED = re.compile(r"[0-9]+(?:\.[0-9]+){3}")
_HOST = re.compile(r"(?P<host>[a-z0-9.-]+|\[(?P<v6>[0-9a-f:.]+)\])(?::(?P<port>[0-9]{1,5}))?")
_WILDCARD = ("0.0.0.0", "::", "[::]", "")

Address = ipaddress.IPv4Address | ipaddress.IPv6Address


def parse_host(value: str) -> str | Address | None:
    """The name or address a ``Host`` value (``name[:port]``, ``[v6][:port]``) names, the
    name lower-cased; ``None`` if it is malformed (see the module's list)."""
    if len(value) > MAX_HOST_CHARS or not value.isascii():
        return None
    m = _HOST.fullmatch(value.lower())
    if m is None:
        return None
    port = m.group("port")
    if port is not None and not 0 < int(port) <= 65535:
        return None
    if m.group("v6") is not None:
        try:
            return ipaddress.IPv6Address(m.group("v6"))
        except ValueError:
            return None
    host = m.group("host")
    if _DOTTED.fullmatch(host):
        try:
            return ipaddress.IPv4Address(host)  # refuses zero-padded parts
        except ValueError:
            return None
    if len(host) > 253 or not _NAME.fullmatch(host) or host.replace(".", "").isdigit():
        return None  # not a DNS name: a trailing dot, '..', '127.1', ...
    return host


def _host_or_address(text: str) -> str | Address | None:
    """:func:`parse_host` of a name or address as given on the command line (an IPv6
    address with or without brackets, no port)."""
    text = text.strip()
    if ":" not in text:
        return parse_host(text)
    if "%" in text:
        return None
    try:
        return ipaddress.IPv6Address(text.removeprefix("[").removesuffix("]"))
    except ValueError:
        return None


@dataclass(frozen=True)
class HostPolicy:
    """The ``Host`` names a viewer answers besides the loopback ones.

    Args:
        names: further DNS names (lower case).
        addresses: further IP addresses.
        any_address: answer every IP literal (the viewer is bound to every interface).
    """

    names: frozenset[str] = frozenset()
    addresses: frozenset[Address] = frozenset()
    any_address: bool = False

    @classmethod
    def remote(cls, bind: str, bound: str | None = None,
               extra: Iterable[str] = ()) -> HostPolicy:
        """The names of a viewer bound to ``bind`` (the ``--host`` value; its socket's
        address ``bound``, if known) and also reached by the names or addresses ``extra``.

        Raises:
            ValueError: an ``extra`` entry is neither a DNS name nor an IP address.
        """
        names: set[str] = set()
        addresses: set[Address] = set()
        wildcard = bind.strip() in _WILDCARD
        for item in extra:
            got = _host_or_address(item)
            if got is None:
                raise ValueError(f"{item[:100]!r} is not a host name or IP address")
            if isinstance(got, str):
                names.add(got)
            else:
                addresses.add(got)
        if not wildcard:
            got = _host_or_address(bind)  # None: an address with a zone, kept as bound
            if isinstance(got, str):
                names.add(got)
            if bound is not None:
                addresses.add(ipaddress.ip_address(bound.split("%")[0]))
        return cls(frozenset(names), frozenset(addresses), wildcard)

    def allows(self, value: str) -> bool:
        """Whether a request whose ``Host`` header is ``value`` is answered."""
        got = parse_host(value)
        if got is None:
            return False
        if isinstance(got, str):
            return got == "localhost" or got in self.names
        return got.is_loopback or self.any_address or got in self.addresses

    def describe(self) -> str:
        """The accepted names, for the banner."""
        extra = sorted(self.names) + sorted(
            f"[{a}]" if a.version == 6 else str(a) for a in self.addresses)
        if self.any_address:
            extra.append("any IP address")
        return ", ".join(["loopback", *extra])


#: Loopback names only: the viewer's default.
LOOPBACK = HostPolicy()


class HostCheck:
    """ASGI middleware: requests (HTTP and WebSocket) with exactly one ``Host`` header that
    ``policy`` allows go on to ``app``; every other one is answered 403 with
    :data:`REFUSAL` (a WebSocket handshake: closed, which the server sends as 403)."""

    def __init__(self, app: ASGIApp, policy: HostPolicy = LOOPBACK) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        hosts = [v for k, v in scope.get("headers", ()) if k.lower() == b"host"]
        if len(hosts) == 1 and self.policy.allows(hosts[0].decode("latin-1")):
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        body = REFUSAL.encode()
        await send({"type": "http.response.start", "status": 403, "headers": [
            (b"content-type", b"text/plain; charset=utf-8"),
            (b"content-length", str(len(body)).encode()),
            (b"x-content-type-options", b"nosniff"),
            (b"cache-control", b"no-store")]})
        await send({"type": "http.response.body", "body": body})


__all__ = ["LOOPBACK", "HostCheck", "HostPolicy", "parse_host"]
