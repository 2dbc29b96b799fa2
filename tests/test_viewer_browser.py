"""A real browser on the served web viewer: headless Chromium shows the ward dashboard with plotted data.

The viewer runs as a subprocess (console script, own process group) serving the bundled web viewer
on 127.0.0.1; a peer publishes a live bed; Chromium is driven over the DevTools protocol (the one-shot
``--screenshot`` fires at the load event and shows only "Loading…"), and the screenshot's pixels are
counted in the colours of the overview's angle and force series. Chromium is always closed.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import urllib.request
from contextlib import ExitStack

import numpy as np
import pytest

from musclemon import keys
from musclemon.contract import topic_for_key
from musclemon.messages import codec
from musclemon.viewer import paths
from musclemon.viewer import synthetic as syn

from conftest import free_port, wait_for

WARD = "wb"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
MIN_SERIES_PIXELS = 150
"""Pixels of a series' exact colour (±12 per channel) that prove a plotted line, not a legend dot."""


class Chromium:
    """Headless Chromium on a DevTools port bound to 127.0.0.1, driven over its websocket."""

    def __init__(self, url: str, width: int = 1400, height: int = 900) -> None:
        self.profile = tempfile.mkdtemp(prefix="musclemon-chromium-")
        self._stack = ExitStack()
        port = free_port()
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", "--disable-quic", "--no-first-run", f"--user-data-dir={self.profile}",
             f"--remote-debugging-port={port}", "--remote-debugging-address=127.0.0.1", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )
        self.port, self.size = port, (width, height)
        try:
            self._attach()
        except BaseException:
            self.close()
            raise

    def _attach(self) -> None:
        """Connect to the page's current target (a navigation may swap the renderer) and set the viewport."""
        from websockets.sync.client import connect

        self._stack.close()  # an attached target is listed without its websocket URL
        page = wait_for(lambda: self._page(self.port), 20, what="Chromium's page target")
        self.ws = self._stack.enter_context(connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=10))
        self._id = 0
        self.call("Emulation.setDeviceMetricsOverride", width=self.size[0], height=self.size[1],
                  deviceScaleFactor=1, mobile=False)

    def _page(self, port: int) -> dict | None:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=1) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page" and "webSocketDebuggerUrl" in t]
        except OSError:
            return None
        return pages[0] if pages else None

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=30))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        try:
            shot = self.call("Page.captureScreenshot", format="png")
        except (RuntimeError, OSError):  # the target was swapped: attach to the new one, once
            self._attach()
            shot = self.call("Page.captureScreenshot", format="png")
        data = base64.b64decode(shot["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

    def close(self) -> None:
        try:
            self._stack.close()
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGTERM)
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                    self.proc.wait(5)
            shutil.rmtree(self.profile, ignore_errors=True)


def colour_pixels(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> int:
    return int(np.all(np.abs(img.astype(int) - np.array(rgb)) <= tol, axis=-1).sum())


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (tools/ensure_test_deps.py installs it)")
def test_browser_shows_the_ward_with_plotted_data(service, bus_args, peer_factory, tmp_path):
    viewer = service("viewer", "--ward", WARD, "--serve-web", "--bind", "127.0.0.1", "--web-port", "0",
                     "--grpc-port", "0", "--blueprint-debounce-s", "0.1", *bus_args)
    line = viewer.wait_line("ready", 30)
    url = line.split("web viewer ", 1)[1].split(";", 1)[0].strip()
    assert url.startswith("http://127.0.0.1:"), f"the web viewer must be served on 127.0.0.1 only: {line}"

    pub = peer_factory()
    stop = threading.Event()

    def publish() -> None:  # a live bed: 100 Hz in 10-sample batches, for as long as the test runs
        t0 = time.time_ns() - 20_000_000_000
        i = 0
        while not stop.is_set():
            t_batch = t0 + i * 100_000_000
            if t_batch > time.time_ns():
                stop.wait(0.02)
                continue
            for key, msg in (
                (keys.kinematics_key(WARD, "1"), syn.kinematics(WARD, "1", seq0=i * 10, n=10, t0_ns=t_batch)),
                (keys.muscles_key(WARD, "1"), syn.muscles(WARD, "1", seq0=i * 10, n=10, t0_ns=t_batch)),
            ):
                pub.put(key, codec.encode(msg), encoding=topic_for_key(key).encoding)
            i += 1

    token = pub.liveliness().declare_token(keys.bed_alive_key(WARD, "1", "acquisition"))
    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    browser = None
    try:
        browser = Chromium(url)
        found: dict[str, int] = {}

        def plotted() -> bool:
            img = browser.screenshot()
            found["angle"] = colour_pixels(img, paths.ANGLE_COLOR)
            found["force"] = colour_pixels(img, paths.FORCE_COLOR)
            found["img"] = img  # type: ignore[assignment]
            return found["angle"] >= MIN_SERIES_PIXELS and found["force"] >= MIN_SERIES_PIXELS

        deadline = time.monotonic() + 30  # the first plotted frame: 7-9 s here when idle, more under load
        while not plotted():
            if time.monotonic() > deadline:
                break
            time.sleep(1.0)
        from PIL import Image

        shot = tmp_path / "dashboard.png"
        Image.fromarray(found["img"]).save(shot)  # type: ignore[arg-type]
        assert found["angle"] >= MIN_SERIES_PIXELS, (
            f"the overview's elbow-angle line ({paths.ANGLE_COLOR}) should be plotted; {found['angle']} pixels"
            f" of its colour in {shot}"
        )
        assert found["force"] >= MIN_SERIES_PIXELS, (
            f"the overview's band-force line ({paths.FORCE_COLOR}) should be plotted; {found['force']} pixels"
            f" of its colour in {shot}"
        )
    finally:
        stop.set()
        thread.join(5)
        token.undeclare()
        if browser is not None:
            browser.close()
        viewer.stop(signal.SIGTERM)
