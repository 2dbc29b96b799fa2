"""A simulated session with a live estimator: its raw stream, the estimator as a subprocess, and how far the
estimates have come. Shared by the replay regression and the recording policy tests."""

from __future__ import annotations

import importlib.util
import threading

from musclemon import keys
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

from helpers.batches import raw_batch
from helpers.logger_bus import WARD, setup_msg, wait_subscribed
from helpers.waiting import wait_for

BED = "3"
BATCH = 8


def estimator_available() -> str:
    if importlib.util.find_spec("musclemon.estimator.main") is None:
        return "the estimator service (musclemon.estimator.main) is not built yet"
    if importlib.util.find_spec("musclemon.model.chain") is None:
        return "the model chain (musclemon.model.chain) is not built yet"
    if importlib.util.find_spec("musclemon.simulate.patient") is None:
        return "the patient simulator (musclemon.simulate.patient) is not built yet"
    return ""


def session_batches() -> list[bytes]:
    """Two quick repetitions of the simulated patient on examples/bed.toml, as RawBatch payloads."""
    from musclemon.bedsetup import parse_setup
    from musclemon.simulate.patient import ExercisePlan, simulate_trial

    setup = parse_setup(setup_msg().toml, source="examples/bed.toml")
    plan = ExercisePlan(
        sets=1,
        reps_per_set=2,
        theta_min_deg=20.0,
        theta_max_deg=100.0,
        peak_omega_deg_s=120.0,
        eccentric_peak_omega_deg_s=100.0,
        hold_top_s=0.1,
        pause_between_reps_s=0.3,
        rest_between_sets_s=1.0,
        lead_in_s=0.5,
    )
    trial = simulate_trial(setup, plan, rate_hz=80.0, seed=7)
    n = len(trial) // BATCH * BATCH
    cuts = [slice(b * BATCH, (b + 1) * BATCH) for b in range(n // BATCH)]
    return [
        codec.encode(
            raw_batch(
                b,
                trial.force_n[sl],
                ward=WARD,
                bed=BED,
                source="acquisition/sim",
                mode=pb.GENERATION_MODE_DEMO,
                session=1,
                device_id="sim",
                host_offset_ns=1_797_000_000_000_000_000,
                adc_counts=[int(c) for c in trial.adc_counts[sl]],
            )
        )
        for b, sl in enumerate(cuts)
    ]


class LastSeq:
    """Highest raw seq covered by the kinematics and muscle batches seen on the bus, and how many.

    Subscribes as the logger does (an AdvancedSubscriber with history and recovery from the estimator's
    publisher caches), so that a message zenoh dropped under load still counts, once."""

    def __init__(self, session) -> None:
        import zenoh.ext as zx

        self.kin = -1
        self.mus = -1
        self.counts = {"kinematics": 0, "muscles": 0}
        self._lock = threading.Lock()
        self._subs = [
            zx.declare_advanced_subscriber(
                session,
                key,
                lambda s, kind=kind: self._on(s, kind),
                history=zx.HistoryConfig(detect_late_publishers=True),
                recovery=zx.RecoveryConfig(heartbeat=True),
                subscriber_detection=True,
            )
            for key, kind in (
                (keys.kinematics_key(WARD, BED), "kinematics"),
                (keys.muscles_key(WARD, BED), "muscles"),
            )
        ]

    def _on(self, sample, kind: str) -> None:
        cls = pb.KinematicsBatch if kind == "kinematics" else pb.MuscleBatch
        try:
            m = codec.decode(sample.payload.to_bytes(), cls)
        except Exception:
            return
        with self._lock:
            self.counts[kind] += 1
            if m.seq:
                if kind == "kinematics":
                    self.kin = max(self.kin, m.seq[-1])
                else:
                    self.mus = max(self.mus, m.seq[-1])

    def covers(self, seq: int) -> bool:
        with self._lock:
            return self.kin >= seq and self.mus >= seq

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def serve_setup(peer, ward: str, bed: str, setup_data: bytes):
    """A queryable on the bed's setup key that answers ``setup_data``, as the acquisition does (undeclare it)."""
    key = keys.setup_key(ward, bed)
    return peer.declare_queryable(key, lambda query: query.reply(key, setup_data))


def start_estimator(service, bus_args):
    p = service(
        "estimator",
        "--ward",
        WARD,
        "--history-batches",
        "0",
        "--status-period-s",
        "0.5",
        "--max-pending-batches",
        "1000",
        *bus_args,
    )
    return p


def wait_estimator_subscribed(peer) -> None:
    """The estimator declares its subscribers before its liveliness token: once the token is seen here,
    the subscriptions are known here too (the logger's subscription alone would match the raw key)."""

    def alive() -> bool:
        return any(
            r.ok is not None for r in peer.liveliness().get(keys.service_alive_expr(WARD, "estimator"), timeout=0.5)
        )

    wait_for(alive, 30, what="the estimator's liveliness token")
    wait_subscribed(peer, keys.raw_key(WARD, BED), 30)
