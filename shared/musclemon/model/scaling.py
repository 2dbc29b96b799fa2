"""Scale the generic model to a patient's measured segment lengths (docs/adr/0021-patient-scaling.md).

* The humerus (with the scapular path points carried in its frame, its obstacles and the elbow centre)
  is scaled uniformly by ``s_u = L2 / L2_model`` (L2: shoulder to elbow centre).
* The ulna and radius (their path points, the radius's origin, the wrist) by ``s_f = L1 / L1_model``
  (L1: elbow centre to wrist centre).
* Obstacle radii scale with their body (all elbow obstacles are on the humerus).
* l0 and the tendon slack length of each muscle are scaled by the same factor, the ratio of the scaled to
  the generic muscle-tendon length at the reference posture (elbow at 90°, OpenSim's ratio-preserving
  rule), so that each fibre keeps its normalized operating range.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from musclemon.errors import ModelError
from musclemon.model.architecture import MuscleArchitecture
from musclemon.model.msm import ElbowModel, MusclePath, Obstacle, PathPoint, PathWrap

REFERENCE_POSTURE_RAD = math.pi / 2
"""Elbow angle at which muscle-tendon lengths are compared for scaling l0 and slack."""


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def scale_model(model: ElbowModel, *, humerus_length_m: float, forearm_length_m: float) -> ElbowModel:
    """The model with the humerus scaled to ``humerus_length_m`` and the forearm to ``forearm_length_m``."""
    for name, v in (("humerus (L2)", humerus_length_m), ("forearm (L1)", forearm_length_m)):
        if not (math.isfinite(v) and 0.1 < v < 0.6):
            raise ModelError(f"{name} length must be 0.1-0.6 m to scale the model, got {v!r} m")
    su = humerus_length_m / model.humerus_length_m
    sf = forearm_length_m / model.forearm_length_m
    fac = {"humerus": su, "ulna": sf, "radius": sf}
    b = model.bodies
    bodies = {
        "humerus": b["humerus"],
        "ulna": replace(b["ulna"], pos_m=_ro(b["ulna"].pos_m * su)),
        "radius": replace(b["radius"], pos_m=_ro(b["radius"].pos_m * sf)),
    }
    elbow = replace(model.elbow, centre_m=_ro(model.elbow.centre_m * sf))
    radioulnar = replace(model.radioulnar, centre_m=_ro(model.radioulnar.centre_m * sf))
    obstacles = {
        k: Obstacle(o.name, o.kind, o.body, o.radius_m * fac[o.body], _ro(o.pos_m * fac[o.body]), o.rot)
        for k, o in model.obstacles.items()
    }
    muscles = []
    for mp in model.muscles:
        els: list[PathPoint | PathWrap] = []
        for e in mp.elements:
            if isinstance(e, PathPoint):
                els.append(PathPoint(e.body, _ro(e.pos_m * fac[e.body]), e.label))
            else:
                s = fac[model.obstacles[e.obstacle].body]
                els.append(PathWrap(e.obstacle, None if e.side_m is None else _ro(e.side_m * s)))
        muscles.append(MusclePath(mp.name, mp.source_name, tuple(els)))
    return ElbowModel(
        bodies,
        elbow,
        radioulnar,
        obstacles,
        tuple(muscles),
        _ro(model.wrist_m * sf),
        model.source,
        model.check,
        (su, sf),
    )


def scale_architecture(
    arch: tuple[MuscleArchitecture, ...], generic_mt_m: np.ndarray, scaled_mt_m: np.ndarray
) -> tuple[MuscleArchitecture, ...]:
    """Scale l0, v0 (= 10 l0) and slack by l_mt,scaled / l_mt,generic at the reference posture ((7,) each)."""
    out = []
    for a, g, s in zip(arch, generic_mt_m, scaled_mt_m, strict=True):
        r = float(s / g)
        out.append(replace(a, l0_m=a.l0_m * r, v0_m_s=a.v0_m_s * r, tendon_slack_m=a.tendon_slack_m * r))
    return tuple(out)
