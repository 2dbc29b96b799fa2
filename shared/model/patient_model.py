"""The patient's musculoskeletal model as the estimator sees it (interface; geometry being filled in).

FIRST VERSION: the geometry below is a placeholder (linear l_mt(θ), constant moment arms of the right
size and sign) so that the static optimization can be written against the interface. The names,
shapes and units are final; the numbers will be replaced by the obstacle-set geometry of MyoArm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from musclemon.errors import ModelError

if TYPE_CHECKING:
    from musclemon.bedsetup import BedSetup

MUSCLES: tuple[str, ...] = ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
GROUPS: dict[int, tuple[str, ...]] = {1: ("BICs", "BICl"), 2: ("TRClg", "TRClt", "TRCm"), 3: ("BRD",), 4: ("BRA",)}


@dataclass(frozen=True)
class MuscleArchitecture:
    """One muscle part's Hill-model parameters in SI (paper Table 1)."""

    name: str
    pcsa_m2: float
    f0_n: float
    l0_m: float
    v0_m_s: float
    tendon_slack_m: float
    pennation_rad: float


@dataclass(frozen=True)
class ForearmSegment:
    """Forearm + hand as one rigid body rotating about the elbow axis."""

    mass_kg: float
    com_from_elbow_m: float
    inertia_about_elbow_kg_m2: float


@dataclass(frozen=True)
class GeometrySample:
    """Muscle geometry at n samples of θ; every array has shape (n_samples, 7), SI, MUSCLES order."""

    mt_length_m: np.ndarray
    moment_arm_m: np.ndarray
    excursion_moment_arm_m: np.ndarray
    dl_dtheta_m: np.ndarray


# Placeholder numbers (l_mt at θ = 0, m; moment arm, m, + flexion).
_L_AT_0 = np.array([0.30, 0.20, 0.19, 0.14, 0.32, 0.45, 0.42])
_R = np.array([-0.020, -0.020, -0.020, 0.015, 0.050, 0.035, 0.035])
_TABLE1 = (
    # name, PCSA cm², l0 cm, slack cm, F0 N, pennation deg
    ("TRClg", 19.07, 15.24, 19.05, 629.21, 15.0),
    ("TRClt", 38.45, 6.17, 19.64, 1268.87, 15.0),
    ("TRCm", 18.78, 4.90, 12.19, 619.67, 15.0),
    ("BRA", 25.88, 10.28, 1.75, 853.90, 15.0),
    ("BRD", 3.08, 27.03, 6.04, 101.58, 5.0),
    ("BICl", 11.91, 15.36, 22.93, 392.91, 10.0),
    ("BICs", 13.99, 13.07, 22.98, 461.76, 10.0),
)


class PatientModel:
    """Muscle geometry and architecture of one patient (scaled model)."""

    def __init__(self, muscles: tuple[MuscleArchitecture, ...], forearm: ForearmSegment) -> None:
        self.muscles = muscles
        self.forearm = forearm
        self.theta_min_rad = 0.0
        self.theta_max_rad = math.radians(150.0)

    def _check(self, theta_rad: np.ndarray) -> np.ndarray:
        th = np.asarray(theta_rad, dtype=float).reshape(-1)
        if not np.all(np.isfinite(th)):
            raise ModelError(f"elbow angle must be finite, got {th[~np.isfinite(th)][0]!r} rad")
        bad = (th < self.theta_min_rad - 1e-9) | (th > self.theta_max_rad + 1e-9)
        if np.any(bad):
            raise ModelError(f"elbow angle {th[bad][0]!r} rad is outside the model's range 0..{self.theta_max_rad:.4f}")
        return th

    def geometry(self, theta_rad: np.ndarray) -> GeometrySample:
        th = self._check(theta_rad)
        n = th.shape[0]
        length = _L_AT_0[None, :] - _R[None, :] * th[:, None]
        r = np.broadcast_to(_R, (n, 7)).copy()
        return GeometrySample(length, r, r.copy(), -r)

    def exact_geometry(self, theta_rad: np.ndarray) -> GeometrySample:
        return self.geometry(theta_rad)

    def arm_polylines(self, theta_rad: float) -> dict[str, np.ndarray]:
        th = float(self._check(np.array([theta_rad]))[0])
        hum = np.array([[0.0, 0.0, 0.0], [0.0, -0.29, 0.0]])
        fore = np.array([[0.0, -0.29, 0.0], [0.25 * math.sin(th), -0.29 - 0.25 * math.cos(th), 0.0]])
        out = {"humerus": hum, "ulna": fore, "radius": fore + np.array([0.0, 0.0, 0.02])}
        for name in MUSCLES:
            out[name] = np.array([[0.0, -0.1, 0.0], fore[1] * 0.2 + fore[0] * 0.8])
        return out


@lru_cache(maxsize=512)
def build_patient_model(setup: BedSetup | None = None) -> PatientModel:
    """The model of one patient (None = the generic model). Cached: equal setups share one model."""
    muscles = tuple(
        MuscleArchitecture(n, a * 1e-4, f0, l0 * 1e-2, 10 * l0 * 1e-2, lts * 1e-2, math.radians(p))
        for n, a, l0, lts, f0, p in _TABLE1
    )
    mass = 70.0 if setup is None else setup.patient.body_mass_kg
    l1 = 0.27 if setup is None else setup.geometry.l1_m
    m = 0.022 * mass
    forearm = ForearmSegment(m, 0.682 * l1, m * (0.827 * l1) ** 2)
    return PatientModel(muscles, forearm)
