"""The viewer answers only requests addressed to its own names (issue 28, item 7).

A real ``robolethe view`` runs in a subprocess on 127.0.0.1 at a free port; requests are
written byte by byte on a TCP socket (so that any ``Host`` value, none, or two can be sent)
and the answers parsed by :mod:`http.client`. Every route is asked, with a list of hostile
and borderline ``Host`` values and with hypothesis' own; whatever is refused must carry no
memory data, and what a browser on this machine sends is still answered. A remote viewer
(``--allow-remote --allow-host NAME``, still bound to 127.0.0.1) answers its configured name
with the token and still refuses other names. All traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import http.client
import ipaddress
import os
import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from robolethe import Memory  # noqa: E402
from robolethe.cli import cli  # noqa: E402
from robolethe.viewer.hosts import REFUSAL, HostPolicy  # noqa: E402

HEAD = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"
FRAME_NS = 100_000_000
#: In the LTM's file name, so in every answer that describes the memory.
MARKER = "ltm-marker-7c1e"
TOKEN = "host-check-test-token-0123456789"

#: Every route, with parameters that a viewer of the test memory answers, and the status it
#: answers with when the Host is one of its names.
ROUTES = [
    ("/", 200),
    ("/static/app.js", 200),
    ("/api/summary", 200),
    ("/api/timeline?bins=10", 200),
    (f"/api/pick?entity={HEAD}&t=0", 200),
    (f"/api/snapshot?entity={HEAD}&t=0", 200),
    (f"/api/image?entity={HEAD}&t=0", 200),
    (f"/api/image?entity={HEAD}&t={FRAME_NS}&size=thumb", 200),
    (f"/api/frames?entity={HEAD}&t=0&n=3", 200),
    ("/api/asof?t=0", 200),
    ("/api/where?object=red_cup", 404),  # not a simulated episode: a JSON error
    ("/api/map", 200),
    ("/api/no-such-route", 404),
]

#: Host values a browser on this machine (or a tunnel to it) sends: answered.
ALLOWED = ["localhost", "LOCALHOST", "LocalHost:8765", "localhost:{port}", "localhost:9000",
           "127.0.0.1", "127.0.0.1:{port}", "127.1.2.3:1", "127.255.255.254:65535", "[::1]",
           "[::1]:{port}", "[0:0:0:0:0:0:0:1]:{port}", "[::0.0.0.1]", " localhost:{port}\t"]

#: Host values that are not the viewer's names, or not well-formed: refused.
REFUSED = [
    "evil.example.com", "evil.example.com:{port}", "127.0.0.1.evil.com", "localhost.evil",
    "evil-localhost", "localhost.evil.com:{port}", "sub.localhost", "localhost.", "127.0.0.1.",
    "[::1].", "127.1", "127.0.1", "127.0.0.01", "0177.0.0.1", "2130706433", "0x7f000001",
    "0x7f.0.0.1", "127.0.0.256", "128.0.0.1", "0.0.0.0", "10.0.0.5", "[::]",
    "[::ffff:127.0.0.1]", "[::1%25lo]", "[::1%lo]", "::1", "[::1", "::1]", "[[::1]]",
    "a@127.0.0.1", "a@localhost:{port}", "127.0.0.1@evil.com", "user:pw@localhost",
    "localhost:", "localhost:0", "localhost:65536", "localhost:99999999", "localhost:-1",
    "localhost:{port}:{port}", "localhost:+80", "localhost: 80", ":{port}", "", " ",
    "*", "localhost/evil", "localhost?x", "localhost#x", "localhost\\evil", "localhost,evil",
    "localhost evil", "localhost;evil", "http://localhost", "//localhost", "testserver",
    "lоcalhost", "ｌｏｃａｌｈｏｓｔ", "localhost\u200b", "xn--lcalhost-9wg", "١٢٧.0.0.1",
    "l" * 5000, "a." * 150 + "localhost", "localhost:" + "9" * 400,
]


# --- the server -------------------------------------------------------------------------


def make_memory(folder: Path) -> Path:
    """A small LTM: camera frames and robot poses."""
    ltm = folder / f"{MARKER}.ltm"
    rng = np.random.default_rng(1)
    with Memory(ltm, policy="none", capacity=0) as mem:
        for i in range(6):
            mem.commit(HEAD, i * FRAME_NS,
                       {"image": rng.integers(0, 255, (24, 32, 3), np.uint8)})
            mem.commit(POSE, i * FRAME_NS, {"pose": np.array([0.1 * i, 0.0, 0.0])})
    return ltm


def start_view(args: list[str], log: Path, env: dict[str, str] | None = None
               ) -> tuple[subprocess.Popen[str], int, str]:
    """`robolethe view ARGS --port 0 -q` in a subprocess, its stderr to ``log``: it, its port
    and its banner (the banner is printed once the socket listens)."""
    with log.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "robolethe.cli", "view", *args,
                                 "--port", "0", "-q"], stdout=subprocess.PIPE, stderr=err,
                                text=True, env=env)
    assert proc.stdout is not None
    banner = proc.stdout.readline()
    m = re.search(r"http://127\.0\.0\.1:(\d+)/", banner)
    if not m:
        proc.kill()
        proc.wait()
        raise AssertionError(f"no URL in {banner!r}; stderr: {log.read_text()}")
    return proc, int(m.group(1)), banner


def stop(proc: subprocess.Popen[str], log: Path) -> None:
    proc.terminate()
    proc.wait(timeout=30)
    assert proc.returncode == 0, log.read_text()


@pytest.fixture(scope="module")
def ltm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_memory(tmp_path_factory.mktemp("viewer-host"))


@pytest.fixture(scope="module")
def port(ltm: Path) -> Iterator[int]:
    """The port of a loopback viewer of ``ltm`` (no token)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("ROBOLETHE_TOKEN", "ROBOLETHE_TOKEN_FILE")}
    log = ltm.with_name("loopback-viewer.log")
    proc, got, _ = start_view([str(ltm)], log, env)
    yield got
    stop(proc, log)


# --- requests -----------------------------------------------------------------------------


class Answer:
    def __init__(self, status: int, body: bytes, headers: http.client.HTTPMessage) -> None:
        self.status = status
        self.body = body
        self.headers = headers


def request(port: int, target: str, hosts: list[bytes], version: str = "HTTP/1.1",
            extra: tuple[str, ...] = ()) -> Answer:
    """``GET target`` on 127.0.0.1:``port`` with one ``Host`` line per entry of ``hosts``."""
    lines = [f"GET {target} {version}".encode()]
    lines += [b"Host: " + h for h in hosts]
    lines += [x.encode() for x in (*extra, "Connection: close")]
    with socket.create_connection(("127.0.0.1", port), timeout=60) as sock:
        sock.sendall(b"\r\n".join(lines) + b"\r\n\r\n")
        response = http.client.HTTPResponse(sock)
        response.begin()
        body = response.read()
        return Answer(response.status, body, response.headers)


def host_bytes(value: str, port: int) -> bytes:
    return value.replace("{port}", str(port)).encode("utf-8")


def assert_refused(answer: Answer, what: Any) -> None:
    """Refused (403 by the viewer, or 400 by the HTTP parser for bytes no header may hold),
    with nothing of the memory in the answer."""
    assert answer.status in (400, 403), (what, answer.status, answer.body[:200])
    if answer.status == 403:
        assert answer.body == REFUSAL.encode(), what
        assert answer.headers["content-type"].startswith("text/plain"), what
    assert MARKER.encode() not in answer.body and b"head_camera" not in answer.body, what
    assert not answer.body.startswith((b"\x89PNG", b"\xff\xd8\xff")), what
    assert "set-cookie" not in answer.headers, what


def assert_answered(answer: Answer, status: int, what: Any) -> None:
    assert answer.status == status, (what, answer.status, answer.body[:200])


def is_viewer_name(value: str) -> bool:
    """The specification the viewer is held to, written independently of it: after the
    header's surrounding blanks, ``localhost`` in any case, a dotted-decimal 127.a.b.c
    without zero padding, or ``[v6]`` for ::1 (no zone), each with an optional port
    1-65535 of at most five digits."""
    value = value.strip(" \t")
    if not value.isascii():
        return False
    m = re.fullmatch(r"(\[[^\]]*\]|[^:\[\]]*)(?::([0-9]*))?", value)
    if m is None:
        return False
    host, port = m.groups()
    if port is not None and not (0 < len(port) <= 5 and 1 <= int(port) <= 65535):
        return False
    host = host.lower()
    if host == "localhost":
        return True
    if host.startswith("["):
        inner = host[1:-1]
        try:
            return "%" not in inner and ipaddress.IPv6Address(inner) == ipaddress.IPv6Address(
                "::1")
        except ValueError:
            return False
    parts = host.split(".")
    return (len(parts) == 4 and parts[0] == "127"
            and all(p.isdigit() and str(int(p)) == p and int(p) <= 255 for p in parts))


# --- the loopback viewer ------------------------------------------------------------------


def test_every_route_refuses_other_names_and_answers_its_own(port: int) -> None:
    for target, status in ROUTES:
        for value in REFUSED:
            assert not is_viewer_name(value.replace("{port}", str(port))), value
            assert_refused(request(port, target, [host_bytes(value, port)]), (target, value))
        for value in ALLOWED:
            assert is_viewer_name(value.replace("{port}", str(port))), value
            assert_answered(request(port, target, [host_bytes(value, port)]), status,
                            (target, value))


def test_what_an_answer_holds_reaches_only_its_own_names(port: int) -> None:
    """The summary names the memory (the LTM's path) and the image is a frame: both reach a
    loopback name and neither reaches a rebinding page's name."""
    own = request(port, "/api/summary", [f"127.0.0.1:{port}".encode()])
    assert own.status == 200 and MARKER.encode() in own.body
    frame = request(port, f"/api/image?entity={HEAD}&t=0", [b"localhost"])
    assert frame.status == 200 and frame.body.startswith(b"\x89PNG")
    for target in ("/api/summary", f"/api/image?entity={HEAD}&t=0"):
        assert_refused(request(port, target, [f"evil.example.com:{port}".encode()]), target)


def test_a_missing_repeated_or_undecodable_host_is_refused(port: int) -> None:
    for target, _ in ROUTES:
        cases: list[tuple[list[bytes], str]] = [
            ([], "HTTP/1.0"),  # HTTP/1.0 may omit it; a name cannot be checked then
            ([], "HTTP/1.1"),
            ([b"localhost", b"evil.example.com"], "HTTP/1.1"),
            ([b"evil.example.com", b"localhost"], "HTTP/1.1"),
            ([b"localhost", b"localhost"], "HTTP/1.1"),
            ([b"localhost", b"evil.example.com"], "HTTP/1.0"),
            ([b"local\xffhost"], "HTTP/1.1"),
            ([b"localhost\xc0\x80"], "HTTP/1.1"),
            ([b"127.0.0.1\x00"], "HTTP/1.1"),
            ([b"localhost\x0b"], "HTTP/1.1"),
        ]
        for hosts, version in cases:
            assert_refused(request(port, target, hosts, version), (target, hosts, version))
        assert_answered(request(port, target, [b"localhost"], "HTTP/1.0"), dict(ROUTES)[target],
                        target)


def test_a_websocket_handshake_and_an_absolute_target_are_checked_too(port: int) -> None:
    upgrade = ("Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Version: 13",
               "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
               "Origin: http://evil.example.com")
    assert_refused(request(port, "/api/summary", [b"evil.example.com"], extra=upgrade),
                   "websocket")
    # absolute-form names the target in the request line: the Host header is still checked,
    # and a path that is a URL matches no route
    assert_refused(request(port, f"http://127.0.0.1:{port}/api/summary",
                           [b"evil.example.com"]), "absolute-form")
    answer = request(port, "http://evil.example.com/api/summary", [b"localhost"])
    assert answer.status == 404 and MARKER.encode() not in answer.body


_PIECES = ["localhost", "LOCALHOST", "127", "0", "1", "255", "256", "01", ".", ":", "::",
           "[", "]", "%", "@", "-", "8765", "65535", "65536", "[::1]", "::1", "127.0.0.1",
           "evil.example.com", "xn--", "ı", "К", "ｌ", "\u200b", " ", "\t", "é"]
HOST_VALUES = st.one_of(
    st.lists(st.sampled_from(_PIECES), max_size=6).map("".join),
    st.text(st.characters(codec="utf-8", exclude_characters="\r\n\x00"), max_size=40),
    st.builds(lambda h, p: f"{h}:{p}", st.sampled_from(["localhost", "127.0.0.1", "[::1]",
                                                        "127.9.8.7", "evil.example.com"]),
              st.integers(-2, 70_000)),
)


@settings(max_examples=150, deadline=None)
@given(value=HOST_VALUES, route=st.sampled_from(ROUTES))
def test_fuzzed_host_headers_are_answered_exactly_when_they_name_the_viewer(
        port: int, value: str, route: tuple[str, int]) -> None:
    target, status = route
    answer = request(port, target, [value.encode("utf-8")])
    if is_viewer_name(value):
        assert_answered(answer, status, (target, value))
    else:
        assert_refused(answer, (target, value))


# --- a remote viewer ----------------------------------------------------------------------


def test_a_remote_viewer_answers_its_configured_names_with_the_token(ltm: Path) -> None:
    env = {**{k: v for k, v in os.environ.items() if k != "ROBOLETHE_TOKEN_FILE"},
           "ROBOLETHE_TOKEN": TOKEN}
    log = ltm.with_name("remote-viewer.log")
    proc, port, banner = start_view([str(ltm), "--allow-remote", "--allow-host", "robot.lan",
                                     "--allow-host", "10.1.2.3"], log, env)
    try:
        assert "robot.lan" in banner and "10.1.2.3" in banner
        auth = (f"Authorization: Bearer {TOKEN}",)
        for target, status in ROUTES:
            for value in ("robot.lan", "ROBOT.LAN:8080", "10.1.2.3", "localhost:{port}",
                          "127.0.0.1"):
                assert_answered(request(port, target, [host_bytes(value, port)], extra=auth),
                                status, (target, value))
            for value in ("evil.example.com", "robot.lan.evil.com", "www.robot.lan",
                          "10.1.2.4", "0.0.0.0"):
                assert_refused(request(port, target, [host_bytes(value, port)], extra=auth),
                               (target, value))
            # the configured name without the token: the token gate's 401, no data
            refused = request(port, target, [b"robot.lan"])
            assert refused.status == 401 and MARKER.encode() not in refused.body, target
    finally:
        stop(proc, log)


def test_a_viewer_bound_to_every_interface_answers_ip_literals_but_only_named_names() -> None:
    for bind in ("0.0.0.0", "::"):
        policy = HostPolicy.remote(bind, bind, ["robot.lan"])
        for value in ("10.1.2.3:8765", "192.168.0.7", "[fe80::1]:8765", "[2001:db8::1]",
                      "robot.lan", "localhost", "127.0.0.1", "[::1]"):
            assert policy.allows(value), (bind, value)
        for value in ("evil.example.com", "robot.lan.evil.com", "10.1.2", "[fe80::1%eth0]",
                      "a@10.1.2.3", ""):
            assert not policy.allows(value), (bind, value)
    named = HostPolicy.remote("10.1.2.3", "10.1.2.3")
    assert named.allows("10.1.2.3:80") and not named.allows("10.1.2.4")


def test_allow_host_needs_allow_remote_and_a_host_name(ltm: Path) -> None:
    runner = CliRunner()
    cases = [
        ({}, ["--allow-host", "robot.lan"], "needs --allow-remote"),
        ({"ROBOLETHE_TOKEN": None}, ["--allow-remote", "--allow-host", "robot.lan"],
         "needs a token"),
        ({"ROBOLETHE_TOKEN": TOKEN}, ["--allow-remote", "--allow-host", "a b"],
         "not a host name"),
        ({"ROBOLETHE_TOKEN": TOKEN}, ["--allow-remote", "--allow-host", "robot.lan:80"],
         "not a host name"),
    ]
    for env, args, text in cases:
        result = runner.invoke(cli, ["view", str(ltm), *args],
                               env={"ROBOLETHE_TOKEN_FILE": None, **env})
        assert result.exit_code == 2, (args, result.output)
        assert text in result.output.strip().splitlines()[-1], (args, result.output)


def test_the_help_explains_the_check() -> None:
    text = " ".join(CliRunner().invoke(cli, ["view", "--help"]).output.split())
    assert "Host header" in text and "DNS rebinding" in text and "--allow-host" in text
