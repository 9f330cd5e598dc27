"""The viewer's page in a real headless browser: Playwright driving Debian's chromium.

The app runs in a uvicorn thread on a free loopback port. Checked: the timeline's rows show
the memory's counts, clicking a forgotten snapshot shows its ledger reason, the strip loads
thumbnails, and a screenshot of the page is not blank; on a memory with epoch times (a real
robot's), the axis is wall-clock time and clicking a thumbnail or a forgotten snapshot opens
exactly that snapshot (every time the page sends back is one the server gave it); a bag's
scan and cloud are drawn top-down and its calibration shown as numbers.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("starlette")
playwright_sync = pytest.importorskip("playwright.sync_api")

from helpers import (  # noqa: E402
    CAMERA_INFO,
    CLOUD,
    EPOCH_CAMERA,
    HEAD,
    SCAN,
    Built,
    build_epoch_memory,
    build_streams_bag,
    expected_counts,
)
from robolethe import open_ltm  # noqa: E402
from robolethe.viewer import open_viewer  # noqa: E402
from robolethe.viewer.app import create_app  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run",
        "--disable-dev-shm-usage"]


def _chromium() -> str:
    if os.path.exists(CHROMIUM):
        return CHROMIUM
    if os.geteuid() == 0 and shutil.which("apt-get"):
        # CI runs as root: `make test` installs it, so its absence is a setup failure
        pytest.fail(f"{CHROMIUM} is missing; `make test` installs it (apt-get install chromium)")
    pytest.skip(f"{CHROMIUM} is missing and this user cannot install it: "
                "sudo apt-get install chromium")


@contextlib.contextmanager
def serving(ltm: Path) -> Iterator[str]:
    """The viewer of ``ltm`` in a uvicorn thread on a free loopback port; yields its URL."""
    import uvicorn

    viewer = open_viewer(ltm)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(viewer), log_level="warning",
                                           lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline, "the viewer did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}/"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()
        viewer.reader.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Headless chromium, one per test file (Playwright's sync API runs one at a time)."""
    executable = _chromium()
    with playwright_sync.sync_playwright() as p:
        launched = p.chromium.launch(executable_path=executable, args=ARGS, headless=True)
        yield launched
        launched.close()


@contextlib.contextmanager
def browsing(browser: Any, url: str) -> Iterator[Any]:
    """A page of ``browser`` on ``url``, loaded; ``page.errors`` collects the page's uncaught
    errors and ``page.requests`` every URL it asked for."""
    pg = browser.new_page(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    requests: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.on("request", lambda req: requests.append(req.url))
    pg.goto(url)
    pg.wait_for_selector("body[data-ready='1']", timeout=30_000)
    pg.errors = errors
    pg.requests = requests
    try:
        yield pg
    finally:
        pg.close()


@pytest.fixture(scope="module")
def served(viewer_memory: Built, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[tuple[str, Path]]:
    ltm = viewer_memory(tmp_path_factory.mktemp("viewer-browser") / "ep")
    with serving(ltm) as url:
        yield url, ltm


@pytest.fixture(scope="module")
def page(browser: Any, served: tuple[str, Path]) -> Iterator[Any]:
    with browsing(browser, served[0]) as pg:
        yield pg


def _click_forgotten(page: Any, entity: str, t: int, span: str) -> Any:
    """Zoom onto ``entity``'s snapshot at ``t`` (``span`` ns wide, a JS number) so that a
    click lands on it, click its forgotten band and wait for the why; that locator."""
    names = [page.locator(".entity-row").nth(i).get_attribute("data-entity")
             for i in range(page.locator(".entity-row").count())]
    row = names.index(entity)
    page.evaluate(f"([t]) => window.viewer.zoomTo(t, {span})", [str(t)])
    x = page.evaluate("([t]) => window.viewer.xOf(t)", [str(t)])
    y = page.evaluate(f"window.viewer.rowTop({row}) + window.viewer.ROW_H * 0.75")
    page.locator("#tl").click(position={"x": x, "y": y})
    why = page.locator("#detail .why")
    why.wait_for(timeout=10_000)
    return why


def test_the_timeline_shows_the_memory_counts(page: Any, served: tuple[str, Path]) -> None:
    want = expected_counts(served[1])
    rows = page.locator(".entity-row")
    assert rows.count() == len(want)
    for i in range(rows.count()):
        row = rows.nth(i)
        name = row.get_attribute("data-entity")
        kept = int(row.locator(".kept-count").inner_text())
        forgotten = int(row.locator(".forgotten-count").inner_text())
        assert (kept, forgotten) == want[name], name
    assert page.errors == []


def test_clicking_a_forgotten_snapshot_shows_why(page: Any, served: tuple[str, Path]) -> None:
    with open_ltm(served[1]) as r:
        gone = next(row for row in r.ledger(HEAD) if not row.kept
                    and row.mechanism == "similarity")
    why = _click_forgotten(page, HEAD, gone.time_ns, "2e8")
    assert why.get_attribute("data-mechanism") == "similarity"
    text = why.inner_text()
    assert "Forgotten by similarity" in text and "d_min = 2" in text
    assert f"{gone.score:.4g}" in text
    assert "stands in for it" in text
    assert str(gone.time_ns) in page.locator("#detail .id").inner_text()
    assert page.errors == []


def test_the_strip_loads_thumbnails_and_the_page_is_not_blank(page: Any, tmp_path: Path
                                                              ) -> None:
    from PIL import Image

    page.locator("#zoom-reset").click()  # the whole memory again
    page.wait_for_function("window.viewer.state.bins.start_ns <= window.viewer.state.summary"
                           ".start_ns")
    page.wait_for_function("document.querySelectorAll('#strip img').length > 0")
    page.wait_for_function("[...document.querySelectorAll('#strip img')]"
                           ".every(i => i.complete && i.naturalWidth > 0)", timeout=15_000)
    shot = tmp_path / "page.png"
    page.screenshot(path=str(shot), full_page=True)
    if os.environ.get("ROBOLETHE_VIEWER_SHOT"):
        shutil.copy(shot, os.environ["ROBOLETHE_VIEWER_SHOT"])
    img = np.asarray(Image.open(shot).convert("RGB")).astype(np.int16)
    assert img.shape[0] > 400 and img.shape[1] >= 1400
    # a blank page is one colour: this one has text, bars in several colours and frames
    colours = np.unique(img.reshape(-1, 3) // 16, axis=0)
    assert len(colours) > 50
    assert float(img.std()) > 20
    # the timeline canvas itself holds drawn bars, not only its white background
    canvas = page.locator("#tl").screenshot()
    tl = np.asarray(Image.open(__import__("io").BytesIO(canvas)).convert("RGB"))
    kept_blue = np.all(np.abs(tl.astype(int) - [0x4a, 0x6f, 0xa5]) < 12, axis=-1)
    assert kept_blue.sum() > 100
    assert page.errors == []


def test_where_did_i_last_see_and_stepping_with_the_keys(page: Any,
                                                         served: tuple[str, Path]) -> None:
    import httpx

    end = page.evaluate("window.viewer.state.summary.end_ns")
    page.evaluate("([t]) => window.viewer.setCursor(t)", [end])  # the summary's text
    page.select_option("#where-object", "red_cup")
    page.click("#where-go")
    answer = page.locator("#answer")
    answer.wait_for(state="visible", timeout=15_000)
    want = httpx.get(served[0] + "api/where", params={"object": "red_cup", "t": end}).json()
    text = answer.inner_text()
    assert "Where did I last see red_cup?" in text
    assert f"{int(want['time_ns']) / 1e9:.3f} s" in text and "Ground truth" in text
    assert page.evaluate("window.viewer.state.answer.time_ns") == want["time_ns"]
    # open that frame, then step to the next kept one with the arrow key
    answer.locator(".link").first.click()
    page.wait_for_function(f"document.querySelector('#detail .id') && document.querySelector("
                           f"'#detail .id').textContent.endsWith('@{want['time_ns']}')")
    following = page.evaluate("window.viewer.state.lastShown.next")
    page.locator("#tl").focus()
    page.keyboard.press("ArrowRight")
    page.wait_for_function(f"document.querySelector('#detail .id').textContent"
                           f".endsWith('@{following}')")
    assert page.errors == []


# --- a memory with epoch times ----------------------------------------------------------------


@pytest.fixture(scope="module")
def epoch(browser: Any, tmp_path_factory: pytest.TempPathFactory
          ) -> Iterator[tuple[Any, Path]]:
    ltm = build_epoch_memory(tmp_path_factory.mktemp("viewer-epoch") / "epoch.ltm")
    with serving(ltm) as url, browsing(browser, url) as pg:
        yield pg, ltm


def _asked_times(page: Any, route: str) -> list[int]:
    """The ``t`` of every request the page made to ``/api/<route>``."""
    from urllib.parse import parse_qs, urlparse

    out = []
    for url in page.requests:
        parts = urlparse(url)
        if parts.path.endswith("/api/" + route):
            out += [int(t) for t in parse_qs(parts.query).get("t", [])]
    return out


def test_an_epoch_memory_has_a_wall_clock_axis(epoch: tuple[Any, Path]) -> None:
    page, _ = epoch
    # 2025-12-11 05:48:29.876543211 UTC: the totals and the window say the date and UTC
    assert "2025-12-11 05:48:29.876" in page.locator("#totals").inner_text()
    assert "UTC" in page.locator("#window").inner_text()
    assert page.evaluate("window.viewer.secs('1765432109876543211')") == "05:48:29.876"
    assert page.evaluate("window.viewer.fullTime('1765432109876543211')") == \
        "2025-12-11 05:48:29.876543211 UTC (+0.000 s)"
    # what the as-of box reads back is exact (BigInt), relative or a UTC time
    assert page.evaluate("String(window.viewer.parseTime('+1.5'))") == \
        str(1_765_432_109_876_543_211 + 1_500_000_000)
    assert page.evaluate("String(window.viewer.parseTime('2025-12-11T05:48:30.000000001Z'))") \
        == "1765432110000000001"
    assert page.errors == []


def test_clicking_a_thumbnail_of_an_epoch_memory_opens_that_frame(epoch: tuple[Any, Path]
                                                                  ) -> None:
    page, ltm = epoch
    with open_ltm(ltm) as r:
        stored = {int(t) for t in r.times(EPOCH_CAMERA)}
    page.wait_for_function("document.querySelectorAll('#strip figure').length > 1")
    fig = page.locator("#strip figure").nth(1)
    t = fig.get_attribute("data-t")
    assert t is not None and int(t) in stored
    fig.click()
    page.wait_for_function(f"document.querySelector('#detail .id') && document.querySelector("
                           f"'#detail .id').textContent.endsWith('@{t}')")
    assert page.locator("#detail .state").inner_text() == "stored"
    img = page.locator("#detail img.full").first
    img.wait_for()
    page.wait_for_function("[...document.querySelectorAll('#detail img.full')]"
                           ".every(i => i.complete && i.naturalWidth > 0)", timeout=15_000)
    assert page.locator("#strip img").count() > 1
    page.wait_for_function("[...document.querySelectorAll('#strip img')]"
                           ".every(i => i.complete && i.naturalWidth > 0)", timeout=15_000)
    for asked in _asked_times(page, "image") + _asked_times(page, "snapshot"):
        assert asked in stored, asked  # never a rounded time
    assert page.errors == []


def test_clicking_a_forgotten_snapshot_of_an_epoch_memory_shows_it(epoch: tuple[Any, Path]
                                                                   ) -> None:
    page, ltm = epoch
    with open_ltm(ltm) as r:
        stored = {int(t) for t in r.times(EPOCH_CAMERA)}
        gone = [row for row in r.ledger(EPOCH_CAMERA) if not row.kept]
    target = gone[len(gone) // 2]
    why = _click_forgotten(page, EPOCH_CAMERA, target.time_ns, "3e7")
    assert page.locator("#detail .id").inner_text() == f"{EPOCH_CAMERA}@{target.time_ns}"
    assert why.get_attribute("data-mechanism") == target.mechanism
    assert "stands in for it" in why.inner_text()
    page.wait_for_function("(() => { const i = document.querySelector('#detail img.stand-in-"
                           "image'); return i && i.complete && i.naturalWidth > 0; })()",
                           timeout=15_000)
    known = stored | {row.time_ns for row in gone}
    for asked in _asked_times(page, "image") + _asked_times(page, "snapshot"):
        assert asked in known, asked
    assert page.errors == []


def test_where_did_i_last_see_on_an_epoch_memory_uses_its_names(epoch: tuple[Any, Path]
                                                                 ) -> None:
    from robolethe.recall import last_seen

    page, ltm = epoch
    with open_ltm(ltm) as r:
        want = last_seen(r, "cup")
    assert want is not None
    page.evaluate("window.viewer.setCursor(window.viewer.state.summary.end_ns)")
    page.select_option("#where-object", "cup")
    page.click("#where-go")
    answer = page.locator("#answer")
    answer.wait_for(state="visible", timeout=15_000)
    assert "Where did I last see cup?" in answer.inner_text()
    assert page.evaluate("window.viewer.state.answer.time_ns") == str(want.time_ns)
    answer.locator(".link").first.click()
    page.wait_for_function(f"document.querySelector('#detail .id').textContent === "
                           f"'{EPOCH_CAMERA}@{want.time_ns}'")
    assert page.locator("#map-panel").is_visible()  # the robot's kept poses, top-down
    assert page.errors == []


# --- a bag's other streams -------------------------------------------------------------------


@pytest.fixture(scope="module")
def streams(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from robolethe.io import ingest

    folder = tmp_path_factory.mktemp("viewer-streams")
    ingest([build_streams_bag(folder / "streams.mcap")], folder / "streams.ltm")
    with serving(folder / "streams.ltm") as url, browsing(browser, url) as pg:
        yield pg


def _open_newest(page: Any, entity: str) -> None:
    page.evaluate("""([e]) => { const s = window.viewer.state.summary.entities
        .find((x) => x.id === e); return window.viewer.select(e, s.last_ns, "kept"); }""",
                  [entity])
    page.wait_for_function(f"document.querySelector('#detail .id') && document.querySelector("
                           f"'#detail .id').textContent.startsWith('{entity}@')")


def _drawn(page: Any, selector: str) -> int:
    """Coloured pixels (not white, not the grey of rings and axes) in a canvas."""
    from PIL import Image

    shot = Image.open(__import__("io").BytesIO(page.locator(selector).screenshot()))
    px = np.asarray(shot.convert("RGB")).astype(int)
    spread = px.max(axis=-1) - px.min(axis=-1)
    return int((spread > 60).sum())


def test_a_scan_and_a_cloud_are_drawn_top_down(streams: Any) -> None:
    _open_newest(streams, SCAN)
    canvas = "#detail .view[data-kind='scan'] canvas"
    streams.wait_for_selector(canvas)
    assert _drawn(streams, canvas) > 500  # 357 beams of 3 × 3 px, coloured by intensity
    assert "357 of 360 beams valid" in streams.locator("#detail .view").inner_text()
    _open_newest(streams, CLOUD)
    canvas = "#detail .view[data-kind='cloud'] canvas"
    streams.wait_for_selector(canvas)
    assert _drawn(streams, canvas) > 300 and "200 points" in streams.locator(
        "#detail .view").inner_text()
    assert streams.errors == []


def test_a_calibration_and_detections_are_their_numbers(streams: Any) -> None:
    _open_newest(streams, CAMERA_INFO)
    text = streams.locator("#detail .view[data-kind='camera_info']").inner_text()
    assert "30, 30 px" in text and "16, 12 px" in text and "plumb_bob" in text
    assert streams.locator("#detail .view .matrix").count() == 3  # K, R, P
    _open_newest(streams, "Perception/Detections2D/ros/detections")
    assert "cup1" in streams.locator("#detail .view[data-kind='detections']").inner_text()
    _open_newest(streams, "Sensor/Diagnostics/ros/diagnostics")
    assert streams.locator("#detail .level-WARN").inner_text() == "WARN"
    assert streams.errors == []
