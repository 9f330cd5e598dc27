"""The viewer's page in a real headless browser: Playwright driving Debian's chromium.

The app runs in a uvicorn thread on a free loopback port. Checked: the timeline's rows show
the memory's counts, clicking a forgotten snapshot shows its ledger reason, the strip loads
thumbnails, and a screenshot of the page is not blank.
"""

from __future__ import annotations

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

from helpers import HEAD, Built, expected_counts  # noqa: E402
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


@pytest.fixture(scope="module")
def served(viewer_memory: Built, tmp_path_factory: pytest.TempPathFactory
           ) -> Iterator[tuple[str, Path]]:
    import uvicorn

    ltm = viewer_memory(tmp_path_factory.mktemp("viewer-browser") / "ep")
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
    yield f"http://127.0.0.1:{port}/", ltm
    server.should_exit = True
    thread.join(timeout=10)
    sock.close()
    viewer.reader.close()


@pytest.fixture(scope="module")
def page(served: tuple[str, Path]) -> Iterator[Any]:
    executable = _chromium()
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=ARGS, headless=True)
        pg = browser.new_page(viewport={"width": 1400, "height": 900})
        errors: list[str] = []
        pg.on("pageerror", lambda exc: errors.append(str(exc)))
        pg.goto(served[0])
        pg.wait_for_selector("body[data-ready='1']", timeout=30_000)
        pg.errors = errors
        yield pg
        browser.close()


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
    names = [page.locator(".entity-row").nth(i).get_attribute("data-entity")
             for i in range(page.locator(".entity-row").count())]
    row = names.index(HEAD)
    # zoom onto the snapshot so that a click lands on it, then click its forgotten band
    page.evaluate("""([t]) => { const v = window.viewer;
        v.state.view = [t - 2e8, t + 2e8]; v.setCursor(t); }""", [gone.time_ns])
    x = page.evaluate("([t]) => window.viewer.xOf(t)", [gone.time_ns])
    y = page.evaluate(f"window.viewer.rowTop({row}) + window.viewer.ROW_H * 0.75")
    page.locator("#tl").click(position={"x": x, "y": y})
    why = page.locator("#detail .why")
    why.wait_for(timeout=10_000)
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
    page.evaluate("([t]) => window.viewer.setCursor(t)", [end])
    page.select_option("#where-object", "red_cup")
    page.click("#where-go")
    answer = page.locator("#answer")
    answer.wait_for(state="visible", timeout=15_000)
    want = httpx.get(served[0] + "api/where", params={"object": "red_cup", "t": end}).json()
    text = answer.inner_text()
    assert "Where did I last see red_cup?" in text
    assert f"{want['time_ns'] / 1e9:.3f} s" in text and "Ground truth" in text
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
