"""Analytic single-obstacle wrapping: a cable over a sphere or an infinite cylinder, vectorized.

The obstacle-set method (Garner & Pandy 2000) treats a muscle as a massless, frictionless cable taking
the shortest path between two fixed points (origin, insertion or via points) around a smooth obstacle:
two straight tangent segments and a geodesic on the obstacle (a great-circle arc on a sphere, a helix on
a cylinder). The problem is solved in the plane of the wrap:

* sphere: the plane through the two end points and the sphere's centre (the geodesic is a great circle);
* cylinder: the plane normal to the axis; the 2-D tangent points are found there and their axial
  coordinates are interpolated linearly in unrolled arc length, which makes the wrapped part a helix
  of length ``sqrt(arc² + Δz²)``.

The two tangent solutions (either way round the circle) are chosen by the *side point* when the path
has one (the wrap whose arc midpoint is nearer the side point wins) and by the shorter arc otherwise.
When the straight line does not touch the obstacle, the cable stays straight, unless it passes on the
side opposite to the side point: then it wraps round the side-point side.

On a cylinder the side point is a fixed direction of the cross-section, so these rules keep the cable
in one half-plane (OpenSim's ``quadrant``) and l_mt and the moment arm are continuous in θ. On a sphere
the wrap plane turns with the cable and a side point can flip the wrap to the other side (a jump); no
side rule avoids that with great-circle wraps, so a sphere carries a side point only where the cable
does not move relative to it (docs/adr/0023-continuous-wrapping.md; tests/shared/model/test_model_continuity.py).

These rules are those of MuJoCo's ``mju_wrap`` (engine_util_misc.c, Apache-2.0), re-implemented here
with numpy so that the same model file gives the same lengths without MuJoCo; the validation in
docs/validation.md compares the two. "Inside" wrapping (side point inside the obstacle) is not used by
any elbow muscle and is rejected by the model loader.

References
----------
Garner BA, Pandy MG. The obstacle-set method for representing muscle paths in musculoskeletal models.
Comput Methods Biomech Biomed Engin. 2000;3(1):1-30. doi:10.1080/10255840008915251
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_MINVAL = 1e-15


@dataclass(frozen=True)
class WrapResult:
    """Result of wrapping n cable segments.

    Attributes
    ----------
    wrapped : (n,) bool ndarray
        True where the cable touches the obstacle.
    arc_m : (n,) ndarray
        Length of the wrapped part (m); 0 where not wrapped.
    t0, t1 : (n, 3) ndarrays
        Tangent points (m) in the obstacle's frame; where not wrapped they equal the end points x0, x1
        (the segment is then the straight line, of length ``|x1−x0|``).
    """

    wrapped: np.ndarray
    arc_m: np.ndarray
    t0: np.ndarray
    t1: np.ndarray


def _intersect(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, p4: np.ndarray) -> np.ndarray:
    """Do 2-D segments p1-p2 and p3-p4 cross (each (n, 2))?"""
    det = (p4[:, 1] - p3[:, 1]) * (p2[:, 0] - p1[:, 0]) - (p4[:, 0] - p3[:, 0]) * (p2[:, 1] - p1[:, 1])
    ok = np.abs(det) >= 1e-15
    sdet = np.where(ok, det, 1.0)
    a = ((p4[:, 0] - p3[:, 0]) * (p1[:, 1] - p3[:, 1]) - (p4[:, 1] - p3[:, 1]) * (p1[:, 0] - p3[:, 0])) / sdet
    b = ((p2[:, 0] - p1[:, 0]) * (p1[:, 1] - p3[:, 1]) - (p2[:, 1] - p1[:, 1]) * (p1[:, 0] - p3[:, 0])) / sdet
    return ok & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)


def _circle(d0: np.ndarray, d1: np.ndarray, side: np.ndarray | None, radius: float):
    """2-D wrap of segments d0-d1 (each (n, 2)) around a circle at the origin; side (n, 2) or None.

    Returns (wrapped, arc, tangent point 0, tangent point 1) with arc in metres.
    """
    n = d0.shape[0]
    sq0 = np.einsum("ij,ij->i", d0, d0)
    sq1 = np.einsum("ij,ij->i", d1, d1)
    sqr = radius * radius
    dif = d1 - d0
    dd = np.einsum("ij,ij->i", dif, dif)
    valid = (sq0 >= sqr) & (sq1 >= sqr) & (dd >= _MINVAL)
    a = np.clip(-np.einsum("ij,ij->i", dif, d0) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    near = d0 + a[:, None] * dif
    touches = np.einsum("ij,ij->i", near, near) <= sqr
    if side is not None:
        touches |= np.einsum("ij,ij->i", near, side) < 0  # the obstacle presses from the side-point side
    valid &= touches
    s0 = np.sqrt(np.maximum(sq0 - sqr, 0.0))
    s1 = np.sqrt(np.maximum(sq1 - sqr, 0.0))
    q0 = np.where(sq0 > 0, sq0, 1.0)
    q1 = np.where(sq1 > 0, sq1, 1.0)
    sols = []
    good = np.empty((2, n))
    for i, sgn in enumerate((1.0, -1.0)):
        a0 = np.stack(
            [(d0[:, 0] * sqr + sgn * radius * d0[:, 1] * s0), (d0[:, 1] * sqr - sgn * radius * d0[:, 0] * s0)], 1
        )
        a1 = np.stack(
            [(d1[:, 0] * sqr - sgn * radius * d1[:, 1] * s1), (d1[:, 1] * sqr + sgn * radius * d1[:, 0] * s1)], 1
        )
        a0 /= q0[:, None]
        a1 /= q1[:, None]
        if side is not None:
            mid = a0 + a1
            nm = np.linalg.norm(mid, axis=1)
            good[i] = np.einsum("ij,ij->i", mid, side) / np.where(nm > 0, nm, 1.0)
        else:
            diff = a0 - a1
            good[i] = -np.einsum("ij,ij->i", diff, diff)
        good[i] = np.where(_intersect(d0, a0, d1, a1), -10000.0, good[i])
        sols.append((a0, a1))
    pick0 = good[0] > good[1]
    p0 = np.where(pick0[:, None], sols[0][0], sols[1][0])
    p1 = np.where(pick0[:, None], sols[0][1], sols[1][1])
    valid &= ~_intersect(d0, p0, d1, p1)
    # arc length between the tangent points, going the way of the chosen solution
    n0 = p0 / np.maximum(np.linalg.norm(p0, axis=1), _MINVAL)[:, None]
    n1 = p1 / np.maximum(np.linalg.norm(p1, axis=1), _MINVAL)[:, None]
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", n0, n1), -1.0, 1.0))
    cross = p0[:, 1] * p1[:, 0] - p0[:, 0] * p1[:, 1]
    ind = ~pick0  # MuJoCo's solution index 1
    flip = ((cross > 0) & ind) | ((cross < 0) & ~ind)
    ang = np.where(flip, 2 * np.pi - ang, ang)
    return valid, radius * ang, p0, p1


def wrap(x0: np.ndarray, x1: np.ndarray, *, kind: str, radius_m: float, side: np.ndarray | None = None) -> WrapResult:
    """Wrap the cable segments x0→x1 over one obstacle centred at the origin of its frame.

    Parameters
    ----------
    x0, x1 : (n, 3) ndarrays
        End points of the segments (m) in the obstacle's frame (cylinder axis = local z).
    kind : {"sphere", "cylinder"}
    radius_m : float
        Obstacle radius (m).
    side : (3,) ndarray or None
        Side point (m, obstacle frame) that picks the wrapping side; None = shorter way round.

    Returns
    -------
    WrapResult
    """
    n = x0.shape[0]
    if kind == "sphere":
        ax0 = x0 / np.maximum(np.linalg.norm(x0, axis=1), _MINVAL)[:, None]
        normal = np.cross(x0, x1)
        nn = np.linalg.norm(normal, axis=1)
        degenerate = nn < _MINVAL
        if np.any(degenerate):  # end points on one line through the centre: any plane through it
            alt = np.ones((n, 3))
            idx = np.argmax(np.abs(ax0), axis=1)
            alt[np.arange(n), idx] = 0.0
            normal = np.where(degenerate[:, None], np.cross(ax0, alt), normal)
            nn = np.linalg.norm(normal, axis=1)
        normal = normal / np.maximum(nn, _MINVAL)[:, None]
        ax1 = np.cross(normal, ax0)
        ax1 /= np.maximum(np.linalg.norm(ax1, axis=1), _MINVAL)[:, None]
    elif kind == "cylinder":
        ax0 = np.broadcast_to(np.array([1.0, 0.0, 0.0]), (n, 3))
        ax1 = np.broadcast_to(np.array([0.0, 1.0, 0.0]), (n, 3))
    else:
        raise ValueError(f"unknown obstacle kind {kind!r}")
    d0 = np.stack([np.einsum("ij,ij->i", x0, ax0), np.einsum("ij,ij->i", x0, ax1)], 1)
    d1 = np.stack([np.einsum("ij,ij->i", x1, ax0), np.einsum("ij,ij->i", x1, ax1)], 1)
    sd = None
    if side is not None:
        sd2 = np.stack([ax0 @ side, ax1 @ side], 1) if kind == "sphere" else np.broadcast_to(side[:2], (n, 2))
        sd = sd2 / np.maximum(np.linalg.norm(sd2, axis=1), _MINVAL)[:, None] * radius_m
    valid, arc, p0, p1 = _circle(d0, d1, sd, radius_m)
    t0 = p0[:, :1] * ax0 + p0[:, 1:] * ax1
    t1 = p1[:, :1] * ax0 + p1[:, 1:] * ax1
    if kind == "cylinder":
        l0 = np.linalg.norm(x0[:, :2] - t0[:, :2], axis=1)
        l1 = np.linalg.norm(x1[:, :2] - t1[:, :2], axis=1)
        tot = np.maximum(l0 + arc + l1, _MINVAL)
        dz = x1[:, 2] - x0[:, 2]
        t0 = t0.copy()
        t1 = t1.copy()
        t0[:, 2] = x0[:, 2] + dz * l0 / tot
        t1[:, 2] = x0[:, 2] + dz * (l0 + arc) / tot
        arc = np.sqrt(arc * arc + (t1[:, 2] - t0[:, 2]) ** 2)
    t0 = np.where(valid[:, None], t0, x0)
    t1 = np.where(valid[:, None], t1, x1)
    return WrapResult(valid, np.where(valid, arc, 0.0), t0, t1)
