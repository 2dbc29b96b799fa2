"""A simulated patient over several sessions, recorded to real MCAP files by the estimator's own round path
(musclemon.estimator.simulated_session): fatigue grows over sessions 1-3 and recovers over 4-5.

Patient P-0042 trains on bed 2; another patient (P-0007) trains on bed 1 in sessions 1 and 2 (same
recordings), and one recording has only P-0007. Session 4's setup changes in the rest between its sets (a new body
mass, same patient). Session 5 stops during its second set (an incomplete set). The setup's notes carry a
name, which no page may show.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from musclemon.simulate.patient import ExercisePlan

from helpers.paths import EXAMPLE_SETUP

PATIENT = "P-0042"
OTHER = "P-0007"
NAME = "Jane Doe"
DAY_NS = 86_400 * 10**9
T0_NS = 1_797_000_000_000_000_000  # 2026-12-11 14:40 UTC
FATIGUE_PCT = (10.0, 20.0, 30.0, 20.0, 10.0)
PEAK_OMEGA_DEG_S = (120.0, 110.0, 100.0, 110.0, 120.0)
REPS_PER_SET = 4
SETS = 2
ROM_DEG = 80.0


@dataclass(frozen=True)
class Sessions:
    folder: Path
    files: list[Path]  # in session order; the last one is P-0007's only


def setup_toml(patient: str, *, body_mass_kg: float = 70.0) -> str:
    text = EXAMPLE_SETUP.read_text()
    text = text.replace("body_mass_kg = 70.0", f'body_mass_kg = {body_mass_kg}\nid = "{patient}"')
    return text.replace("format_version = 1", f'format_version = 1\nnotes = "patient {NAME}, ward 3"')


def plan(k: int) -> ExercisePlan:
    return ExercisePlan(
        sets=SETS,
        reps_per_set=REPS_PER_SET,
        theta_min_deg=20.0,
        theta_max_deg=20.0 + ROM_DEG,
        peak_omega_deg_s=PEAK_OMEGA_DEG_S[k],
        eccentric_peak_omega_deg_s=PEAK_OMEGA_DEG_S[k] * 0.8,
        hold_top_s=0.1,
        pause_between_reps_s=0.3,
        rest_between_sets_s=12.0,
        lead_in_s=12.0,
        fatigue_velocity_loss_pct=FATIGUE_PCT[k],
    )


def make(folder: Path) -> Sessions:
    from musclemon.estimator.simulated_session import BedSession, record_session

    files = []
    for k in range(len(FATIGUE_PCT)):
        mine = BedSession("2", setup_toml(PATIENT), plan(k), seed=10 + k)
        if k == 3:
            mine = BedSession(
                "2",
                setup_toml(PATIENT),
                plan(k),
                seed=10 + k,
                setup_changes=((37.0, setup_toml(PATIENT, body_mass_kg=72.0)),),
            )
        if k == 4:  # stopped during the second set's third repetition (lead-in, a set of 12.9 s, a 12 s rest)
            mine = BedSession("2", setup_toml(PATIENT), plan(k), seed=10 + k, duration_s=44.5)
        beds = [mine]
        if k < 2:
            beds.append(BedSession("1", setup_toml(OTHER), plan(0), seed=50 + k))
        path = folder / f"musclemon_w3_session{k + 1}.mcap"
        files.append(record_session(path, beds, ward="w3", t0_ns=T0_NS + k * DAY_NS))
    files.append(
        record_session(
            folder / "musclemon_w3_other.mcap",
            [BedSession("1", setup_toml(OTHER), plan(0), seed=60)],
            ward="w3",
            t0_ns=T0_NS + 2 * DAY_NS + 3600 * 10**9,
        )
    )
    return Sessions(folder, files)
