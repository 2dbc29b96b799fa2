"""The acquisition service in-process against a virtual Arduino on a real pty, over real zenoh.

:class:`AcqHarness` runs :func:`musclemon.acquisition.main.run` in a thread, the virtual Arduino in another,
and reads the bus with an AdvancedSubscriber (history and recovery, as the logger does) on the test's
rendezvous session. The ``harness`` fixture (tests/conftest.py) makes them.
"""

from __future__ import annotations

import shutil
import threading
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from musclemon import keys
from musclemon.acquisition.main import AcquisitionConfig, run
from musclemon.bedsetup import load_setup, parse_setup
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.simulate.arduino import VirtualArduino

from helpers.paths import EXAMPLE_SETUP
from helpers.peers import zenoh_config
from helpers.waiting import wait_for

WARD, BED = "w1", "b1"


class AcqHarness:
    """A virtual Arduino + the acquisition service + a subscriber, all torn down by :meth:`close`."""

    def __init__(
        self,
        tmp_path: Path,
        rendezvous: tuple[int, Any],
        *,
        setup_text: str | None = None,
        dev: dict | None = None,
        **cfg: Any,
    ) -> None:
        self.tmp = tmp_path
        port, self.session = rendezvous
        self.setup_path = tmp_path / "bed.toml"
        if setup_text is None:
            shutil.copyfile(EXAMPLE_SETUP, self.setup_path)
        else:
            self.setup_path.write_text(setup_text)
        self.link = tmp_path / "arduino.tty"
        dev_kw = {"rate_hz": 80.0, "time_scale": 10.0, "device_id": "virt-1", "link": self.link, "autostart": False}
        dev_kw.update(dev or {})
        setup = parse_setup(self.setup_path.read_text()) if "loadcell" in self.setup_path.read_text() else None
        self.dev = VirtualArduino(setup or load_setup(self.setup_path), **dev_kw)
        cfg_kw: dict[str, Any] = {
            "status_period_s": 0.1,
            "stall_s": 0.4,
            "garbage_timeout_s": 0.6,
            "backoff_max_s": 0.2,
            "retare_window_s": 0.3,
        }
        cfg_kw.update(cfg)
        self.cfg = AcquisitionConfig(
            ward=WARD,
            bed=BED,
            port=cfg_kw.pop("port", str(self.link)),
            setup_path=self.setup_path,
            zenoh_config=zenoh_config(listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"]),
            **cfg_kw,
        )
        self.batches: list[pb.RawBatch] = []
        self.statuses: list[pb.Status] = []
        self.setups: list[pb.Setup] = []
        self.raw_sub = zenoh.ext.declare_advanced_subscriber(
            self.session,
            keys.raw_key(WARD, BED),
            zenoh.handlers.FifoChannel(1_000_000),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
            recovery=zenoh.ext.RecoveryConfig(heartbeat=True),
        )
        self.status_sub = self.session.declare_subscriber(
            keys.bed_status_key(WARD, BED, "acquisition"), zenoh.handlers.FifoChannel(100_000)
        )
        self.setup_sub = self.session.declare_subscriber(keys.setup_key(WARD, BED), zenoh.handlers.FifoChannel(1000))
        self.stop_event = threading.Event()
        self.rc: int | None = None
        self.closed = False
        self.thread: threading.Thread | None = None

    def start(self, *, device: bool = True) -> AcqHarness:
        if device:
            self.dev.start()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        alive = keys.bed_alive_key(WARD, BED, "acquisition")
        wait_for(lambda: list(self.session.liveliness().get(alive, timeout=1.0)), 15, what="acquisition token")
        return self

    def _run(self) -> None:
        self.rc = run(self.cfg, self.stop_event)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(15)
        self.dev.close()
        for s in (self.raw_sub, self.status_sub, self.setup_sub):
            s.undeclare()

    # ---- reading the bus -------------------------------------------------------------------------

    def drain(self) -> None:
        while (s := self.raw_sub.try_recv()) is not None:
            self.batches.append(codec.decode(s.payload.to_bytes(), pb.RawBatch, key=str(s.key_expr)))
        while (s := self.status_sub.try_recv()) is not None:
            self.statuses.append(codec.decode(s.payload.to_bytes(), pb.Status))
        while (s := self.setup_sub.try_recv()) is not None:
            self.setups.append(codec.decode(s.payload.to_bytes(), pb.Setup))

    def samples(self) -> dict[str, np.ndarray]:
        self.drain()
        cols: dict[str, list] = {k: [] for k in ("seq", "session", "counts", "force", "flags", "t_host", "t_dev")}
        for b in self.batches:
            cols["seq"].extend(b.seq)
            cols["session"].extend([b.device_session] * len(b.seq))
            cols["counts"].extend(b.adc_counts)
            cols["force"].extend(b.force_n)
            cols["flags"].extend(b.flags)
            cols["t_host"].extend(b.t_host_ns)
            cols["t_dev"].extend(b.t_device_ns)
        return {k: np.array(v) for k, v in cols.items()}

    def n_samples(self) -> int:
        self.drain()
        return sum(len(b.seq) for b in self.batches)

    def counter(self, name: str) -> int:
        self.drain()
        return int(self.statuses[-1].counters.get(name, 0)) if self.statuses else 0

    def wait_counter(self, name: str, at_least: int = 1, timeout_s: float = 10.0) -> int:
        wait_for(lambda: self.counter(name) >= at_least, timeout_s, what=f"status counter {name} >= {at_least}")
        return self.counter(name)

    def wait_samples(self, n: int, timeout_s: float = 15.0) -> None:
        wait_for(lambda: self.n_samples() >= n, timeout_s, what=f"{n} samples on the bus")

    def assert_clean(self) -> None:
        """Nothing published twice, nothing published that the device did not send, times monotonic."""
        s = self.samples()
        pairs = list(zip(s["session"].tolist(), s["seq"].tolist(), strict=True))
        assert len(pairs) == len(set(pairs)), "a sample was published twice"
        sent = set(zip(self.dev.sent_seq, self.dev.sent_counts, strict=True))
        published = set(zip((s["seq"] % (1 << 32)).tolist(), s["counts"].tolist(), strict=True))
        assert published <= sent, f"published samples the device never sent: {list(published - sent)[:5]}"
        assert np.all(np.diff(s["t_host"]) > 0), "host times must increase strictly"
