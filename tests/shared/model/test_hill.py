"""Hill model (eq. 6-9): the spline curves through their knots, fibre kinematics signs, activation, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from musclemon.errors import ModelError
from musclemon.model import curves as cv
from musclemon.model.hill import MuscleParameters, activation, fiber_state

from helpers.muscle_fixtures import SyntheticModel
from helpers.paths import SHARED_REFERENCE

REFERENCE_CSV = SHARED_REFERENCE / "opensim_muscle_curves.csv"


def test_packaged_curve_table_is_the_reference_copy():
    from importlib import resources

    packaged = resources.files("musclemon.model").joinpath("data", "opensim_muscle_curves.csv").read_bytes()
    if REFERENCE_CSV.exists():
        assert packaged == REFERENCE_CSV.read_bytes()
    assert b"Delp1990Muscle_Deprecated.cpp" in packaged  # provenance travels with the numbers


@pytest.mark.parametrize("name", sorted(cv.packaged_curves()))
def test_every_spline_passes_through_its_knots(name):
    c = cv.packaged_curves()[name]
    assert c.x.size >= 13
    np.testing.assert_allclose(c._spline(c.x), c.y, rtol=0, atol=1e-12)
    # and the clipped public evaluation too, wherever the knot is not negative
    np.testing.assert_allclose(c(c.x), np.maximum(c.y, 0), rtol=0, atol=1e-12)


def test_default_curves_are_the_gordon_type_delp1990_set():
    h = cv.default_curves()
    assert h.active.name == "delp1990_default_active_force_length"
    assert h.active_force_length(np.array([1.045]))[0] == pytest.approx(0.993333)
    assert h.active_force_length(np.array([1.0]))[0] == pytest.approx(1.0, abs=0.02)
    assert h.passive_force_length(np.array([0.9, 1.0]))[0] == pytest.approx(0.0, abs=1e-3)
    assert h.passive_force_length(np.array([1.5]))[0] == pytest.approx(1.17)
    # the paper's sign (eq. 9): v > 0 shortening lowers the force; at v0 it is 0; lengthening raises it
    fv = h.force_velocity(np.array([0.0, 0.5, 1.0, 1.5, -0.5, -2.0]))
    assert fv[0] == pytest.approx(1.0)
    assert fv[1] == pytest.approx(0.166667, abs=1e-6)
    assert fv[2] == pytest.approx(0.0, abs=1e-9) and fv[3] == 0.0
    assert fv[4] == pytest.approx(1.75049) and fv[5] == pytest.approx(1.774455)


def test_curve_table_errors_name_the_row():
    with pytest.raises(ModelError, match=r"<t>:3: unreadable knot"):
        cv.read_curves_csv("curve,point_index,x,y\na,0,0,0\na,1,zero,1\n", origin="<t>")
    with pytest.raises(ModelError, match=r"knot x values must increase"):
        cv.read_curves_csv("curve,point_index,x,y\na,0,0,0\na,1,1,1\na,2,1,2\n")
    with pytest.raises(ModelError, match=r"not finite"):
        cv.read_curves_csv("curve,point_index,x,y\na,0,0,nan\n")
    with pytest.raises(ModelError, match="needs the columns"):
        cv.read_curves_csv("name,x\n")
    with pytest.raises(ModelError, match="no curve named 'nope'"):
        cv.default_curves(active="nope")


def _params() -> MuscleParameters:
    return MuscleParameters.from_architectures(SyntheticModel().muscles)


def test_rigid_tendon_fibre_length_and_velocity_signs():
    p = _params()
    l_mt = (p.tendon_slack_m + p.l0_m * np.cos(p.pennation_rad))[None, :] + np.array([[0.0], [0.01]])
    lm = fiber_state(l_mt, np.zeros((2, 7)), p).fiber_length_m
    np.testing.assert_allclose(lm[0], p.l0_m)  # eq. 8
    np.testing.assert_allclose(lm[1] - lm[0], 0.01 / np.cos(p.pennation_rad))
    v = fiber_state(l_mt[:1], np.full((1, 7), -0.05), p).fiber_velocity_m_s  # path shortening at 5 cm/s
    assert (v > 0).all(), "eq. 9: v_m > 0 is shortening"
    np.testing.assert_allclose(v[0], 0.05 / np.cos(p.pennation_rad))


def test_fibre_state_capacity_and_invalid_length_flag():
    p = _params()
    l_mt = np.vstack([p.tendon_slack_m + p.l0_m * np.cos(p.pennation_rad), p.tendon_slack_m - 0.01])
    fs = fiber_state(l_mt, np.zeros((2, 7)), p)
    np.testing.assert_allclose(fs.active_capacity_n[0], p.f0_n * fs.f_active_length[0])
    assert (fs.f_active_length[0] > 0.95).all() and (fs.passive_fiber_n[0] < 0.01 * p.f0_n).all()
    assert not fs.fiber_length_invalid[0].any() and fs.fiber_length_invalid[1].all()


def test_activation_is_clipped_and_flagged():
    a, clipped = activation(np.array([[50.0, 150.0, -1.0, 0.0, 5.0]]), np.array([[100.0, 100.0, 100.0, 0.0, 0.0]]))
    np.testing.assert_allclose(a[0], [0.5, 1.0, 0.0, 0.0, 1.0])
    assert clipped[0].tolist() == [False, True, True, False, True]


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("pcsa_m2", 0.0, r"muscle BRD: pcsa_m2 must be positive and finite, got 0\.0"),
        ("f0_n", -5.0, r"muscle BRD: f0_n must be positive"),
        ("l0_m", float("nan"), r"muscle BRD: l0_m"),
        ("tendon_slack_m", -0.1, r"muscle BRD: tendon_slack_m must be >= 0"),
        ("pennation_rad", math.pi / 2, r"muscle BRD: pennation_rad must be in \[0, π/2\)"),
    ],
)
def test_bad_architecture_is_a_model_error_naming_muscle_and_value(field, value, match):
    from dataclasses import replace

    muscles = list(SyntheticModel().muscles)
    muscles[4] = replace(muscles[4], **{field: value})
    with pytest.raises(ModelError, match=match):
        MuscleParameters.from_architectures(muscles)
