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
from musclemon.bench import synthetic_ward as syn
from musclemon.contract import topic_for_key
from musclemon.messages import codec
from musclemon.viewer import paths

from helpers.peers import free_port
from helpers.waiting import wait_for

WARD = "wb"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
MIN_SERIES_PIXELS = 150
"""Pixels of a series' exact colour (±12 per channel) that prove a plotted line, not a legend dot."""


class Chromium:
    """Headless Chromium on a DevTools port bound to 127.0.0.1, driven over its websocket."""

    def __init__(self, url: str, width: int = 1400, height: int = 900, extra: tuple[str, ...] = ()) -> None:
        self.profile = tempfile.mkdtemp(prefix="musclemon-chromium-")
        self._stack = ExitStack()
        port = free_port()
        self.proc = subprocess.Popen(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--use-gl=angle",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-quic",
                "--no-first-run",
                f"--user-data-dir={self.profile}",
                f"--remote-debugging-port={port}",
                "--remote-debugging-address=127.0.0.1",
                *extra,
                url,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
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
        self.call(
            "Emulation.setDeviceMetricsOverride",
            width=self.size[0],
            height=self.size[1],
            deviceScaleFactor=1,
            mobile=False,
        )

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

    def screenshot(self, clip: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """The page as RGB pixels; ``clip`` (x, y, width, height) takes only that part (cheaper to encode)."""
        from PIL import Image

        params: dict = {"format": "png"}
        if clip is not None:
            params["clip"] = dict(zip(("x", "y", "width", "height"), clip, strict=True), scale=1)
        try:
            shot = self.call("Page.captureScreenshot", **params)
        except (RuntimeError, OSError):  # the target was swapped: attach to the new one, once
            self._attach()
            shot = self.call("Page.captureScreenshot", **params)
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
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (scripts/ensure_test_deps.py installs it)")
def test_browser_shows_the_ward_with_plotted_data(service, bus_args, peer_factory, tmp_path):
    viewer = service(
        "viewer",
        "--ward",
        WARD,
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--web-port",
        "0",
        "--grpc-port",
        "0",
        "--blueprint-debounce-s",
        "0.1",
        *bus_args,
    )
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


# ---- issue 19: the glanceable ward, and a view that keeps up ---------------------------------------

SHOTS = os.environ.get("MUSCLEMON_SHOTS_DIR")
"""If set, screenshots are also kept there (the test's tmp_path is removed after a while)."""


def _keep(img: np.ndarray, tmp_path, name: str):
    from PIL import Image

    path = tmp_path / name
    Image.fromarray(img).save(path)
    if SHOTS:
        os.makedirs(SHOTS, exist_ok=True)
        shutil.copyfile(path, os.path.join(SHOTS, name))
    return path


class _Ward:
    """Beds published by one peer at 100 Hz in 10-sample batches (synthetic estimator output), live."""

    def __init__(
        self,
        pub,
        beds: list[str],
        *,
        near_max: set[str] = frozenset(),
        backlog_s: float = 5.0,
        steady: dict[str, tuple[float, float]] | None = None,
    ) -> None:
        self.pub, self.beds, self.near_max = pub, beds, near_max
        self.steady = steady or {}  # bed -> (θ deg, |F| N) held constant, so a tile's numbers are known
        self.stop = threading.Event()
        self.last: dict[str, tuple[float, float]] = {}  # bed -> (θ deg, |F| N) of its last published sample
        self.tokens = [pub.liveliness().declare_token(keys.bed_alive_key(WARD, b, "acquisition")) for b in beds]
        self.t0 = time.time_ns() - int(backlog_s * 1e9)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        i = 0
        while not self.stop.is_set():
            t_batch = self.t0 + i * 100_000_000
            if t_batch > time.time_ns():
                self.stop.wait(0.02)
                continue
            for b in self.beds:
                kin = syn.kinematics(WARD, b, seq0=i * 10, n=10, t0_ns=t_batch)
                if b in self.steady:
                    theta_deg, force_n = self.steady[b]
                    kin.theta_rad[:] = [np.radians(theta_deg)] * 10
                    kin.rope_force_n[:] = [force_n] * 10
                mus = syn.muscles(
                    WARD, b, seq0=i * 10, n=10, t0_ns=t_batch, load_scale=8.0 if b in self.near_max else 1.0
                )
                for key, msg in ((keys.kinematics_key(WARD, b), kin), (keys.muscles_key(WARD, b), mus)):
                    self.pub.put(key, codec.encode(msg), encoding=topic_for_key(key).encoding)
                self.last[b] = (float(np.degrees(kin.theta_rad[-1])), float(kin.rope_force_n[-1]))
            i += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        for t in self.tokens:
            t.undeclare()


STEADY_ANGLE_DEG, STEADY_FORCE_N, STEADY_REP, STEADY_LOSS_PCT = 87.0, 43.2, 7, 12.3
"""Bed 1's known values in the tile test: numbers that OCR misreads into another plausible number are unlikely
to be these."""


def _serve(service, bus_args, *extra: str):
    viewer = service(
        "viewer",
        "--ward",
        WARD,
        "--serve-web",
        "--bind",
        "127.0.0.1",
        "--web-port",
        "0",
        "--grpc-port",
        "0",
        "--blueprint-debounce-s",
        "0.1",
        *extra,
        *bus_args,
    )
    line = viewer.wait_line("ready", 30)
    return viewer, line.split("web viewer ", 1)[1].split(";", 1)[0].strip()


def bar_drawn(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    """The colour the web viewer fills a bar of colour ``rgb`` with: 3/4 of it over a grey of 160 (measured
    here on rerun 0.41: (220, 20, 20) is drawn (205, 55, 55), (30, 160, 70) is drawn (63, 160, 93))."""
    return tuple(round(0.75 * c + 40) for c in rgb)  # type: ignore[return-value]


def _halves(img: np.ndarray, rgb: tuple[int, int, int]) -> tuple[int, int]:
    """Pixels of a state strip drawn in ``rgb``, in the left and the right half of the screenshot."""
    mask = np.all(np.abs(img.astype(int) - np.array(bar_drawn(rgb))) <= 12, axis=-1)
    half = img.shape[1] // 2
    return int(mask[:, :half].sum()), int(mask[:, half:].sum())


TESSERACT = shutil.which("tesseract")
TILE_NUMBERS = {
    "angle": r"angle\W{0,3}(\d+)",
    "force": r"force\W{0,3}(\d+[.,]\d)",
    "rep": r"\brep\W{0,3}(\d+)",
    "velocity loss": r"velocity\s*loss\W{0,3}(\d+[.,]\d)",
}
"""What a tile's numbers line says (tiles.status_markdown), as OCR reads it: separators and the degree sign
may come out as other marks, the digits must not."""


def read_tile_numbers(img: np.ndarray) -> tuple[dict[str, str], str]:
    """The numbers a tile shows, read by OCR from a screenshot (or a crop of one tile), and the text read.

    The viewer draws light text on a dark canvas at about 13 px: upscaled three times and inverted, tesseract
    reads it as print. A number that cannot be read is left out.
    """
    import re

    import pytesseract
    from PIL import Image, ImageOps

    gray = Image.fromarray(img).convert("L")
    big = ImageOps.invert(gray.resize((gray.width * 3, gray.height * 3), Image.Resampling.LANCZOS))
    text = pytesseract.image_to_string(big, config="--psm 11")
    flat = " ".join(text.split())
    found = {}
    for name, pattern in TILE_NUMBERS.items():
        m = re.search(pattern, flat, flags=re.IGNORECASE)
        if m:
            found[name] = m.group(1).replace(",", ".")
    return found, flat


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (scripts/ensure_test_deps.py installs it)")
@pytest.mark.skipif(TESSERACT is None, reason="tesseract is not installed (scripts/ensure_test_deps.py installs it)")
def test_browser_tiles_show_alarm_colour_and_the_last_values(service, bus_args, peer_factory, tmp_path):
    """Bed 1 (left tile) holds a steady angle and force, bed 2 (right tile) loads a muscle near its maximum:
    a HIGH alarm.

    The web viewer must draw bed 2's state strip red and bed 1's green (pixels, not words: no font
    needed). Then a repetition summary is published for bed 1, and the numbers its tile shows on screen,
    read by OCR from the screenshot, must be the values published: angle, force, the repetition count and
    its velocity loss. The saved recording must hold the same text.
    """
    from test_viewer_recording import column, read_rrd

    from musclemon.viewer import tiles

    rrd = tmp_path / "station.rrd"
    viewer, url = _serve(service, bus_args, "--save", str(rrd))
    pub = peer_factory()
    steady = (STEADY_ANGLE_DEG, STEADY_FORCE_N)
    ward = _Ward(pub, ["1", "2"], near_max={"2"}, steady={"1": steady})
    browser = None
    try:
        browser = Chromium(url, width=1200, height=800)
        red, green = tiles.STATE_COLORS["HIGH"], tiles.STATE_COLORS["ok"]
        seen: dict[str, object] = {}

        def coloured() -> bool:
            img = browser.screenshot()
            seen.update(img=img, red=_halves(img, red), green=_halves(img, green))
            return seen["red"][1] >= 300 and seen["green"][0] >= 300  # type: ignore[index]

        deadline = time.monotonic() + 45
        while not coloured() and time.monotonic() < deadline:
            time.sleep(1.0)
        shot = _keep(seen["img"], tmp_path, "tiles_high_vs_ok.png")  # type: ignore[arg-type]
        (red_l, red_r), (green_l, green_r) = seen["red"], seen["green"]  # type: ignore[misc]
        assert red_r >= 300 and green_l >= 300, (
            f"bed 2 (HIGH alarm, right) must be drawn red {red} and bed 1 (no alarm, left) green {green}:"
            f" red pixels left/right {red_l}/{red_r}, green {green_l}/{green_r}; see {shot}"
        )
        assert red_l < red_r / 4 and green_r < green_l / 4, (
            f"the colours belong to their own beds' tiles: red left/right {red_l}/{red_r}, green"
            f" {green_l}/{green_r}; see {shot}"
        )
        pub.put(
            keys.summary_key(WARD, "1"),
            codec.encode(
                syn.repetition(
                    WARD,
                    "1",
                    rep_index=STEADY_REP,
                    velocity_loss_pct=STEADY_LOSS_PCT,
                    t_end_device_ns=time.time_ns() - 1_000_000_000,
                )
            ),
            encoding=topic_for_key(keys.summary_key(WARD, "1")).encoding,
        )
        want = {
            "angle": f"{STEADY_ANGLE_DEG:.0f}",
            "force": f"{STEADY_FORCE_N:.1f}",
            "rep": str(STEADY_REP),
            "velocity loss": f"{STEADY_LOSS_PCT:.1f}",
        }
        read: dict[str, object] = {}

        def numbers_shown() -> bool:
            img = browser.screenshot()
            found, text = read_tile_numbers(img[:, : img.shape[1] // 2])  # bed 1's tile is the left one
            read.update(img=img, found=found, text=text)
            return found == want

        deadline = time.monotonic() + 30
        while not numbers_shown() and time.monotonic() < deadline:
            time.sleep(1.0)
        shot = _keep(read["img"], tmp_path, "tile_numbers.png")  # type: ignore[arg-type]
        assert read["found"] == want, (
            f"bed 1's tile must show the published angle, force, repetition and velocity loss {want}; OCR read"
            f" {read['found']} from {read['text']!r}; see {shot}"
        )
        last = dict(ward.last)
    finally:
        ward.close()
        if browser is not None:
            browser.close()
        assert viewer.stop(signal.SIGTERM) == 0
    texts = [t for t in column(read_rrd(rrd)[paths.status_path(WARD, "1")], "TextDocument:text") if t]
    final = texts[-1][0] if isinstance(texts[-1], list) else texts[-1]
    theta, force = last["1"]
    assert f"angle **{theta:.0f}°**" in final and f"force **{force:.1f} N**" in final, (
        f"bed 1's tile must show its last published angle {theta:.1f}° and force {force:.2f} N:\n{final}"
    )
    assert "rep **7**" in final and "velocity loss **12.3 %**" in final, f"the last repetition's numbers:\n{final}"


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (scripts/ensure_test_deps.py installs it)")
def test_browser_draws_a_standing_set_end_cue_in_its_own_colour(service, bus_args, peer_factory, tmp_path):
    """Bed 2 (right tile) has a standing velocity-loss cue (docs/adr/0094-set-end-cues.md), bed 1 (left) none:
    the web viewer must draw bed 2's state strip in the cue's teal and bed 1's green (pixels, not words)."""
    from musclemon.messages import musclemon_pb2 as pb
    from musclemon.viewer import tiles

    viewer, url = _serve(service, bus_args)
    pub = peer_factory()
    ward = _Ward(pub, ["1", "2"])
    cue = pb.Cue(
        header=codec.make_header(pb.Cue, ward=WARD, bed="2", source="estimator/test"),
        kind=pb.CUE_KIND_VELOCITY_LOSS,
        active=True,
        set_number=1,
        repetition_number=5,
        velocity_loss_pct=24.0,
        velocity_loss_stop_pct=20.0,
        text="END THE SET: velocity loss 24.0 % reached the stop at 20 % (set 1, repetition 5)",
    )
    browser = None
    try:
        browser = Chromium(url, width=1200, height=800)
        teal, green = tiles.STATE_COLORS["cue"], tiles.STATE_COLORS["ok"]
        seen: dict[str, object] = {}

        def coloured() -> bool:
            # again and again: the viewer takes a raised cue once, and may not have subscribed at the first put
            key = keys.cue_key(WARD, "2")
            pub.put(key, codec.encode(cue), encoding=topic_for_key(key).encoding)
            img = browser.screenshot()
            seen.update(img=img, teal=_halves(img, teal), green=_halves(img, green))
            return seen["teal"][1] >= 300 and seen["green"][0] >= 300  # type: ignore[index]

        deadline = time.monotonic() + 45
        while not coloured() and time.monotonic() < deadline:
            time.sleep(1.0)
        shot = _keep(seen["img"], tmp_path, "tiles_cue_vs_ok.png")  # type: ignore[arg-type]
        (teal_l, teal_r), (green_l, green_r) = seen["teal"], seen["green"]  # type: ignore[misc]
        assert teal_r >= 300 and green_l >= 300, (
            f"bed 2 (a standing cue, right) must be drawn teal {teal} and bed 1 (none, left) green {green}:"
            f" teal pixels left/right {teal_l}/{teal_r}, green {green_l}/{green_r}; see {shot}"
        )
        assert teal_l < teal_r / 4 and green_r < green_l / 4, (
            f"the colours belong to their own beds' tiles: teal {teal_l}/{teal_r}, green {green_l}/{green_r};"
            f" see {shot}"
        )
    finally:
        ward.close()
        if browser is not None:
            browser.close()
        assert viewer.stop(signal.SIGTERM) == 0


def _chromium_cpu_by_type(pgid: int) -> dict[str, float]:
    """CPU seconds (user + system) so far of Chromium's process group, by process type (``renderer`` runs
    the viewer's wasm, ``gpu-process`` SwiftShader's rasterizing, ``browser`` the rest)."""
    tick = os.sysconf("SC_CLK_TCK")
    total: dict[str, float] = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{pid}/cmdline", "rb") as f:  # Chromium rewrites it as one line with spaces
                args = f.read().replace(b"\0", b" ").split()
        except OSError:
            continue
        if int(fields[2]) == pgid:  # fields after "comm": state ppid pgrp ... utime(11) stime(12)
            kind = next((a[7:].decode() for a in args if a.startswith(b"--type=")), "browser")
            total[kind] = total.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return total


def _chromium_cpu_s(pgid: int) -> float:
    """CPU seconds (user + system) of every process in Chromium's process group so far."""
    return sum(_chromium_cpu_by_type(pgid).values())


FRAME_COUNTER_JS = "window.__mmFrames = 0; (function tick() { window.__mmFrames++; requestAnimationFrame(tick); })(); 0"
"""Counts the page's animation frames: the viewer draws at most one frame per animation frame, so the count
over a window is the page's frame rate while it has something to draw."""


def clock_shown(img: np.ndarray, min_pixels: int = 200) -> int | None:
    """The second (modulo tiles.CLOCK_PERIOD_S) the page's clock code shows, None if it is not drawn.

    A clock pixel has blue tiles.CLOCK_BLUE and red and green on the code's grid (16 + 32 k), within 4:
    anti-aliased grey text (blue 97 too) falls between the grid's steps.
    """
    from musclemon.viewer import tiles

    px = img.reshape(-1, 3).astype(int)
    px = px[np.abs(px[:, 2] - tiles.CLOCK_BLUE) <= 4]
    on_grid = np.all(np.abs((px[:, :2] - 16 + 16) % 32 - 16) <= 4, axis=1)
    px = px[on_grid]
    if len(px) < min_pixels:
        return None
    codes = np.array([tiles.clock_second((r, g, 0)) for r, g in px[:, :2]])
    values, counts = np.unique(codes, return_counts=True)
    best = int(np.argmax(counts))
    return int(values[best]) if counts[best] >= min_pixels else None


def clock_box(img: np.ndarray, margin: int = 24) -> tuple[int, int, int, int] | None:
    """(x, y, width, height) around the clock code's pixels in a screenshot, for clipped screenshots."""
    from musclemon.viewer import tiles

    px = img.astype(int)
    mask = (np.abs(px[..., 2] - tiles.CLOCK_BLUE) <= 4) & np.all(
        np.abs((px[..., :2] - 16 + 16) % 32 - 16) <= 4, axis=-1
    )
    ys, xs = np.nonzero(mask)
    if len(xs) < 200:
        return None
    x0, y0 = max(0, int(xs.min()) - margin), max(0, int(ys.min()) - margin)
    x1, y1 = min(img.shape[1], int(xs.max()) + margin), min(img.shape[0], int(ys.max()) + margin)
    return x0, y0, x1 - x0, y1 - y0


def measure_lag(
    service,
    bus_args,
    peer_factory,
    tmp_path,
    *,
    beds: int,
    duration_s: float,
    width: int = 1600,
    height: int = 1000,
    viewer_args: tuple[str, ...] = (),
    catch_up_s: float = 90.0,
) -> dict[str, float]:
    """Run ``beds`` live beds into the served viewer with Chromium on it; sample the page's lag.

    The lag is read from the station clock's colour code in each screenshot (tiles.clock_color):
    the second the page has drawn, against the wall clock when the screenshot came back. Sampling starts once
    the page has caught up (lag ≤ 5 s, within ``catch_up_s``) and runs ``duration_s``; Chromium's CPU time
    (its whole process group) over that window gives its cost.
    """
    behind_at_load, catch_up = float("nan"), float("nan")
    from musclemon.viewer import tiles

    viewer, url = _serve(service, bus_args, *viewer_args)
    pub = peer_factory()
    ward = _Ward(pub, [str(i) for i in range(1, beds + 1)], backlog_s=0.0)
    browser = None
    lags: list[float] = []
    box: list[tuple[int, int, int, int]] = []  # the clock's part of the page, once found
    try:
        browser = Chromium(url, width=width, height=height)

        def clock():
            # Only the clock's part once it is found: a full screenshot costs the page a frame's encoding.
            img = browser.screenshot(box[0] if box else None)
            if not box and (found := clock_box(img)) is not None:
                box.append(found)
            shown = clock_shown(img)
            if shown is None:
                box.clear()  # the layout moved: find the clock again
                return None
            raw = (int(time.time()) - shown) % tiles.CLOCK_PERIOD_S
            # Unwrapped against the previous sample (the lag moves far less than 32 s between screenshots);
            # the first in (-8, 56] s: a page a second ahead (a second's edge) is not 63 s behind.
            prev = lags[-1] if lags else 0.0
            lag = raw + tiles.CLOCK_PERIOD_S * round((prev - raw) / tiles.CLOCK_PERIOD_S)
            return (lag if lags or lag > -8 else lag + tiles.CLOCK_PERIOD_S), img

        first = wait_for(clock, 90, interval_s=1.0, what="the station clock drawn in the browser")
        img = first[1]  # type: ignore[index]
        # The page starts behind (loading the viewer, then the data since the viewer started); the test is
        # whether it catches up and then stays within 5 s, so the clock starts once it first is.
        t_load = time.monotonic()
        lags.append(float(first[0]))  # type: ignore[index]
        while lags[-1] > 5 and time.monotonic() - t_load < catch_up_s:
            time.sleep(2.0)
            got = clock()
            if got is not None:
                lags.append(float(got[0]))
                img = got[1]
        catch_up = time.monotonic() - t_load
        behind_at_load = lags[0]
        lags.clear()
        browser.call("Runtime.evaluate", expression=FRAME_COUNTER_JS)
        by_type0 = _chromium_cpu_by_type(browser.proc.pid)
        cpu0, t0 = sum(by_type0.values()), time.monotonic()
        while time.monotonic() - t0 < duration_s:
            got = clock()
            if got is not None:
                lag, img = got  # type: ignore[misc]
                lags.append(float(lag))
                if SHOTS and os.environ.get("MUSCLEMON_SHOTS_ALL"):
                    _keep(img, tmp_path, f"lag_{beds}_{len(lags):03d}_{int(lag)}.png")
            time.sleep(2.0)
        frames = browser.call("Runtime.evaluate", expression="window.__mmFrames")["result"].get("value", 0)
        by_type = _chromium_cpu_by_type(browser.proc.pid)
        cpu = sum(by_type.values()) - cpu0
        elapsed = time.monotonic() - t0
        split = {k: round((v - by_type0.get(k, 0.0)) / elapsed, 2) for k, v in by_type.items()}
        _keep(browser.screenshot(), tmp_path, f"ward_{beds}_beds.png")
    finally:
        ward.close()
        if browser is not None:
            browser.close()
        viewer.stop(signal.SIGTERM)
    return {
        "beds": beds,
        "max_lag_s": max(lags) if lags else float("inf"),
        "samples": len(lags),
        "lags_s": lags,
        "behind_at_load_s": behind_at_load,
        "catch_up_s": catch_up,
        "chromium_cores": cpu / elapsed,
        "chromium_cores_per_bed": cpu / elapsed / beds,
        "cores_by_process": split,
        "frames_per_s": frames / elapsed,
    }


LAG_BEDS = int(os.environ.get("MUSCLEMON_LAG_BEDS", "12"))
"""Beds of the two-minute test: the issue's goal, which this machine's software rendering holds on an idle
machine with the default flags (numbers-only tiles above 3 beds; docs/benchmarks.md)."""


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (scripts/ensure_test_deps.py installs it)")
@pytest.mark.xfail(
    strict=False,
    reason="software rendering on 2 vCPUs keeps up only on an otherwise idle machine "
    "(docs/benchmarks.md, 'Viewer in the browser'), and the suite's other tests share it",
)
def test_browser_overview_keeps_up_briefly(service, bus_args, peer_factory, tmp_path):
    """The suite's short version: one live bed, caught up within 30 s of loading, then 20 s within 5 s of the
    station clock (the two-minute test below gives the page 90 s to catch up)."""
    r = measure_lag(service, bus_args, peer_factory, tmp_path, beds=1, duration_s=20, catch_up_s=30.0)
    assert r["samples"] >= 3 and r["max_lag_s"] <= 5, f"the overview fell behind: {r}"


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (scripts/ensure_test_deps.py installs it)")
@pytest.mark.skipif(
    not os.environ.get("MUSCLEMON_LONG_BROWSER"),
    reason="2 minutes of Chromium: run with MUSCLEMON_LONG_BROWSER=1 (docs/benchmarks.md)",
)
def test_browser_overview_keeps_up_for_two_minutes(service, bus_args, peer_factory, tmp_path):
    """``MUSCLEMON_LAG_BEDS`` beds (default 12) for 2 minutes, the page within 5 s of live throughout."""
    width, height = (int(v) for v in os.environ.get("MUSCLEMON_LAG_VIEWPORT", "1600x1000").split("x"))
    r = measure_lag(
        service,
        bus_args,
        peer_factory,
        tmp_path,
        beds=LAG_BEDS,
        duration_s=float(os.environ.get("MUSCLEMON_LAG_SECONDS", "120")),
        width=width,
        height=height,
        viewer_args=tuple(os.environ.get("MUSCLEMON_LAG_VIEWER_ARGS", "").split()),
    )
    print(f"browser lag: {r}")
    assert r["samples"] >= 20 and r["max_lag_s"] <= 5, f"the overview fell behind: {r}"
