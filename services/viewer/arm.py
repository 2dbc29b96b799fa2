"""The 3-D arm of a bed (the paper's Figs. 5b and 13): bones, muscle paths coloured by activation, band.

The bones and muscle paths come from the musculoskeletal model,
``musclemon.model.patient_model.build_patient_model(setup).arm_polylines(theta_rad)``; names in
``MUSCLES`` are muscle paths, every other name a bone. When the model cannot give them (module missing,
or an angle outside its range) a plain 2-link arm is drawn from the setup's ruler geometry instead, and
:attr:`ArmDrawer.source` says which one is shown. The band runs from the hand to the anchor D of Fig. 3,
placed in the model's frame from the directions of the forearm at θ = 0 and θ = 90° (eq. 2's frame:
D = S1 along the extended forearm, H across it). Frames are returned in one display frame whatever the
source: elbow at the origin, extended forearm along +x, flexed (90°) forearm along +y, metres.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from musclemon.bedsetup import BedSetup
from musclemon.viewer import paths

log = logging.getLogger(__name__)

REST_COLOR = np.array([90, 90, 160], dtype=float)
"""Muscle colour at activation 0 (a muted blue); activation 1 is full red, as the paper's red muscles."""
FULL_COLOR = np.array([235, 20, 20], dtype=float)
ANGLE_STEP_RAD = math.radians(0.5)
"""Resolution of the drawn arm: half a degree, below what a screen shows."""


def activation_colors(activation: np.ndarray) -> np.ndarray:
    """RGB (n, 3) uint8 colours for activations (n,) in [0, 1] (NaN → grey, others clipped)."""
    a = np.asarray(activation, dtype=float).reshape(-1)
    nan = ~np.isfinite(a)
    a = np.clip(np.where(nan, 0.0, a), 0.0, 1.0)
    rgb = REST_COLOR[None, :] + a[:, None] * (FULL_COLOR - REST_COLOR)[None, :]
    rgb[nan] = 128.0
    return np.rint(rgb).astype(np.uint8)


@dataclass(frozen=True)
class ArmFrame:
    """Bones, muscle paths (MUSCLES order, missing ones absent) and band at one elbow angle, metres."""

    bones: list[np.ndarray]
    bone_names: list[str]
    muscles: list[np.ndarray]
    muscle_names: list[str]
    band: np.ndarray  # (2, 3): hand, anchor D


class ArmDrawer:
    """Arm polylines of one bed at any elbow angle.

    Parameters
    ----------
    setup : the bed's validated setup (ruler geometry, patient), or None for the generic arm.
    """

    def __init__(self, setup: BedSetup | None) -> None:
        self.setup = setup
        self._cache: dict[int, ArmFrame] = {}
        self._model = None
        self.source = "2-link arm from the setup geometry (no musculoskeletal model available)"
        try:
            from musclemon.model.patient_model import build_patient_model

            self._model = build_patient_model(setup)
            self._model.arm_polylines(0.5)
            self.source = "musculoskeletal model (musclemon.model.patient_model)"
        except Exception as exc:  # any failure of the model falls back to the plain arm, once, said in logs
            log.warning("3-D arm: model unavailable (%s); drawing a 2-link arm", exc)
            self._model = None
        g = setup.geometry if setup is not None else None
        self._l1 = g.l1_m if g else 0.27
        self._l2 = g.l2_m if g else 0.304
        self._s1 = g.s1_m if g else 1.08
        self._h = g.h_m if g else 0.23
        self._elbow, self._u0, self._u90 = self._frame()
        # Display frame, the same for the model and the plain arm: elbow at the origin, the extended
        # forearm along +x, the forearm at 90° along +y, so the sagittal plane is x-y (eq. 2's frame).
        u0 = self._u0 / np.linalg.norm(self._u0)
        u90 = self._u90 - np.dot(self._u90, u0) * u0
        u90 = u90 / np.linalg.norm(u90)
        self._to_display = np.stack([u0, u90, np.cross(u0, u90)])  # rows: display axes in model coordinates

    def _frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Elbow position and unit directions of the forearm at θ = 0 and θ = 90°."""
        if self._model is not None:
            try:
                p0 = self._model.arm_polylines(0.0)
                p90 = self._model.arm_polylines(math.pi / 2)
                fore0, fore90 = self._forearm(p0), self._forearm(p90)
                if fore0 is not None and fore90 is not None:
                    e = fore0[0]
                    u0 = (fore0[-1] - e) / np.linalg.norm(fore0[-1] - e)
                    u90 = (fore90[-1] - fore90[0]) / np.linalg.norm(fore90[-1] - fore90[0])
                    return e, u0, u90
            except Exception as exc:
                log.warning("3-D arm: model frame unusable (%s)", exc)
        return np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])

    @staticmethod
    def _forearm(polys: dict[str, np.ndarray]) -> np.ndarray | None:
        for name in ("ulna", "radius", "forearm"):
            if name in polys and len(polys[name]) >= 2:
                return np.asarray(polys[name], dtype=float)
        return None

    def frame(self, theta_rad: float) -> ArmFrame:
        """The arm at elbow angle ``theta_rad`` (0 = full extension), to :data:`ANGLE_STEP_RAD`.

        Frames are cached per step: the model's obstacle-set wrapping takes milliseconds per angle,
        and a 40-bed ward draws 200 frames a second.
        """
        if not math.isfinite(theta_rad):
            theta_rad = 0.0
        key = round(float(theta_rad) / ANGLE_STEP_RAD)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._frame_at(key * ANGLE_STEP_RAD)
            if len(self._cache) < 4096:
                self._cache[key] = hit
        return hit

    def _frame_at(self, theta_rad: float) -> ArmFrame:
        f = self._model_frame(theta_rad)
        d = self._display
        return ArmFrame([d(b) for b in f.bones], f.bone_names, [d(m) for m in f.muscles], f.muscle_names, d(f.band))

    def _display(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self._elbow) @ self._to_display.T

    def _model_frame(self, theta_rad: float) -> ArmFrame:
        th = float(theta_rad)
        hand = self._elbow + self._l1 * (math.cos(th) * self._u0 + math.sin(th) * self._u90)
        anchor = self._elbow + self._s1 * self._u0 + self._h * self._u90
        band = np.stack([hand, anchor])
        if self._model is not None:
            try:
                polys = self._model.arm_polylines(th)
                bones = [(n, np.asarray(p, dtype=float)) for n, p in polys.items() if n not in paths.MUSCLES]
                muscles = [(n, np.asarray(polys[n], dtype=float)) for n in paths.MUSCLES if n in polys]
                fore = self._forearm(polys)
                if fore is not None:
                    band = np.stack([fore[-1], anchor])
                return ArmFrame([p for _, p in bones], [n for n, _ in bones], [p for _, p in muscles],
                                [n for n, _ in muscles], band)
            except Exception:  # an angle outside the model's range: the plain arm for this frame
                pass
        return self._simple(th, hand, band)

    def _simple(self, th: float, hand: np.ndarray, band: np.ndarray) -> ArmFrame:
        e, u0, u90 = self._elbow, self._u0, self._u90
        shoulder = e - self._l2 * u0
        fore_dir = math.cos(th) * u0 + math.sin(th) * u90
        fore_n = -math.sin(th) * u0 + math.cos(th) * u90  # flexion side of the forearm
        bones = [np.stack([shoulder, e]), np.stack([e, hand])]
        # Schematic paths: flexors in front of the humerus to the forearm, extensors behind the elbow.
        up = u90
        muscles = []
        for name in paths.MUSCLES:
            if name in paths.FLEXORS:
                along = {"BRA": 0.12, "BRD": 0.8, "BICl": 0.15, "BICs": 0.15}[name]
                start = e - {"BRA": 0.5, "BRD": 0.3, "BICl": 0.95, "BICs": 0.9}[name] * self._l2 * u0 + 0.03 * up
                end = e + along * self._l1 * fore_dir + 0.015 * fore_n
                muscles.append(np.stack([start, end]))
            else:
                start = e - {"TRClg": 0.95, "TRClt": 0.6, "TRCm": 0.4}[name] * self._l2 * u0 - 0.03 * up
                olecranon = e - 0.03 * fore_dir - 0.01 * fore_n
                muscles.append(np.stack([start, e - 0.03 * up, olecranon]))
        return ArmFrame(bones, ["humerus", "forearm"], muscles, list(paths.MUSCLES), band)
