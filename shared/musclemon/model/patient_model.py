"""The patient's musculoskeletal model as the estimator sees it: architecture, forearm segment, geometry.

``build_patient_model(setup)`` loads the model file, scales it to the setup's L1/L2 (docs/adr/0021),
sets the forearm rotation from the setup, re-derives the tendon slack lengths Table 1 cannot give on
these paths (docs/adr/0022), computes the forearm segment from the body mass (Winter 2009) and
tabulates Ψ4 (eq. 7). ``PatientModel.geometry`` is the fast path (piecewise cubics);
``exact_geometry`` recomputes the obstacle-set paths.

Frames (docs/model.md, "Frames"): the model's thorax frame is MoBL's (x anterior, y superior, z to the
right). The EJAEM's sagittal frame (paper Fig. 3; x along the bed towards the feet, y up, origin at the
elbow) is the thorax frame turned so that its z is the elbow axis and its x the forearm's long axis at
full extension; for a supine patient thorax +x (anterior) is up, so sagittal y ≈ thorax x and
sagittal x ≈ −thorax y. ``thorax_to_sagittal`` returns the rotation and origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.interpolate import Akima1DInterpolator

from musclemon.errors import ModelError
from musclemon.model.anthropometry import GENERIC_BODY_MASS_KG, ForearmSegment, forearm_segment
from musclemon.model.architecture import FitChange, MuscleArchitecture, fit_to_paths, table1_si, validate
from musclemon.model.geometry_table import GeometryTable, build_table, max_table_error
from musclemon.model.moment_arms import moment_arms
from musclemon.model.msm import MUSCLES, THETA_MAX_RAD, ElbowModel, load_model
from musclemon.model.paths import path_geometry, polylines, pose
from musclemon.model.scaling import REFERENCE_POSTURE_RAD, scale_architecture, scale_model

if TYPE_CHECKING:
    from musclemon.bedsetup import BedSetup

__all__ = [
    "GROUPS",
    "MUSCLES",
    "ForearmSegment",
    "GeometrySample",
    "MuscleArchitecture",
    "PatientModel",
    "build_patient_model",
]

GROUPS: dict[int, tuple[str, ...]] = {1: ("BICs", "BICl"), 2: ("TRClg", "TRClt", "TRCm"), 3: ("BRD",), 4: ("BRA",)}
"""Muscle groups of the paper's Fig. 13 (fibre-velocity group means)."""


@dataclass(frozen=True)
class GeometrySample:
    """Muscle geometry at n samples of θ; every array has shape (n_samples, 7), SI, MUSCLES order.

    Attributes
    ----------
    mt_length_m : muscle-tendon length l_mt (m), eq. (7).
    moment_arm_m : the paper's moment arm (m): distance between the sagittally projected line of
        action and the elbow axis (Fig. 6b), + flexion.
    excursion_moment_arm_m : tendon-excursion moment arm −dl_mt/dθ (m), + flexion.
    dl_dtheta_m : dl_mt/dθ (m/rad); with ω gives dl_mt/dt of eq. (9).
    """

    mt_length_m: np.ndarray
    moment_arm_m: np.ndarray
    excursion_moment_arm_m: np.ndarray
    dl_dtheta_m: np.ndarray


def myoarm_pro_sup_rad(forearm_rotation_rad: float) -> float:
    """MyoArm's ``pro_sup`` for the setup's forearm rotation (+ supination): MyoArm's sign is the opposite.

    Evidence (tests/shared/model/test_model_geometry.py): both biceps heads, which supinate, shorten as pro_sup falls.
    """
    return -float(forearm_rotation_rad)


class PatientModel:
    """Muscle geometry and architecture of one (scaled) patient. Build it with :func:`build_patient_model`."""

    def __init__(
        self,
        model: ElbowModel,
        muscles: tuple[MuscleArchitecture, ...],
        forearm: ForearmSegment,
        *,
        forearm_rotation_rad: float = 0.0,
        side: str = "right",
        fitted: tuple[FitChange, ...] = (),
        table_step_deg: float = 0.25,
    ) -> None:
        validate(muscles)
        self.model = model
        self.muscles = muscles
        self.forearm = forearm
        self.forearm_rotation_rad = float(forearm_rotation_rad)
        self.side = side
        self.fitted = fitted
        self.theta_min_rad = 0.0
        self.theta_max_rad = THETA_MAX_RAD
        self._psi = myoarm_pro_sup_rad(forearm_rotation_rad)
        self._centre = model.elbow_centre_humerus_m
        self._axis = model.elbow_axis_humerus
        self.table: GeometryTable = build_table(
            self._exact3, self.theta_min_rad, self.theta_max_rad, step_deg=table_step_deg
        )
        self._loa: Akima1DInterpolator | None = None

    @cached_property
    def table_error(self) -> dict[str, float]:
        """The table's largest errors against the exact geometry (:func:`max_table_error`); measured when first
        asked for, as it costs a second exact evaluation that building a bed's chain does not need."""
        return max_table_error(self.table, self._exact3)

    # ---- inputs ----------------------------------------------------------------------------------

    def check_theta(self, theta_rad: np.ndarray) -> np.ndarray:
        """θ as a float (n,) array; ModelError naming the first bad value (NaN, inf, out of range)."""
        th = np.asarray(theta_rad, dtype=float).reshape(-1)
        if th.size and not (th.min() >= self.theta_min_rad and th.max() <= self.theta_max_rad):
            bad = th[~np.isfinite(th)]
            if bad.size:
                raise ModelError(f"elbow angle must be a finite number, got {float(bad[0])!r} rad")
            out = float(th[(th < self.theta_min_rad) | (th > self.theta_max_rad)][0])
            raise ModelError(
                f"elbow angle {out!r} rad ({math.degrees(out):.2f} deg) is outside the model's range"
                f" {self.theta_min_rad:g}..{self.theta_max_rad:.6f} rad (0-150 deg)"
            )
        return th

    # ---- geometry --------------------------------------------------------------------------------

    def geometry(self, theta_rad: np.ndarray) -> GeometrySample:
        """Ψ4 tables at θ (n,) rad: fast, vectorized; errors against the exact geometry in ``table_error``."""
        v = self.table.evaluate(self.check_theta(theta_rad))
        return GeometrySample(v[:, 0:7], v[:, 7:14], v[:, 14:21], v[:, 21:28])

    def exact_geometry(self, theta_rad: np.ndarray) -> GeometrySample:
        """The obstacle-set geometry computed from the model at θ (n,) rad."""
        th = self.check_theta(theta_rad)
        length, paper, exc = self._exact3(th)
        return GeometrySample(length, paper, exc, -exc)

    def axial_fraction(self, theta_rad: np.ndarray) -> np.ndarray:
        """Component of each muscle's unit line of action along the elbow axis (the paper's e''), (n, 7)."""
        g = path_geometry(self.model, self.check_theta(theta_rad), self._psi)
        return moment_arms(g.a_m, g.b_m, self._centre, self._axis).axial_fraction

    def line_of_action(self, theta_rad: np.ndarray, *, exact: bool = False) -> np.ndarray:
        """Unit lines of action (n, 7, 3) in the EJAEM's sagittal frame: the pull on the forearm at its
        first forearm path point (x along the bed, y up, z the elbow axis; z is the paper's e'' part).

        Tabulated like Ψ4 (modified Akima cubics on the 0.25° grid, renormalized) unless ``exact``.
        """
        th = self.check_theta(theta_rad)
        if exact:
            return self._loa_exact(th)
        if self._loa is None:
            knots = self.table.theta0_rad + self.table.step_rad * np.arange(self.table.n_intervals + 1)
            self._loa = Akima1DInterpolator(knots, self._loa_exact(knots).reshape(-1, 21), method="makima")
        u = self._loa(th).reshape(-1, 7, 3)
        return u / np.linalg.norm(u, axis=-1, keepdims=True)

    def _loa_exact(self, th: np.ndarray) -> np.ndarray:
        g = path_geometry(self.model, th, self._psi)
        u = g.a_m - g.b_m
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        rot, _ = self.thorax_to_sagittal()
        return u @ (rot @ self.model.bodies["humerus"].rot).T

    def _exact3(self, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = path_geometry(self.model, th, self._psi)
        ma = moment_arms(g.a_m, g.b_m, self._centre, self._axis)
        return g.mt_length_m, ma.paper_m, ma.excursion_m

    # ---- frames and drawing ------------------------------------------------------------------------

    def thorax_to_sagittal(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, o): a thorax-frame point p (m) is ``R @ (p − o)`` in the EJAEM's sagittal frame.

        Sagittal z = elbow axis, x = elbow→wrist direction at θ = 0 projected normal to z, y = z × x
        (up for the supine patient); o = elbow centre. For a left arm the thorax z is mirrored first.
        """
        rh, oh = self.model.bodies["humerus"].rot, self.model.bodies["humerus"].pos_m
        z = rh @ self._axis
        wrist0 = pose(self.model, np.zeros(1), self._psi).point("ulna", self.model.wrist_m)[0]
        x = rh @ (wrist0 - self._centre)
        x = x - (x @ z) * z
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z])
        origin = rh @ self._centre + oh
        if self.side == "left":
            m = np.diag([1.0, 1.0, -1.0])
            rot, origin = m @ rot @ m, m @ origin
        return rot, origin

    def arm_polylines(self, theta_rad: float, *, frame: str = "thorax") -> dict[str, np.ndarray]:
        """Bones (``humerus``, ``ulna``, ``radius``) and the 7 muscle paths at one angle.

        Returns name → (k, 3) points in metres, in the thorax frame (``frame="thorax"``; a left arm is
        mirrored in z) or the EJAEM's sagittal frame (``frame="sagittal"``).
        """
        th = float(self.check_theta(np.array([theta_rad]))[0])
        rh, oh = self.model.bodies["humerus"].rot, self.model.bodies["humerus"].pos_m
        mirror = np.array([1.0, 1.0, -1.0 if self.side == "left" else 1.0])
        out = {k: ((v @ rh.T) + oh) * mirror for k, v in polylines(self.model, th, self._psi).items()}
        if frame == "sagittal":
            rot, origin = self.thorax_to_sagittal()
            return {k: (v - origin) @ rot.T for k, v in out.items()}
        if frame != "thorax":
            raise ModelError(f"frame must be 'thorax' or 'sagittal', got {frame!r}")
        return out

    def __repr__(self) -> str:
        su, sf = self.model.scale
        return (
            f"PatientModel(scale humerus {su:.3f}, forearm {sf:.3f}, rotation"
            f" {math.degrees(self.forearm_rotation_rad):.1f} deg, forearm {self.forearm.mass_kg:.2f} kg)"
        )


@lru_cache(maxsize=1)
def _generic() -> tuple[ElbowModel, tuple[MuscleArchitecture, ...], tuple[FitChange, ...], np.ndarray]:
    """Generic model, Table 1 fitted to its paths (ADR 0024, neutral rotation), l_mt at the reference posture."""
    model = load_model()
    th = np.radians(np.arange(0.0, 150.0 + 1e-9, 0.5))
    lmt = path_geometry(model, th, 0.0).mt_length_m
    arch, changed = fit_to_paths(lmt, table1_si())
    ref = path_geometry(model, np.array([REFERENCE_POSTURE_RAD]), 0.0).mt_length_m[0]
    return model, arch, tuple(changed), ref


@lru_cache(maxsize=256)
def _build(l1_m: float | None, l2_m: float | None, mass_kg: float, rotation_rad: float, side: str) -> PatientModel:
    model, arch, changed, ref = _generic()
    if l1_m is not None and l2_m is not None:
        model = scale_model(model, humerus_length_m=l2_m, forearm_length_m=l1_m)
        scaled = path_geometry(model, np.array([REFERENCE_POSTURE_RAD]), 0.0).mt_length_m[0]
        arch = scale_architecture(arch, ref, scaled)
    forearm = forearm_segment(mass_kg, model.forearm_length_m)
    return PatientModel(model, arch, forearm, forearm_rotation_rad=rotation_rad, side=side, fitted=changed)


def build_patient_model(setup: BedSetup | None = None) -> PatientModel:
    """The model of one patient; ``None`` gives the generic model (MyoArm size, 70 kg, neutral rotation).

    Models are cached by (L1, L2, body mass, forearm rotation, side): beds with equal patients share one.
    """
    if setup is None:
        return _build(None, None, GENERIC_BODY_MASS_KG, 0.0, "right")
    g, p = setup.geometry, setup.patient
    return _build(float(g.l1_m), float(g.l2_m), float(p.body_mass_kg), float(p.forearm_rotation_rad), p.side)


def with_architecture(pm: PatientModel, **changes: float) -> PatientModel:
    """A copy of ``pm`` whose muscle ``name`` gets ``field=value`` changes, e.g. for tests of bad input.

    Keys are ``"<muscle>__<field>"``, e.g. ``with_architecture(pm, BRA__pcsa_m2=0.0)`` (raises ModelError).
    """
    muscles = list(pm.muscles)
    for key, value in changes.items():
        name, field = key.split("__")
        k = MUSCLES.index(name)
        muscles[k] = replace(muscles[k], **{field: value})
    return PatientModel(
        pm.model,
        tuple(muscles),
        pm.forearm,
        forearm_rotation_rad=pm.forearm_rotation_rad,
        side=pm.side,
        fitted=pm.fitted,
    )
