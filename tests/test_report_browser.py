"""The statistics report in a real browser: headless Chromium (Debian's ``chromium`` package, installed by
``.ci/run``) driven over the DevTools protocol with the small ``websocket-client`` package.

The page must load with no failed and no external resource load, no console error and no script
exception; every ``<img>`` must have decoded (``naturalWidth > 0``); the sections a user needs must be
there; and the screenshot must not be blank. Where no browser can be installed the test skips with the
reason, except in CI (``CI=true``), where it fails instead.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

IN_CI = os.environ.get("CI", "").lower() == "true"
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _unavailable(reason: str) -> None:
    if IN_CI:
        pytest.fail(f"{reason} (CI=true: .ci/run installs Debian's chromium; the browser test must run in CI)")
    pytest.skip(reason)


def find_browser() -> str | None:
    """The Chromium executable: $ROTR_CHROMIUM, else the first of BROWSERS on PATH."""
    env = os.environ.get("ROTR_CHROMIUM")
    if env:
        return env if shutil.which(env) or Path(env).is_file() else None
    return next((p for p in map(shutil.which, BROWSERS) if p), None)


class DevTools:
    """A minimal DevTools-protocol client over one page's websocket: commands, and the events seen."""

    def __init__(self, ws_url: str) -> None:
        import websocket

        self.ws = websocket.create_connection(ws_url, timeout=60, suppress_origin=True)
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        my_id = self.next_id
        self.ws.send(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)

    def wait_for(self, method: str, timeout_s: float = 60.0) -> dict[str, Any]:
        if any(e["method"] == method for e in self.events):
            return next(e for e in self.events if e["method"] == method)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = json.loads(self.ws.recv())
            if "method" in msg:
                self.events.append(msg)
                if msg["method"] == method:
                    return msg
        raise TimeoutError(method)

    def close(self) -> None:
        self.ws.close()


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    exe = find_browser()
    if exe is None:
        _unavailable(f"no Chromium found (looked for $ROTR_CHROMIUM and {', '.join(BROWSERS)} on PATH); "
                     "install it with `apt-get install chromium`")
    try:
        import websocket  # noqa: F401
    except ImportError:
        _unavailable("the websocket-client package is missing (pip install -e '.[test]')")
    profile = tmp_path_factory.mktemp("chromium-profile")
    args = [exe, "--headless=new", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
            "--no-default-browser-check", "--hide-scrollbars", "--remote-debugging-port=0",
            "--remote-allow-origins=*", f"--user-data-dir={profile}", "--window-size=1280,1600", "about:blank"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        args.insert(1, "--no-sandbox")  # Chromium refuses to run its sandbox as root (CI runs as root)
    proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + 60
    while not (port_file.exists() and port_file.read_text().strip()):
        if proc.poll() is not None or time.monotonic() > deadline:
            err = proc.stderr.read().decode(errors="replace")[-800:] if proc.poll() is not None else "timeout"
            proc.kill()
            _unavailable(f"{exe} did not start: {err}")
        time.sleep(0.1)
    port = int(port_file.read_text().split()[0])
    yield port
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def _page(port: int) -> DevTools:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
        targets = json.load(r)
    page = next(t for t in targets if t.get("type") == "page")
    return DevTools(page["webSocketDebuggerUrl"])


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_viz import tiny_dataset_dir

    d = tiny_dataset_dir(tmp_path_factory)
    # Move the page away from its dataset: a self-contained report still renders completely.
    moved = tmp_path_factory.mktemp("moved") / "report.html"
    shutil.copyfile(d / "stats" / "report.html", moved)
    return moved


def render(port: int, html_path: Path) -> dict[str, Any]:
    """Load ``html_path`` and return what the page did: events, images, headings and a full-page screenshot."""
    dt = _page(port)
    try:
        for domain in ("Page", "Runtime", "Log", "Network"):
            dt.send(f"{domain}.enable")
        dt.send("Page.navigate", url=html_path.resolve().as_uri())
        dt.wait_for("Page.loadEventFired")
        imgs = dt.send("Runtime.evaluate", returnByValue=True, awaitPromise=True, expression="""
            Promise.all(Array.from(document.images).map(i => i.decode().catch(() => null)))
              .then(() => Array.from(document.images).map(i => [i.naturalWidth, i.naturalHeight, i.alt]))""")
        heads = dt.send("Runtime.evaluate", returnByValue=True,
                        expression="Array.from(document.querySelectorAll('h2,h3')).map(h => h.id || h.textContent)")
        size = dt.send("Runtime.evaluate", returnByValue=True,
                       expression="[document.documentElement.scrollWidth, document.documentElement.scrollHeight]")
        shot = dt.send("Page.captureScreenshot", format="png", captureBeyondViewport=True)
        return {"events": dt.events, "images": imgs["result"]["value"], "headings": heads["result"]["value"],
                "size": size["result"]["value"], "png": base64.b64decode(shot["data"])}
    finally:
        dt.close()


def test_report_renders_in_chromium(browser: int, report: Path) -> None:
    import matplotlib.image as mpimg

    got = render(browser, report)
    ev = got["events"]
    failed = [e["params"] for e in ev if e["method"] == "Network.loadingFailed"]
    assert not failed, f"failed resource loads: {failed}"
    external = [e["params"]["request"]["url"][:80] for e in ev if e["method"] == "Network.requestWillBeSent"
                and not e["params"]["request"]["url"].startswith(("data:", "file:"))]
    assert not external, f"external resources: {external}"
    console = [e["params"] for e in ev if e["method"] == "Runtime.consoleAPICalled"
               and e["params"]["type"] in ("error", "assert")]
    exceptions = [e["params"] for e in ev if e["method"] == "Runtime.exceptionThrown"]
    logged = [e["params"]["entry"] for e in ev if e["method"] == "Log.entryAdded"
              and e["params"]["entry"]["level"] == "error"]
    assert not console and not exceptions and not logged, (console, exceptions, logged)
    images = got["images"]
    assert len(images) >= 10, images
    assert all(w > 0 and h > 0 for w, h, _alt in images), [alt for w, _h, alt in images if w == 0]
    alts = {alt for *_wh, alt in images}
    assert {"Event funnel", "Events per intersection"} <= alts and any(a.startswith("Map of the split") for a in alts)
    assert any(a.startswith("event ") for a in alts)  # gallery thumbnails
    for anchor in ("summary", "warnings", "splits", "map", "distributions", "raster", "gallery", "funnel", "shift",
                   "coverage-logs", "outside-grid", "light-signals"):
        assert anchor in got["headings"], anchor
    img = mpimg.imread(io.BytesIO(got["png"]))
    rgb = (np.asarray(img)[..., :3] * 255).astype(np.float64)
    assert rgb.shape[0] >= 0.9 * got["size"][1] * 1 and rgb.shape[1] >= 1000
    assert rgb.std() > 15, "the screenshot is (nearly) blank"
    assert len(np.unique(rgb[::4, ::4].reshape(-1, 3).round(), axis=0)) > 200  # text, plots, colours


def test_broken_page_is_caught(browser: int, tmp_path: Path) -> None:
    """The checks above can fail: a missing image and a script error are reported."""
    page = tmp_path / "broken.html"
    page.write_text("<!doctype html><meta charset='utf-8'><title>x</title><h2 id='a'>A</h2>"
                    "<img src='missing.png' alt='gone'><script>console.error('boom')</script>")
    got = render(browser, page)
    methods = {e["method"] for e in got["events"]}
    assert "Network.loadingFailed" in methods
    assert any(e["method"] == "Runtime.consoleAPICalled" and e["params"]["type"] == "error" for e in got["events"])
    assert got["images"][0][0] == 0
