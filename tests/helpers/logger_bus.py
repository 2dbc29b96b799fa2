"""Peers around a logger under test: its status, the publishers it records, the messages of every stream,
and what its files hold. Shared by the logger, replay, recording, compare and report tests."""

from __future__ import annotations

import hashlib
import threading
from pathlib import Path

import zenoh
import zenoh.ext as zext

from musclemon import keys
from musclemon.contract import topic_for_key
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.recording import read_messages

from helpers.paths import EXAMPLE_SETUP
from helpers.waiting import wait_for

WARD = "w1"
SETUP_TOML = EXAMPLE_SETUP.read_text()


def setup_msg(bed: str = "3", ward: str = WARD) -> pb.Setup:
    return pb.Setup(
        header=codec.make_header(pb.Setup, ward=ward, bed=bed, source="acquisition/test"),
        toml=SETUP_TOML,
        sha256=hashlib.sha256(SETUP_TOML.encode()).hexdigest(),
        revision=1,
        origin="examples/bed.toml",
    )


def other_msgs(bed: str = "3") -> dict[str, pb.Message]:
    """One message of every other stream of a bed and of the ward, keyed by its key."""
    h = codec.make_header
    return {
        keys.kinematics_key(WARD, bed): pb.KinematicsBatch(
            header=h(pb.KinematicsBatch, ward=WARD, bed=bed, source="estimator/t"),
            seq=[1, 2],
            t_device_ns=[1, 2],
            t_host_ns=[1, 2],
            theta_rad=[0.1, 0.2],
            omega_rad_s=[0.0, 1.0],
            alpha_rad_s2=[0, 0],
            band_length_m=[0.9, 0.91],
            band_rate_m_s=[0, 0],
            rope_force_n=[1, 2],
            rope_power_w=[0, 0],
            flags=[0, 0],
        ),
        keys.muscles_key(WARD, bed): pb.MuscleBatch(
            header=h(pb.MuscleBatch, ward=WARD, bed=bed, source="estimator/t"),
            seq=[1],
            t_device_ns=[1],
            t_host_ns=[1],
            solver_status=[1],
            moment_residual_nm=[0.0],
            flags=[0],
        ),
        keys.summary_key(WARD, bed): pb.Summary(
            header=h(pb.Summary, ward=WARD, bed=bed, source="estimator/t"),
            set=pb.SetSummary(set_index=1, repetitions=3),
        ),
        keys.alarm_key(WARD, bed): pb.Alarm(
            header=h(pb.Alarm, ward=WARD, bed=bed, source="viewer/t"), condition="no_data", active=True
        ),
        keys.cue_key(WARD, bed): pb.Cue(
            header=h(pb.Cue, ward=WARD, bed=bed, source="estimator/t"),
            kind=pb.CUE_KIND_VELOCITY_LOSS,
            active=True,
            set_number=1,
            repetition_number=3,
            velocity_loss_pct=22.0,
            velocity_loss_stop_pct=20.0,
        ),
        keys.bed_status_key(WARD, bed, "acquisition"): pb.Status(
            header=h(pb.Status, ward=WARD, bed=bed, source="acquisition/t"), service="acquisition", instance="t"
        ),
        keys.service_status_key(WARD, "estimator", "e1"): pb.Status(
            header=h(pb.Status, ward=WARD, source="estimator/e1"), service="estimator", instance="e1"
        ),
    }


def adv_publisher(session, key: str, cache: int = 1000):
    """A raw-stream publisher as the acquisition declares it: cache, miss detection, reliable, blocking."""
    return zext.declare_advanced_publisher(
        session,
        key,
        encoding=zenoh.Encoding(topic_for_key(key).encoding),
        cache=zext.CacheConfig(max_samples=cache),
        sample_miss_detection=zext.MissDetectionConfig(heartbeat=0.1),
        publisher_detection=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


class StatusWatch:
    """The latest Status of the logger(s) of a ward, received on a real subscriber."""

    def __init__(self, session) -> None:
        self.latest: pb.Status | None = None
        self.by_instance: dict[str, pb.Status] = {}
        self.all: list[pb.Status] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.service_status_expr(WARD, "logger"), self._on)

    def _on(self, sample) -> None:
        try:
            msg = codec.decode(sample.payload.to_bytes(), pb.Status)
        except Exception:
            return
        with self._lock:
            self.latest = msg
            self.by_instance[msg.instance] = msg
            self.all.append(msg)

    def counter(self, name: str, instance: str | None = None) -> int:
        with self._lock:
            st = self.latest if instance is None else self.by_instance.get(instance)
            return int(st.counters.get(name, 0)) if st else -1

    def wait_counter(self, name: str, at_least: int, timeout_s: float = 15.0, instance: str | None = None) -> None:
        wait_for(
            lambda: self.counter(name, instance) >= at_least,
            timeout_s,
            what=f"logger {instance or ''} status {name} >= {at_least}",
        )

    def undeclare(self) -> None:
        self._sub.undeclare()


def start_logger(service, out: Path, bus_args: list[str], *extra: str):
    """The logger service; recording every stream (``--record-estimates full``) unless ``extra`` names a policy."""
    policy = [] if "--record-estimates" in extra else ["--record-estimates", "full"]
    p = service("logger", "--out", str(out), "--ward", WARD, "--status-period-s", "0.2", *policy, *extra, *bus_args)
    p.wait_line("ready", 20)
    return p


def wait_subscribed(pub_session, key: str, timeout_s: float = 10.0) -> None:
    """Wait until a subscriber (the logger) matches ``key``."""
    probe = pub_session.declare_publisher(key)
    try:
        wait_for(lambda: probe.matching_status.matching, timeout_s, what=f"a subscriber on {key}")
    finally:
        probe.undeclare()


def batch_seqs(paths, key: str) -> list[int]:
    return [m.decode().header.batch_seq for m in read_messages(paths, topic_filter=lambda t: t == key)]


def events(paths, kind: str | None = None) -> list[pb.Event]:
    out = []
    for m in read_messages(paths):
        if m.schema_name == "musclemon.v2.Event":
            ev = m.decode()
            if kind is None or ev.kind == kind:
                out.append(ev)
    return out
