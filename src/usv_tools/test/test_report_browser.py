"""report.html and compare.html in a real headless Chromium (Debian's package), driven by the DevTools protocol.

The protocol runs over ``--remote-debugging-pipe`` (NUL-terminated JSON on fds 3 and 4): no TCP
port, no websocket library. Checked per page: it loads with no console error, no exception, no
failed or non-local request (only ``file:`` and ``data:``), every ``<img>`` decoded with
``naturalWidth > 0``, the pass/fail table present, nothing wider than the window. A page with a
broken image and a console error must fail the same checks (the checker is checked).

Chromium is installed with apt-get when missing (as root); the tests skip only when apt-get is
not there. Set USVF_SCREENSHOT_DIR to keep the full-page screenshots.
"""

from __future__ import annotations

import base64
import json
import os
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from usv_tools import bag
from usv_tools.analysis import analyze
from usv_sim.batch import simulate
from usv_tools.results import run_sim
from usv_tools.compare import compare_runs
from usv_tools.figures import FIGURE_NAMES
from usv_tools.recmsgs import messages_from_record
from usv_core.scenario import load_scenario

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-logging=stderr", "--v=0", "--hide-scrollbars", "--window-size=1280,900",
         "--remote-debugging-pipe")
TIMEOUT = 60.0


def chromium_executable() -> str:
    """Path of chromium; installs Debian's package when missing (skip only when apt-get is unavailable)."""
    for name in ("chromium", "chromium-browser"):
        exe = shutil.which(name)
        if exe:
            return exe
    if shutil.which("apt-get") is None:
        pytest.skip("no chromium and no apt-get to install it (Debian package 'chromium' needed for the browser check)")
    if os.geteuid() != 0:
        pytest.skip("no chromium, and installing it with apt-get needs root (apt-get install -y chromium)")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run(["apt-get", "update", "-q"], check=True, env=env, capture_output=True, timeout=900)
    subprocess.run(["apt-get", "install", "-y", "-q", "chromium"], check=True, env=env, capture_output=True,
                   timeout=1800)
    exe = shutil.which("chromium")
    assert exe, "apt-get install chromium left no chromium on PATH"
    return exe


class Chromium:
    """A headless Chromium and one DevTools session per page (flattened sessions over the pipe)."""

    def __init__(self, exe: str, profile: Path, log: Path) -> None:
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()
        self._log = log.open("wb")
        script = f'exec "$0" "$@" 3<&{to_chrome_r} 4>&{from_chrome_w} {to_chrome_r}<&- {from_chrome_w}>&-'
        self.proc = subprocess.Popen(["bash", "-c", script, exe, *FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                     pass_fds=(to_chrome_r, from_chrome_w), stdin=subprocess.DEVNULL,
                                     stdout=self._log, stderr=subprocess.STDOUT)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._q: queue.Queue[dict | None] = queue.Queue()
        self._next = 0
        self.events: list[dict] = []
        threading.Thread(target=self._reader, daemon=True).start()

    def _reader(self) -> None:
        buf = b""
        with os.fdopen(self._from_chrome, "rb", buffering=0) as f:
            while True:
                chunk = f.read(1 << 16)
                if not chunk:
                    self._q.put(None)
                    return
                buf += chunk
                while b"\0" in buf:
                    msg, buf = buf.split(b"\0", 1)
                    self._q.put(json.loads(msg))

    def _get(self, deadline: float) -> dict:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("no answer from chromium")
        msg = self._q.get(timeout=left)
        if msg is None:
            raise RuntimeError(f"chromium closed the pipe (exit {self.proc.poll()})")
        return msg

    def call(self, method: str, params: dict | None = None, *, session: str | None = None) -> dict:
        """Send a command and wait for its result (events met meanwhile are kept in ``events``)."""
        self._next += 1
        cmd: dict[str, Any] = {"id": self._next, "method": method, "params": params or {}}
        if session:
            cmd["sessionId"] = session
        os.write(self._to_chrome, json.dumps(cmd).encode() + b"\0")
        deadline = time.monotonic() + TIMEOUT
        while True:
            msg = self._get(deadline)
            if msg.get("id") == self._next:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, method: str, session: str) -> dict:
        """Wait for an event of a session (one already received counts)."""
        for e in self.events:
            if e.get("method") == method and e.get("sessionId") == session:
                return e
        deadline = time.monotonic() + TIMEOUT
        while True:
            msg = self._get(deadline)
            self.events.append(msg)
            if msg.get("method") == method and msg.get("sessionId") == session:
                return msg

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._to_chrome)
        self._log.close()


_PAGE_CHECK = """
(async () => {
  const imgs = Array.from(document.images);
  await Promise.all(imgs.map(i => i.decode().catch(() => null)));
  const pf = document.getElementById('pass-fail');
  return JSON.stringify({
    title: document.title,
    images: imgs.map(i => ({complete: i.complete, w: i.naturalWidth, h: i.naturalHeight,
                             data: i.src.startsWith('data:image/png;base64,')})),
    passFailRows: pf ? pf.querySelectorAll('tbody tr').length : -1,
    best: document.querySelectorAll('td.best').length,
    notice: document.getElementById('bag-notice') ? document.getElementById('bag-notice').innerText : null,
    scripts: document.scripts.length,
    overflow: document.documentElement.scrollWidth - window.innerWidth,
    height: document.documentElement.scrollHeight,
  });
})()
"""


def load_page(browser: Chromium, path: Path, shot: Path) -> dict[str, Any]:
    """Open a file in a new tab; its check results, console errors, requests, and a full-page screenshot."""
    target = browser.call("Target.createTarget", {"url": "about:blank"})["targetId"]
    session = browser.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
    for domain in ("Page", "Runtime", "Log", "Network"):
        browser.call(f"{domain}.enable", session=session)
    browser.events.clear()
    nav = browser.call("Page.navigate", {"url": path.resolve().as_uri()}, session=session)
    assert "errorText" not in nav, nav
    browser.wait_event("Page.loadEventFired", session)
    res = browser.call("Runtime.evaluate", {"expression": _PAGE_CHECK, "awaitPromise": True, "returnByValue": True},
                       session=session)
    info = json.loads(res["result"]["value"])
    png = browser.call("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True},
                       session=session)["data"]
    shot.write_bytes(base64.b64decode(png))
    ev = [e for e in browser.events if e.get("sessionId") == session]
    info["errors"] = (
        [e["params"]["exceptionDetails"].get("text", "") for e in ev if e["method"] == "Runtime.exceptionThrown"]
        + [" ".join(str(a.get("value", a.get("description", ""))) for a in e["params"]["args"])
           for e in ev if e["method"] == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert")]
        + [e["params"]["entry"]["text"] for e in ev
           if e["method"] == "Log.entryAdded" and e["params"]["entry"]["level"] == "error"]
        + [f"failed {e['params'].get('errorText')}" for e in ev if e["method"] == "Network.loadingFailed"])
    info["requests"] = [e["params"]["request"]["url"][:60] for e in ev if e["method"] == "Network.requestWillBeSent"]
    browser.call("Target.closeTarget", {"targetId": target})
    keep = os.environ.get("USVF_SCREENSHOT_DIR")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(keep) / shot.name)
    return info


def assert_clean(info: dict[str, Any]) -> None:
    """No error, only local requests, every image a decoded PNG data URI, no script, no overflow."""
    assert info["errors"] == [], info["errors"]
    assert all(u.startswith(("file:", "data:")) for u in info["requests"]), info["requests"]
    assert info["images"] and all(i["complete"] and i["w"] > 0 and i["h"] > 0 and i["data"] for i in info["images"])
    assert info["scripts"] == 0 and info["overflow"] <= 0, info


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    exe = chromium_executable()
    d = tmp_path_factory.mktemp("chromium")
    b = Chromium(exe, d / "profile", d / "chromium.log")
    try:
        b.call("Target.getTargets")
        yield b
    finally:
        b.close()


def _png_size(p: Path) -> tuple[int, int]:
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_checker_catches_broken_pages(browser: Chromium, tmp_path: Path) -> None:
    """A missing image and a console error are seen (so a clean result means something)."""
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><body><img src="missing.png"><script>console.error("boom")</script>'
                    "</body></html>")
    info = load_page(browser, page, tmp_path / "broken.png")
    assert any("boom" in e for e in info["errors"]) and any("failed" in e for e in info["errors"])
    assert info["images"][0]["w"] == 0 and info["passFailRows"] == -1


def test_analyze_report_of_a_cut_bag_in_chromium(browser: Chromium, tmp_path: Path) -> None:
    """report.html of a bag cut inside a chunk: clean load, all figures decoded, pass/fail table, loss notice."""
    sc = load_scenario("default", ["sim.T=0.6", "metrics.ss_window=0.5"])
    rec = simulate(sc)
    p = tmp_path / "bag"
    with bag.BagWriter(p, chunk_size=8 * 1024) as w:
        for topic, type_name, t, data in messages_from_record(rec, sc):
            w.add_topic(topic, type_name, [bag.qos_dict(depth=1000)])
            w.write(topic, data, t)
    f = next(p.glob("*.mcap"))
    with f.open("rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    mid = chunks[len(chunks) * 2 // 3]
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut_0.mcap").write_bytes(f.read_bytes()[: mid.chunk_start_offset + mid.chunk_length // 2])
    res = analyze(cut, tmp_path / "report")
    info = load_page(browser, res.report, tmp_path / "report.png")
    assert_clean(info)
    assert len(info["images"]) == len(FIGURE_NAMES)
    assert info["passFailRows"] == 5 and info["title"] == "usvf analyze: default"
    k = res.summary.steps_recovered
    assert info["notice"] and f"{k} of 60 control steps recovered" in info["notice"]
    w, h = _png_size(tmp_path / "report.png")
    assert w == 1280 and h == info["height"] > 3000


def test_compare_page_in_chromium(browser: Chromium, tmp_path: Path) -> None:
    """compare.html of two runs: clean load, three plots decoded, best cells marked."""
    for name, extra in (("a", []), ("b", ["guidance.lead_comp=false"])):
        sc = load_scenario("default", ["sim.T=0.6", "metrics.ss_window=0.5", *extra])
        run_sim(sc, tmp_path / name, figures=False)
    res = compare_runs([tmp_path / "a", tmp_path / "b"], tmp_path / "cmp")
    info = load_page(browser, res.out / "compare.html", tmp_path / "compare.png")
    assert_clean(info)
    assert len(info["images"]) == 3 and info["best"] > 0
