"""Forearm-and-hand mass, centre of mass (the paper's point E) and inertia from body mass.

Uses the "forearm and hand" row of Winter's anthropometric table (from Dempster 1955): segment from the
elbow axis to the ulnar styloid (the wrist), mass 0.022 × body mass, centre of mass at 0.682 of the
segment length from the elbow, radius of gyration 0.827 of the segment length about the proximal end.
The segment length is the patient's L1 (elbow to wrist, docs/adr/0021-patient-scaling.md).

References
----------
Winter DA. Biomechanics and Motor Control of Human Movement, 4th ed. Wiley; 2009. Table 4.1.
doi:10.1002/9780470549148
Dempster WT. Space requirements of the seated operator. WADC-TR-55-159, Wright-Patterson AFB; 1955.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from musclemon.errors import ModelError

MASS_FRACTION = 0.022
COM_FRACTION = 0.682
GYRATION_PROXIMAL_FRACTION = 0.827
GENERIC_BODY_MASS_KG = 70.0
"""Body mass of the generic model (used when no setup is given)."""


@dataclass(frozen=True)
class ForearmSegment:
    """Forearm + hand as one rigid body rotating about the elbow axis.

    Attributes
    ----------
    mass_kg : segment mass, kg.
    com_from_elbow_m : distance of the centre of mass (point E) from the elbow axis along the forearm, m.
    inertia_about_elbow_kg_m2 : moment of inertia about the elbow axis, kg m² (the [I] of eq. 5).
    """

    mass_kg: float
    com_from_elbow_m: float
    inertia_about_elbow_kg_m2: float


def forearm_segment(body_mass_kg: float, forearm_length_m: float) -> ForearmSegment:
    """Winter's forearm-and-hand segment for a body mass (kg) and elbow-to-wrist length (m)."""
    if not (math.isfinite(body_mass_kg) and body_mass_kg > 0):
        raise ModelError(f"body mass must be positive, got {float(body_mass_kg):g} kg")
    if not (math.isfinite(forearm_length_m) and 0.1 < forearm_length_m < 0.6):
        raise ModelError(f"forearm length must be 0.1-0.6 m, got {float(forearm_length_m):g} m")
    m = MASS_FRACTION * body_mass_kg
    return ForearmSegment(m, COM_FRACTION * forearm_length_m, m * (GYRATION_PROXIMAL_FRACTION * forearm_length_m) ** 2)
