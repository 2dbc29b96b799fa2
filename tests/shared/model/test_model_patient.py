"""PatientModel: interface, Ψ4 table accuracy, Table 1, slack rule, scaling, segment, frames, bad input."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.errors import ModelError
from musclemon.model.anthropometry import forearm_segment
from musclemon.model.architecture import L_LONG, L_SHORT, normalized_fibre_length, table1_si
from musclemon.model.msm import default_model_path, load_model
from musclemon.model.patient_model import (
    GROUPS,
    MUSCLES,
    GeometrySample,
    build_patient_model,
    with_architecture,
)

from helpers.paths import EXAMPLE_SETUP


@pytest.fixture(scope="module")
def generic():
    return build_patient_model()


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE_SETUP)


def test_interface_names_shapes_and_order(generic):
    assert MUSCLES == ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
    assert GROUPS == {1: ("BICs", "BICl"), 2: ("TRClg", "TRClt", "TRCm"), 3: ("BRD",), 4: ("BRA",)}
    assert tuple(m.name for m in generic.muscles) == MUSCLES
    assert generic.theta_min_rad == 0.0 and generic.theta_max_rad == pytest.approx(math.radians(150))
    g = generic.geometry(np.linspace(0.1, 2.5, 10))
    assert isinstance(g, GeometrySample)
    for f in dataclasses.fields(g):
        assert getattr(g, f.name).shape == (10, 7), f.name
    np.testing.assert_array_equal(g.excursion_moment_arm_m, -g.dl_dtheta_m)
    assert build_patient_model() is generic, "the generic model is cached"


def test_table1_in_si():
    t = {a.name: a for a in table1_si()}
    assert t["TRClt"].l0_m == pytest.approx(0.0617) and t["TRClt"].pcsa_m2 == pytest.approx(38.45e-4)
    assert t["BRD"].pennation_rad == pytest.approx(math.radians(5)) and t["BRD"].f0_n == 101.58
    for a in t.values():
        assert a.v0_m_s == pytest.approx(10 * a.l0_m)


def test_architecture_is_fitted_to_the_paths_by_the_written_rule(generic):
    """ADR 0024: every fibre spans at most [0.57, 1.17] l0 over 0-150° and reaches 1.17 l0 at its longest;
    l0 is Table 1's unless its path's excursion is longer than that span; PCSA and F0 are always Table 1's."""
    deg = np.arange(0.0, 150.5, 0.5)
    lmt = generic.exact_geometry(np.radians(deg)).mt_length_m
    t1 = {a.name: a for a in table1_si()}
    before = normalized_fibre_length(lmt, table1_si())
    k = MUSCLES.index("TRClt")
    assert before[:, k].min() < 0, "Table 1's TRClt slack is longer than its MoBL path near extension"
    after = normalized_fibre_length(lmt, generic.muscles)
    np.testing.assert_allclose(after.max(axis=0), L_LONG, atol=0.015)  # the table's max, not the grid's
    assert after.min() >= L_SHORT - 0.015
    for a, ch in zip(generic.muscles, generic.fitted, strict=True):
        assert a.pcsa_m2 == t1[a.name].pcsa_m2 and a.f0_n == t1[a.name].f0_n
        assert a.v0_m_s == pytest.approx(10 * a.l0_m)
        assert ch.name == a.name and ch.tendon_slack_table_m == t1[a.name].tendon_slack_m
        assert ch.tendon_slack_m == a.tendon_slack_m and ch.l0_m == a.l0_m
    changed_l0 = {ch.name for ch in generic.fitted if ch.l0_changed}
    # the short-fibred triceps heads cannot span their MoBL excursion with Table 1's l0; TRClg, BRA, BICl can
    assert {"TRClt", "TRCm"} <= changed_l0 and not changed_l0 & {"TRClg", "BRA", "BICl"}
    for a in generic.muscles:
        if a.name not in changed_l0:
            assert a.l0_m == t1[a.name].l0_m


@pytest.mark.parametrize("rotation_deg", [-90.0, -45.0, 0.0, 45.0, 90.0])
def test_the_relaxed_arm_is_not_a_stiff_spring(rotation_deg):
    """Passive elbow moment of the relaxed arm: within ±2 N·m over 30-120°, a stiffness (least-squares slope
    over 30-120°) inside the normal 0.4-1.8 N·m/rad of Wiegner & Watts (1986, J Neurol Neurosurg Psychiatry
    49:1171), rising only towards the ends: flexion near full extension, extension near full flexion."""
    from musclemon.bedsetup import parse_setup
    from musclemon.model.chain import prepare_model
    from musclemon.model.states import relaxed_arm

    from helpers.paths import EXAMPLE_SETUP

    text = EXAMPLE_SETUP.read_text().replace("forearm_rotation_deg = 0.0", f"forearm_rotation_deg = {rotation_deg}")
    setup = parse_setup(text)
    assert math.isclose(math.degrees(setup.patient.forearm_rotation_rad), rotation_deg, abs_tol=1e-9)
    deg = np.arange(0.0, 150.5, 1.0)
    arm = relaxed_arm(prepare_model(setup), np.radians(deg))
    m = arm.passive_moment_nm
    mid = (deg >= 30) & (deg <= 120)
    assert np.abs(m[mid]).max() <= 2.0, f"max |M| over 30-120° = {np.abs(m[mid]).max():.2f} N·m"
    stiffness = -np.polyfit(np.radians(deg[mid]), m[mid], 1)[0]
    assert 0.4 <= stiffness <= 1.8, f"stiffness {stiffness:.2f} N·m/rad"
    assert m[deg == 150][0] < -2.0 and m[deg == 150][0] < m[deg == 120][0], "extension moment near full flexion"
    assert m[deg == 10][0] > 0.5, "flexion moment near full extension"


def test_table_matches_exact_geometry(generic):
    err = generic.table_error
    assert err["length_m"] < 1e-6 and err["moment_arm_m"] < 2e-5 and err["excursion_moment_arm_m"] < 2e-5
    rng = np.random.default_rng(4)
    th = rng.uniform(math.radians(12), generic.theta_max_rad, 400)
    fast, exact = generic.geometry(th), generic.exact_geometry(th)
    np.testing.assert_allclose(fast.mt_length_m, exact.mt_length_m, atol=1e-6)
    np.testing.assert_allclose(fast.moment_arm_m, exact.moment_arm_m, atol=2e-5)
    np.testing.assert_allclose(fast.excursion_moment_arm_m, exact.excursion_moment_arm_m, atol=2e-5)
    # at the knots the table is exact, including the range ends
    knots = generic.table.theta0_rad + generic.table.step_rad * np.arange(0, generic.table.n_intervals + 1, 37)
    knots = np.append(knots, generic.theta_max_rad)
    np.testing.assert_allclose(
        generic.geometry(knots).mt_length_m, generic.exact_geometry(knots).mt_length_m, atol=1e-12
    )


def test_dl_dtheta_is_the_derivative_of_the_tabulated_length(generic):
    th = np.radians(np.linspace(20, 140, 50))
    h = 1e-6
    fd = (generic.geometry(th + h).mt_length_m - generic.geometry(th - h).mt_length_m) / (2 * h)
    np.testing.assert_allclose(generic.geometry(th).dl_dtheta_m, fd, atol=1e-7)


def test_batch_equals_loop_and_input_not_mutated(generic):
    th = np.radians(np.array([30.0, 60.0, 90.0, 120.0]))
    keep = th.copy()
    batch = generic.geometry(th).moment_arm_m
    loop = np.vstack([generic.geometry(np.array([t])).moment_arm_m for t in th])
    np.testing.assert_array_equal(batch, loop)
    np.testing.assert_array_equal(th, keep)


def test_scaling_to_the_patient(generic, setup):
    pm = build_patient_model(setup)
    su, _sf = pm.model.scale
    assert pm.model.humerus_length_m == pytest.approx(setup.geometry.l2_m)
    assert pm.model.forearm_length_m == pytest.approx(setup.geometry.l1_m)
    assert su == pytest.approx(setup.geometry.l2_m / generic.model.humerus_length_m)
    th = np.array([math.pi / 2])
    ratio = pm.exact_geometry(th).mt_length_m[0] / generic.exact_geometry(th).mt_length_m[0]
    for a, g, r in zip(pm.muscles, generic.muscles, ratio, strict=True):
        assert a.l0_m / g.l0_m == pytest.approx(r) and a.tendon_slack_m / g.tendon_slack_m == pytest.approx(r)
        assert a.v0_m_s == pytest.approx(10 * a.l0_m) and a.pcsa_m2 == g.pcsa_m2
    # a 10 % longer arm has ~10 % longer moment arms
    big = dataclasses.replace(
        setup,
        geometry=dataclasses.replace(
            setup.geometry, l1_m=generic.model.forearm_length_m * 1.1, l2_m=generic.model.humerus_length_m * 1.1
        ),
    )
    r_big = build_patient_model(big).exact_geometry(np.radians([90.0])).excursion_moment_arm_m[0]
    r_gen = generic.exact_geometry(np.radians([90.0])).excursion_moment_arm_m[0]
    np.testing.assert_allclose(r_big / r_gen, 1.1, rtol=1e-9)


def test_forearm_segment_winter(setup):
    pm = build_patient_model(setup)
    seg = forearm_segment(setup.patient.body_mass_kg, setup.geometry.l1_m)
    assert pm.forearm == seg
    assert seg.mass_kg == pytest.approx(0.022 * setup.patient.body_mass_kg)
    assert seg.com_from_elbow_m == pytest.approx(0.682 * setup.geometry.l1_m)
    assert seg.inertia_about_elbow_kg_m2 == pytest.approx(seg.mass_kg * (0.827 * setup.geometry.l1_m) ** 2)


def test_forearm_rotation_from_setup_supination_shortens_biceps(setup):
    th = np.radians([90.0])
    sup = dataclasses.replace(setup, patient=dataclasses.replace(setup.patient, forearm_rotation_rad=math.radians(60)))
    pro = dataclasses.replace(setup, patient=dataclasses.replace(setup.patient, forearm_rotation_rad=math.radians(-60)))
    l_sup = build_patient_model(sup).exact_geometry(th).mt_length_m[0]
    l_pro = build_patient_model(pro).exact_geometry(th).mt_length_m[0]
    for name in ("BICl", "BICs"):
        k = MUSCLES.index(name)
        assert l_sup[k] < l_pro[k] - 0.005, name
    # the extensors and BRA do not cross the radioulnar joint
    np.testing.assert_allclose(l_sup[:4], l_pro[:4], atol=1e-12)


def test_sagittal_frame_matches_the_ejaem(generic):
    rot, _origin = generic.thorax_to_sagittal()
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    s0 = generic.arm_polylines(0.0, frame="sagittal")
    s90 = generic.arm_polylines(math.pi / 2, frame="sagittal")
    np.testing.assert_allclose(s0["humerus"][1], 0.0, atol=1e-12)  # elbow at the origin
    assert s0["humerus"][0][0] < -0.25, "shoulder lies behind the elbow along -x"
    wrist0, wrist90 = s0["ulna"][1], s90["ulna"][1]
    assert wrist0[0] > 0.2 and abs(wrist0[1]) < 1e-9, "extended forearm along +x"
    assert wrist90[1] > 0.2 and abs(wrist90[0]) < 1e-9, "flexed 90 deg: forearm points up (+y)"
    thorax = generic.arm_polylines(math.pi / 2)
    assert set(thorax) == {"humerus", "ulna", "radius", *MUSCLES}
    assert all(v.ndim == 2 and v.shape[1] == 3 and np.isfinite(v).all() for v in thorax.values())


@pytest.mark.parametrize(
    ("theta", "match"),
    [
        (np.array([0.5, np.nan]), "finite.*nan"),
        (np.array([math.radians(151)]), r"2\.63.*151\.00 deg.*outside"),
        (np.array([-0.01]), r"-0\.01 rad.*outside"),
        (np.array([np.inf]), "finite.*inf"),
    ],
)
def test_bad_angles_raise_model_error_naming_the_value(generic, theta, match):
    with pytest.raises(ModelError, match=match):
        generic.geometry(theta)
    with pytest.raises(ModelError, match=match):
        generic.exact_geometry(theta)


def test_zero_pcsa_is_rejected(generic):
    with pytest.raises(ModelError, match=r"BRA: pcsa_m2 must be positive.*0\.0"):
        with_architecture(generic, BRA__pcsa_m2=0.0)


def _doc():
    return json.loads(default_model_path().read_text())


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d["joints"]["elbow"].update(axis=[0, 0, 2.0]), r"joints\.elbow\.axis must be a unit vector"),
        (lambda d: d["muscles"].pop("BRD"), r"muscles\.BRD is missing"),
        (lambda d: d["obstacles"]["TRI_cylinder"].update(radius_m=-1), r"TRI_cylinder\.radius_m.*-1"),
        (lambda d: d["muscles"]["BRA"]["path"][0].update(pos_m=[1, "x", 2]), r"BRA\.path\[0\]\.pos_m"),
        (lambda d: d["bodies"]["ulna"].pop("rot"), r"field 'rot' is missing"),
        (lambda d: d.update(format_version=7), "format_version 7"),
    ],
)
def test_malformed_model_file_names_the_field(tmp_path, mutate, match):
    doc = _doc()
    mutate(doc)
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=match):
        load_model(p)


def test_unreadable_model_files(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        load_model(bad)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ModelError, match="cannot be read"):
        load_model(binary)


def test_model_file_cites_source_and_licence():
    src = _doc()["source"]
    assert "MyoHub/myo_sim" in src["repository"] and src["licence"].startswith("Apache-2.0")
    text = " ".join(src["citations"])
    assert "Saul" in text and "Holzbaur" in text


def test_lines_of_action_in_the_sagittal_frame(generic):
    th = np.radians(np.array([40.0, 90.0, 130.3]))
    u = generic.line_of_action(th)
    exact = generic.line_of_action(th, exact=True)
    np.testing.assert_allclose(u, exact, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(exact[..., 2], generic.axial_fraction(th), atol=1e-12)
    # at 90° (forearm up) every muscle pulls its insertion back towards the humerus (−x)
    assert np.all(exact[1, :, 0] < -0.3)


def test_implausible_segment_lengths_are_rejected(setup):
    bad = dataclasses.replace(setup, geometry=dataclasses.replace(setup.geometry, l1_m=1.2))
    with pytest.raises(ModelError, match=r"forearm \(L1\) length must be 0\.1-0\.6 m.*1\.2"):
        build_patient_model(bad)
