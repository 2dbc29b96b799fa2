"""Synthetic estimator output for the viewer's tests and benchmark: plausible batches of a training set.

Not a model: θ follows a smooth flexion-extension cycle, the band force grows with θ, muscle forces
and activations follow the flexors' load. Enough to see every plot move and to exercise every field.
"""

from __future__ import annotations

import math

import numpy as np

from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.messages.batches import MUSCLE_QUANTITIES, Samples, muscle_batch
from musclemon.viewer.paths import MUSCLES

REP_PERIOD_S = 3.0
THETA_MIN_RAD = math.radians(40.0)
THETA_MAX_RAD = math.radians(130.0)
_FLEXOR = np.array([m in ("BRA", "BRD", "BICl", "BICs") for m in MUSCLES])
_SHARE = np.array([0.05, 0.05, 0.05, 0.40, 0.08, 0.20, 0.22])  # of the flexor load, MUSCLES order


def trajectory(t_s: np.ndarray, *, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ (rad), ω (rad/s) and band force (N) at times ``t_s`` (s), all shape (n,)."""
    w = 2 * math.pi / REP_PERIOD_S
    mid, amp = (THETA_MAX_RAD + THETA_MIN_RAD) / 2, (THETA_MAX_RAD - THETA_MIN_RAD) / 2
    theta = mid - amp * np.cos(w * t_s + phase)
    omega = amp * w * np.sin(w * t_s + phase)
    force = 4.0 + 20.0 * (theta - THETA_MIN_RAD) / (THETA_MAX_RAD - THETA_MIN_RAD)
    return theta, omega, force


def kinematics(
    ward: str,
    bed: str,
    *,
    seq0: int,
    n: int,
    t0_ns: int,
    rate_hz: float = 100.0,
    mode: int = pb.GENERATION_MODE_TEST,
    flags: np.ndarray | None = None,
    batch_seq: int = 0,
    force_n: np.ndarray | None = None,
) -> pb.KinematicsBatch:
    """A kinematics batch of ``n`` samples from ``t0_ns`` (host = device time + 1 s)."""
    dt_ns = round(1e9 / rate_hz)
    t = t0_ns + dt_ns * np.arange(n, dtype=np.int64)
    theta, omega, force = trajectory((t - t0_ns + seq0 * dt_ns) / 1e9, phase=_phase(bed))
    if force_n is not None:
        force = np.asarray(force_n, dtype=float)
    return pb.KinematicsBatch(
        header=codec.make_header(
            pb.KinematicsBatch, ward=ward, bed=bed, source="estimator/test", mode=mode, batch_seq=batch_seq
        ),
        device_session=1,
        seq=list(range(seq0, seq0 + n)),
        t_device_ns=(t - 1_000_000_000).tolist(),
        t_host_ns=t.tolist(),
        theta_rad=theta.tolist(),
        omega_rad_s=omega.tolist(),
        alpha_rad_s2=np.zeros(n).tolist(),
        band_length_m=(0.9 + 0.01 * force).tolist(),
        band_rate_m_s=(0.01 * omega).tolist(),
        rope_force_n=force.tolist(),
        rope_power_w=(-force * 0.01 * omega).tolist(),
        flags=(np.zeros(n, dtype=np.uint32) if flags is None else np.asarray(flags, dtype=np.uint32)).tolist(),
    )


def muscles(
    ward: str,
    bed: str,
    *,
    seq0: int,
    n: int,
    t0_ns: int,
    rate_hz: float = 100.0,
    mode: int = pb.GENERATION_MODE_TEST,
    load_scale: float = 1.0,
    batch_seq: int = 0,
) -> pb.MuscleBatch:
    """A muscle batch matching :func:`kinematics` (same seq and times); ``load_scale`` scales forces."""
    dt_ns = round(1e9 / rate_hz)
    t = t0_ns + dt_ns * np.arange(n, dtype=np.int64)
    theta, omega, force = trajectory((t - t0_ns + seq0 * dt_ns) / 1e9, phase=_phase(bed))
    load = 10.0 * force * load_scale  # N of muscle force per N of band force (lever ratio)
    cols: dict[str, list[np.ndarray]] = {q: [] for q in MUSCLE_QUANTITIES}
    for j in range(len(MUSCLES)):
        f = load * _SHARE[j] if _FLEXOR[j] else 2.0 + 0.5 * np.abs(omega)
        v = (-1 if _FLEXOR[j] else 1) * 0.02 * omega * (1 + 0.1 * j)
        act = np.clip(f / 400.0, 0, 1)
        for q, a in (
            ("mt_length_m", 0.3 - 0.02 * theta),
            ("moment_arm_m", np.full(n, 0.03)),
            ("force_n", f),
            ("active_n", 0.9 * f),
            ("passive_n", 0.1 * f),
            ("fiber_length_m", 0.1 + 0.01 * theta),
            ("fiber_velocity_m_s", v),
            ("activation", act),
            ("active_power_w", 0.9 * f * v),
            ("passive_power_w", 0.1 * f * v),
            ("work_j", np.zeros(n)),
            ("fiber_length_change_m", 0.01 * (theta - THETA_MIN_RAD)),
        ):
            cols[q].append(np.broadcast_to(a, (n,)))
    return muscle_batch(
        header=codec.make_header(
            pb.MuscleBatch, ward=ward, bed=bed, source="estimator/test", mode=mode, batch_seq=batch_seq
        ),
        samples=Samples(1, np.arange(seq0, seq0 + n), t - 1_000_000_000, t),
        muscle_names=MUSCLES,
        quantities={q: np.stack(c, axis=1) for q, c in cols.items()},  # (n, muscles)
        solver_status=np.full(n, pb.SOLVER_STATUS_SOLVED),
        moment_residual_nm=np.zeros(n),
        flags=np.zeros(n, np.uint32),
    )


def repetition(
    ward: str,
    bed: str,
    *,
    rep_index: int,
    velocity_loss_pct: float,
    t_end_device_ns: int,
    mode: int = pb.GENERATION_MODE_TEST,
) -> pb.Summary:
    return pb.Summary(
        header=codec.make_header(pb.Summary, ward=ward, bed=bed, source="estimator/test", mode=mode),
        repetition=pb.RepetitionSummary(
            set_index=1,
            rep_index=rep_index,
            t_start_device_ns=t_end_device_ns - 3_000_000_000,
            t_end_device_ns=t_end_device_ns,
            range_of_motion_rad=THETA_MAX_RAD - THETA_MIN_RAD,
            peak_concentric_omega_rad_s=1.5,
            mean_concentric_omega_rad_s=0.9,
            velocity_loss_pct=velocity_loss_pct,
            time_under_tension_s=2.8,
            peak_rope_force_n=24.0,
        ),
    )


def bed_status(ward: str, bed: str, counters: dict[str, int]) -> pb.Status:
    msg = pb.Status(
        header=codec.make_header(pb.Status, ward=ward, bed=bed, source="acquisition/test"),
        service="acquisition",
        instance="test",
        level=pb.LEVEL_INFO,
        text="ok",
    )
    msg.counters.update(counters)
    return msg


def estimator_status(ward: str, instance: str, beds: list[str]) -> pb.Status:
    return pb.Status(
        header=codec.make_header(pb.Status, ward=ward, source=f"estimator/{instance}"),
        service="estimator",
        instance=instance,
        level=pb.LEVEL_INFO,
        text="ok",
        beds=beds,
    )


def setup_message(ward: str, bed: str) -> pb.Setup:
    import hashlib

    from musclemon.data import default_setup_path

    text = default_setup_path().read_text(encoding="utf-8")
    return pb.Setup(
        header=codec.make_header(pb.Setup, ward=ward, bed=bed, source="acquisition/test"),
        toml=text,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        revision=1,
        origin="test",
    )


def _phase(bed: str) -> float:
    """A per-bed phase (rad), the same in every process."""
    return (sum(map(ord, bed)) % 7) / 7.0 * 2 * math.pi
