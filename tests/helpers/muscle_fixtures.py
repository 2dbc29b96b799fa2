"""Test helpers of the muscle-model tests: a synthetic geometry with the PatientModel interface, and trials.

The synthetic model keeps the tests of static optimization, the Hill model and the summaries independent of
the real musculoskeletal geometry (tested on its own): its paths are smooth closed-form functions of θ, with a
paper moment arm that differs from the excursion moment arm on purpose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from musclemon.ejaem.band import BandModel
from musclemon.ejaem.geometry import band_length_m

NAMES = ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
# Table 1: PCSA cm², l0 cm, tendon slack cm, F0 N, pennation deg
_TABLE1 = (
    (19.07, 15.24, 19.05, 629.21, 15.0),
    (38.45, 6.17, 19.64, 1268.87, 15.0),
    (18.78, 4.90, 12.19, 619.67, 15.0),
    (25.88, 10.28, 1.75, 853.90, 15.0),
    (3.08, 27.03, 6.04, 101.58, 5.0),
    (11.91, 15.36, 22.93, 392.91, 10.0),
    (13.99, 13.07, 22.98, 461.76, 10.0),
)
# excursion moment arm r(θ) = r0 + r1 sin θ (m, + flexion)
_R0 = np.array([-0.021, -0.019, -0.019, 0.006, 0.012, 0.015, 0.015])
_R1 = np.array([0.002, 0.001, 0.001, 0.015, 0.045, 0.025, 0.025])


@dataclass(frozen=True)
class Arch:
    name: str
    pcsa_m2: float
    f0_n: float
    l0_m: float
    v0_m_s: float
    tendon_slack_m: float
    pennation_rad: float


@dataclass(frozen=True)
class Forearm:
    mass_kg: float = 1.54
    com_from_elbow_m: float = 0.184
    inertia_about_elbow_kg_m2: float = 0.0765


@dataclass(frozen=True)
class Geometry:
    mt_length_m: np.ndarray
    moment_arm_m: np.ndarray
    excursion_moment_arm_m: np.ndarray
    dl_dtheta_m: np.ndarray


class SyntheticModel:
    """PatientModel-like: l_mt(θ) = l_ref − r0 (θ − θ_ref) + r1 (cos θ − cos θ_ref), so −dl/dθ = r0 + r1 sin θ.

    Each path is at l0 cos φ + slack (optimal fibre length) at θ_ref = 70°. The paper moment arm is the
    excursion one divided by |e'| = 0.97: the distance of the projected line r' = r_exc / |e'| is never
    shorter than the moment about the axis per newton (docs/model.md).
    """

    theta_min_rad = 0.0
    theta_max_rad = math.radians(150.0)

    def __init__(self, pcsa_scale: np.ndarray | None = None) -> None:
        scale = np.ones(7) if pcsa_scale is None else np.asarray(pcsa_scale, float)
        self.muscles = tuple(
            Arch(n, a * 1e-4 * s, f0, l0 * 1e-2, 10 * l0 * 1e-2, lts * 1e-2, math.radians(p))
            for n, (a, l0, lts, f0, p), s in zip(NAMES, _TABLE1, scale, strict=True)
        )
        self.forearm = Forearm()
        ref = math.radians(70.0)
        l0 = np.array([m.l0_m for m in self.muscles])
        cos_p = np.cos([m.pennation_rad for m in self.muscles])
        self._lref = np.array([m.tendon_slack_m for m in self.muscles]) + l0 * cos_p
        self._ref = ref

    def geometry(self, theta_rad: np.ndarray) -> Geometry:
        th = np.asarray(theta_rad, float).reshape(-1)[:, None]
        length = self._lref - _R0 * (th - self._ref) + _R1 * (np.cos(th) - math.cos(self._ref))
        r = _R0 + _R1 * np.sin(th)
        return Geometry(length, r / 0.97, r, -r)

    exact_geometry = geometry


def cosine_trial(
    setup,
    *,
    rate_hz: float = 80.0,
    reps: int = 3,
    sets: int = 1,
    up_s: float = 1.6,
    down_s: float = 2.0,
    top_rad: float = math.radians(125.0),
    slow_down: float = 0.0,
    rest_s: float = 6.0,
    lead_s: float = 2.0,
    hold_top_s: float = 0.3,
    hold_bottom_s: float = 0.7,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A trial of ``sets`` × ``reps`` cosine-shaped repetitions; returns (t_s, θ_rad, force_n).

    The forearm starts 8° below the taut angle θ0 (band slack) and rises to ``top_rad``; each repetition's
    concentric phase is ``slow_down`` × its index slower (velocity loss).
    """
    g = setup.geometry
    band = BandModel.from_setup(setup)
    lo = setup.taut_angle_rad - math.radians(8.0)
    t_list: list[float] = []
    th_list: list[float] = []
    t = 0.0

    def add(duration: float, f) -> None:
        nonlocal t
        k = round(duration * rate_hz)
        for i in range(k):
            t_list.append(t)
            th_list.append(f(i / k))
            t += 1.0 / rate_hz

    add(lead_s, lambda u: lo)
    for _ in range(sets):
        for r in range(reps):
            add(up_s * (1.0 + slow_down * r), lambda u: lo + (top_rad - lo) * (1 - math.cos(math.pi * u)) / 2)
            add(hold_top_s, lambda u: top_rad)
            add(down_s, lambda u: top_rad - (top_rad - lo) * (1 - math.cos(math.pi * u)) / 2)
            add(hold_bottom_s, lambda u: lo)
        add(rest_s, lambda u: lo)
    ts = np.array(t_list)
    th = np.array(th_list)
    force = band.force_n(band_length_m(th, g))
    return ts, th, force
