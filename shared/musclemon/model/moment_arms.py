"""Moment arms about the elbow, both ways: the paper's geometric definition and tendon excursion.

Let ``k`` be the unit elbow axis (positive rotation = flexion), ``c`` a point on it, ``b`` the first
path point on the forearm and ``a`` the path point before it (a humeral via point or the exit tangent
point of an obstacle), so the muscle pulls the forearm along ``u = (a − b)/|a − b|``.

* **Tendon excursion** (Garner & Pandy; An et al. 1984): ``r_exc = −dl_mt/dθ``. By virtual work
  (the path is a shortest path, so moving its tangent points changes its length only to second order,
  and forces between two forearm points cancel) this equals the moment of a unit pull about the axis,
  ``r_exc = k · ((b − c) × u)``, which is what is computed; tests check it against finite
  differences of l_mt.
* **The paper's definition** (§2.3.1, Fig. 6b): the line of action ``u`` is projected into the sagittal
  plane (the plane normal to the elbow axis), ``e' = u − (u·k)k``, and the moment arm is the distance
  between that projected line and the axis, signed + for flexion:
  ``r' = k · ((b − c) × e') / |e'| = r_exc / |e'|``. It is never shorter than r_exc; the two differ
  where the line of action leaves the sagittal plane (|e'| < 1). The component of the pull along the
  axis, ``u·k``, is returned as well (the paper's e'' of Fig. 6b).

Positive moment arms flex the elbow. All lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_MIN_PLANAR = 1e-9


@dataclass(frozen=True)
class MomentArms:
    """Moment arms (n, 7) in m, + flexion, and the axial fraction of the pull (n, 7), dimensionless."""

    paper_m: np.ndarray
    excursion_m: np.ndarray
    axial_fraction: np.ndarray


def moment_arms(a_m: np.ndarray, b_m: np.ndarray, centre_m: np.ndarray, axis: np.ndarray) -> MomentArms:
    """Moment arms of pulls from ``b`` towards ``a`` ((n, 7, 3) each, m) about the axis through ``centre_m``.

    Parameters
    ----------
    a_m, b_m : (n, 7, 3) ndarrays
        Ends of each muscle's elbow-crossing segment (humerus side, forearm side), m.
    centre_m : (3,) ndarray
        A point on the elbow axis, m (same frame).
    axis : (3,) ndarray
        Unit elbow axis; positive rotation about it is flexion.
    """
    u = a_m - b_m
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-15)
    r = b_m - centre_m
    exc = np.einsum("...i,i->...", np.cross(r, u), axis)
    axial = np.einsum("...i,i->...", u, axis)
    planar = np.sqrt(np.maximum(1.0 - axial * axial, 0.0))
    paper = exc / np.maximum(planar, _MIN_PLANAR)
    return MomentArms(paper, exc, axial)
