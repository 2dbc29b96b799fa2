"""A fatiguing simulated patient and a prescription for the set-end cue tests (issue 20, part 3)."""

from __future__ import annotations

import hashlib

from musclemon.bedsetup import BedSetup, parse_setup
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb
from musclemon.simulate.patient import ExercisePlan, PatientSimulator

from helpers.batches import raw_batch
from helpers.paths import EXAMPLE_SETUP

RATE_HZ = 100.0
BATCH = 10
STOP_PCT = 25.0
TARGET_ROM_DEG = 70.0
REPS = 4

PRESCRIPTION = f"""
[prescription]
repetitions_per_set = {REPS}
velocity_loss_stop_pct = {STOP_PCT:g}
target_rom_deg = {TARGET_ROM_DEG:g}
"""
SETUP_TOML = EXAMPLE_SETUP.read_text() + PRESCRIPTION
"""examples/bed.toml with a prescription: 4 repetitions, stop at 25 % velocity loss, 70° of motion."""

PLAN = ExercisePlan(
    sets=1,
    reps_per_set=5,
    theta_min_deg=20.0,
    theta_max_deg=100.0,  # the band is taut from θ0 ≈ 38°: about 62° of measured motion, short of 70°
    peak_omega_deg_s=120.0,
    eccentric_peak_omega_deg_s=100.0,
    hold_top_s=0.1,
    pause_between_reps_s=0.3,
    rest_between_sets_s=11.0,  # the segmenter closes a set after 10 s of slack band
    lead_in_s=0.5,
    fatigue_velocity_loss_pct=45.0,  # the fifth repetition 45 % slower than the first: crosses 25 % on the way
)
"""One set of five quick repetitions whose velocity falls steadily, then the rest that ends the set."""


def setup_with_prescription(text: str = SETUP_TOML) -> BedSetup:
    return parse_setup(text, source="examples/bed.toml + [prescription]")


def setup_message(ward: str, bed: str, text: str = SETUP_TOML) -> pb.Setup:
    return pb.Setup(
        header=codec.make_header(pb.Setup, ward=ward, bed=bed, source="acquisition/test"),
        toml=text,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        revision=1,
        origin="examples/bed.toml + [prescription]",
    )


def raw_batches(ward: str, bed: str, *, seconds: float = 27.0, seed: int = 5) -> list[pb.RawBatch]:
    """The plan's first ``seconds`` as the acquisition publishes it: batches of ``BATCH`` samples."""
    setup = setup_with_prescription()
    n = int(seconds * RATE_HZ) // BATCH * BATCH
    block = PatientSimulator(setup, PLAN, rate_hz=RATE_HZ, seed=seed).block(n)
    cuts = [slice(b * BATCH, (b + 1) * BATCH) for b in range(n // BATCH)]
    return [
        raw_batch(
            b,
            block.force_n[sl],
            ward=ward,
            bed=bed,
            source="acquisition/test",
            mode=pb.GENERATION_MODE_TEST,
            session=1,
            device_id="sim",
            rate_hz=RATE_HZ,
            t_device0_ns=1_000_000_000,
            host_offset_ns=1_797_000_000_000_000_000,
            adc_counts=[int(c) for c in block.adc_counts[sl]],
        )
        for b, sl in enumerate(cuts)
    ]
