"""Continuous geometry (issue 16, part 3; docs/adr/0023): every moment arm is continuous over 0-150° at every
forearm rotation the setup allows, flexors flex and extensors extend, and the biceps near extension is
held against a published curve.

The sweep is the exact obstacle-set geometry on the Ψ4 table's own 0.25° grid, at every 5° of forearm
rotation from 90° pronation to 90° supination (``patient.forearm_rotation_deg``, shared/musclemon/bedsetup.py), and
the Ψ4 tables themselves at the knots and interval midpoints of that grid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from musclemon.model.moment_arms import moment_arms
from musclemon.model.msm import MUSCLES, load_model
from musclemon.model.paths import path_geometry
from musclemon.model.patient_model import PatientModel, _generic, build_patient_model, myoarm_pro_sup_rad

STEP_DEG = 0.25  # the Ψ4 table's grid
DEG = np.arange(0.0, 150.0 + 1e-9, STEP_DEG)
ROTATIONS_DEG = np.arange(-90.0, 90.0 + 1e-9, 5.0)  # + supination
MAX_STEP_PER_DEG_M = 2e-3  # issue 16: no step of more than 2 mm between neighbouring degrees
PER_DEG = round(1.0 / STEP_DEG)
FLEXORS = ("BRA", "BRD", "BICl", "BICs")
EXTENSORS = ("TRClg", "TRClt", "TRCm")


def _corner(name: str, rotation_deg: float, deg: np.ndarray) -> np.ndarray:
    """Where a biceps head's moment arm is known to cross zero (docs/model.md, Limitations).

    Beyond 145° of flexion in 85-90° of supination MyoArm's straight biceps line from its last humeral
    point to its first radial point passes the elbow axis on the extensor side (BICs −2.2 mm at 150°);
    no obstacle touches the cable there, so no wrapping rule can change it.
    """
    return np.broadcast_to(name.startswith("BIC") and rotation_deg >= 85.0, deg.shape) & (deg > 145.0)


@pytest.fixture(scope="module")
def sweep():
    """Exact geometry at every rotation: rotation (deg) -> (l_mt, paper r', excursion r), each (n, 7) m."""
    model = load_model()
    out = {}
    for rot in ROTATIONS_DEG:
        g = path_geometry(model, np.radians(DEG), myoarm_pro_sup_rad(math.radians(rot)))
        ma = moment_arms(g.a_m, g.b_m, model.elbow_centre_humerus_m, model.elbow_axis_humerus)
        out[float(rot)] = (g.mt_length_m, ma.paper_m, ma.excursion_m)
    return out


def test_moment_arms_change_by_at_most_2mm_between_angles_1_deg_apart(sweep):
    worst = {}
    for rot, (_, paper, exc) in sweep.items():
        for label, r in (("paper", paper), ("excursion", exc)):
            # every pair of grid angles 1° apart, so a jump anywhere on the 0.25° grid is caught
            step = np.abs(r[PER_DEG:] - r[:-PER_DEG])
            for k, name in enumerate(MUSCLES):
                i = int(np.argmax(step[:, k]))
                worst[(name, label, rot)] = (float(step[i, k]), float(DEG[i]))
    (name, label, rot), (value, at) = max(worst.items(), key=lambda kv: kv[1][0])
    assert value <= MAX_STEP_PER_DEG_M, (
        f"{name} {label} moment arm changes by {value * 1e3:.2f} mm between {at:g} and {at + 1:g} deg"
        f" at {rot:g} deg rotation"
    )
    # the bound is not vacuous: BRD, the fastest-changing arm, moves by more than 1 mm per degree
    assert max(v for (n, _, _), (v, _) in worst.items() if n == "BRD") > 1e-3


def test_lengths_have_no_jumps(sweep):
    """l_mt changes between grid angles exactly as its slope says (trapezoid rule): no wrap changes side."""
    h = math.radians(STEP_DEG)
    for rot, (length, _, exc) in sweep.items():
        residual = np.abs(np.diff(length, axis=0) + 0.5 * h * (exc[1:] + exc[:-1]))
        k = int(np.argmax(residual.max(axis=0)))
        i = int(np.argmax(residual[:, k]))
        where = f"{DEG[i]:g} deg, rotation {rot:g}"
        assert residual[i, k] < 1e-5, f"{MUSCLES[k]}: l_mt jumps by {residual[i, k] * 1e3:.3f} mm at {where}"


def test_flexors_flex_and_extensors_extend_at_every_angle_and_rotation(sweep):
    for rot, (_, paper, exc) in sweep.items():
        for k, name in enumerate(MUSCLES):
            sign = -1.0 if name in EXTENSORS else 1.0
            ok = ~_corner(name, rot, DEG)
            for label, r in (("paper", paper), ("excursion", exc)):
                bad = DEG[ok & (sign * r[:, k] <= 0.0)]
                assert bad.size == 0, f"{name} {label} moment arm has the wrong sign at {bad[:5]} deg, rotation {rot:g}"
    # margins: at full extension every flexor pulls with at least 1 cm in every rotation
    for rot, (_, paper, _) in sweep.items():
        r0 = paper[0, [MUSCLES.index(n) for n in FLEXORS]]
        assert r0.min() > 0.010, f"flexor moment arms at 0 deg, rotation {rot:g}: {np.round(r0 * 1e3, 1)} mm"


@pytest.mark.xfail(reason="MyoArm's biceps line crosses the elbow axis beyond 145° in 85-90° supination", strict=True)
def test_biceps_flex_beyond_145_deg_in_full_supination(sweep):
    _, paper, _ = sweep[90.0]
    k = MUSCLES.index("BICs")
    assert paper[DEG > 145.0, k].min() > 0.0


def test_biceps_against_pigeon_1996_near_extension_and_over_the_range():
    """Pigeon et al. (1996), the curve the paper's Fig. 10c compares with: whole-biceps moment arm (cm) =
    1.963 − 1.44a + 3.031a² + 0.887a³ − 1.418a⁴ + 0.285a⁵, a = elbow angle (rad); 19.6 mm at full extension,
    47 mm at 90°. MoBL's heads lie 4-12 mm below it, with the same shape (flat near extension, peak near 110°).

    References
    ----------
    Pigeon P, Yahia L, Feldman AG. Moment arms and lengths of human upper limb muscles as functions of joint
    angles. J Biomech. 1996;29(10):1365-1370. doi:10.1016/0021-9290(96)00031-0 (coefficients as transcribed
    at http://biomed.bas.bg/en/wp-content/uploads/2012/02/MuscleArms.html)
    """
    pm = build_patient_model()
    deg = np.arange(0.0, 150.0 + 1e-9, 1.0)
    a = np.radians(deg)
    pigeon_m = sum(c * a**i for i, c in enumerate((1.963, -1.44, 3.031, 0.887, -1.418, 0.285))) * 1e-2
    r = pm.geometry(a).moment_arm_m
    for name in ("BICl", "BICs"):
        rk = r[:, MUSCLES.index(name)]
        assert 0.010 < rk[0] < 0.020, f"{name} at full extension: {rk[0] * 1e3:.1f} mm"
        assert 0.035 < rk[90] < 0.045, f"{name} at 90 deg: {rk[90] * 1e3:.1f} mm"
        near = deg <= 30.0
        assert np.abs(rk[near] - pigeon_m[near]).max() < 0.008, name
        assert np.abs(rk - pigeon_m).max() < 0.013, name
        assert 100.0 <= deg[np.argmax(rk)] <= 120.0, f"{name} peaks at {deg[np.argmax(rk)]:g} deg"


@pytest.mark.parametrize("rotation_deg", [-90.0, -45.0, 0.0, 45.0, 90.0])
def test_tables_are_continuous_and_signed_over_the_whole_grid(rotation_deg):
    """The Ψ4 tables the estimator uses, at the knots and midpoints of the 0.25° grid; error over every interval."""
    if rotation_deg == 0.0:
        pm = build_patient_model()
    else:
        model, arch, _, _ = _generic()
        pm = PatientModel(model, arch, build_patient_model().forearm, forearm_rotation_rad=math.radians(rotation_deg))
    err = pm.table_error
    assert set(err) == {"length_m", "moment_arm_m", "excursion_moment_arm_m"}
    assert err["length_m"] < 1e-7 and err["moment_arm_m"] < 3e-5 and err["excursion_moment_arm_m"] < 1e-5, err
    th = np.radians(np.arange(0.0, 150.0 + 1e-9, STEP_DEG / 2))
    g = pm.geometry(th)
    per_deg = 2 * PER_DEG
    for r in (g.moment_arm_m, g.excursion_moment_arm_m):
        assert np.abs(r[per_deg:] - r[:-per_deg]).max() <= MAX_STEP_PER_DEG_M
        for k, name in enumerate(MUSCLES):
            sign = -1.0 if name in EXTENSORS else 1.0
            ok = ~_corner(name, rotation_deg, np.degrees(th))
            assert np.all(sign * r[ok, k] > 0.0), name


def test_side_points_on_spheres_only_where_the_cable_does_not_move():
    """ADR 0023: a sphere's side point cannot keep a moving cable on one side continuously, so a sphere
    with a side point may only sit between two humeral points (it then wraps the same way at every θ)."""
    model = load_model()
    seen = 0
    for mp in model.muscles:
        el = mp.elements
        for k, e in enumerate(el):
            if getattr(e, "obstacle", None) and model.obstacles[e.obstacle].kind == "sphere" and e.side_m is not None:
                seen += 1
                assert el[k - 1].body == "humerus" and el[k + 1].body == "humerus", (mp.name, e.obstacle)
    assert seen == 1  # BICl over its humeral-head sphere
