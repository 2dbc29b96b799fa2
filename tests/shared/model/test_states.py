"""Per-sample muscle states: energy and sign conventions, options, flags for bad samples, running work."""

from __future__ import annotations

import math

import numpy as np
import pytest

from musclemon.ejaem.geometry import BedGeometry, band_moment_nm
from musclemon.errors import ModelError
from musclemon.model import states as st
from musclemon.model import static_opt as so

from helpers.muscle_fixtures import NAMES, SyntheticModel

BED = BedGeometry(s1_m=1.08, s2_m=1.384, l1_m=0.27, l2_m=0.304, l0_m=0.87, h_m=0.23)


@pytest.fixture(scope="module")
def prep() -> st.PreparedModel:
    return st.PreparedModel.from_model(SyntheticModel(), BED)


def _motion(n: int = 400, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 80.0
    theta = np.radians(80 + 40 * np.sin(1.3 * t))
    omega = np.radians(40 * 1.3 * np.cos(1.3 * t))
    alpha = -np.radians(40 * 1.3**2 * np.sin(1.3 * t))
    force = 15 + 10 * np.sin(1.3 * t) + rng.normal(0, 0.2, n)
    return t, theta, omega, alpha, force


def _run(prep, theta, omega, alpha, force, **opts):
    return st.muscle_states(
        prep,
        theta_rad=theta,
        omega_rad_s=omega,
        alpha_rad_s2=alpha,
        rope_force_n=force,
        options=st.ModelOptions(**opts),
    )


def test_muscle_power_equals_the_external_power(prep):
    """Σ F_mt (−dl_mt/dt) = (I α − M_band − M_gravity) ω: eq. (5) balances the moments about the axis
    (r' |e'| = −dl/dθ), so virtual work holds exactly for every solved sample."""
    _, theta, omega, alpha, force = _motion()
    s = _run(prep, theta, omega, alpha, force)
    np.testing.assert_allclose(s.axis_moment_arm_m, -s.mt_velocity_m_s / omega[:, None], rtol=1e-12)
    assert (np.abs(s.moment_arm_m) >= np.abs(s.axis_moment_arm_m) - 1e-15).all(), "r' is reported, r'|e'| ≤ r'"
    ok = s.solver_status == so.SOLVED
    assert ok.mean() > 0.95
    muscle_power = np.einsum("nm,nm->n", s.force_n, -s.mt_velocity_m_s)
    ext = (
        prep.inertia_kg_m2 * alpha
        - band_moment_nm(theta, force, BED)
        - so.gravity_moment_nm(theta, mass_kg=prep.mass_kg, com_from_elbow_m=prep.com_m)
    ) * omega
    np.testing.assert_allclose(muscle_power[ok], ext[ok], rtol=1e-9, atol=1e-9)
    # fibre powers (eq. 9, constant pennation): F_m v_m cos²φ = F_mt (−dl_mt/dt)
    cos2 = np.cos([m.pennation_rad for m in prep.model.muscles]) ** 2
    fibre = np.einsum("nm,m->n", s.active_power_w + s.passive_power_w, cos2)
    np.testing.assert_allclose(fibre[ok], muscle_power[ok], rtol=1e-9, atol=1e-9)


def test_signs_flexors_shorten_and_work_when_the_elbow_flexes(prep):
    theta = np.radians([60.0, 60.0])
    omega = np.radians([50.0, -50.0])  # flexing, extending
    s = _run(prep, theta, omega, np.zeros(2), np.array([20.0, 20.0]))
    flex = [NAMES.index(m) for m in ("BRA", "BRD", "BICl", "BICs")]
    ext = [NAMES.index(m) for m in ("TRClg", "TRClt", "TRCm")]
    assert (s.fiber_velocity_m_s[0, flex] > 0).all(), "flexors shorten (v > 0, eq. 9) while the elbow flexes"
    assert (s.fiber_velocity_m_s[0, ext] < 0).all()
    assert (s.moment_arm_m[0, flex] > 0).all() and (s.moment_arm_m[0, ext] < 0).all()
    assert (s.active_power_w[0, flex] > 0).all(), "concentric: positive fibre power"
    assert (s.active_power_w[1, flex] < 0).all(), "eccentric: negative fibre power"
    assert (s.force_n >= 0).all() and (s.activation >= 0).all() and (s.activation <= 1).all()
    np.testing.assert_allclose(
        s.force_n, (s.active_n + s.passive_n) * np.cos([m.pennation_rad for m in prep.model.muscles])
    )


def test_bad_samples_are_flagged_and_skipped_without_touching_the_others(prep):
    _, theta, omega, alpha, force = _motion(20)
    theta = theta.copy()
    theta[3] = np.nan
    theta[5] = math.radians(170.0)  # beyond the model's 150°
    theta[6] = -0.2
    force = force.copy()
    force[9] = np.inf
    s = _run(prep, theta, omega, alpha, force)
    for i, flag in (
        (3, st.FLAG_INVALID_INPUT),
        (5, st.FLAG_ANGLE_OUT_OF_RANGE),
        (6, st.FLAG_ANGLE_OUT_OF_RANGE),
        (9, st.FLAG_INVALID_INPUT),
    ):
        assert s.solver_status[i] == so.SKIPPED, i
        assert s.flags[i] & flag, i
        assert np.isnan(s.force_n[i]).all() and np.isnan(s.moment_residual_nm[i])
    good = np.setdiff1d(np.arange(20), [3, 5, 6, 9])
    assert (s.solver_status[good] == so.SOLVED).all()
    clean = _run(
        prep,
        np.delete(theta, [3, 5, 6, 9]),
        np.delete(omega, [3, 5, 6, 9]),
        np.delete(alpha, [3, 5, 6, 9]),
        np.delete(force, [3, 5, 6, 9]),
    )
    np.testing.assert_array_equal(s.force_n[good], clean.force_n)  # one bad sample never changes another


def test_a_load_beyond_the_muscles_is_least_violation_with_a_flag(prep):
    s = _run(prep, np.radians([90.0, 90.0]), np.zeros(2), np.zeros(2), np.array([20.0, 5000.0]))
    assert s.solver_status.tolist() == [so.SOLVED, so.LEAST_VIOLATION]
    assert s.flags[1] & st.FLAG_LOAD_EXCEEDS_CAPACITY and not s.flags[0] & st.FLAG_LOAD_EXCEEDS_CAPACITY
    assert s.moment_residual_nm[1] < -100.0  # the unmet (extending) band moment, N·m
    flex = [NAMES.index(m) for m in ("BRA", "BRD", "BICl", "BICs")]
    # eq. (5)'s bound holds on the muscle-tendon force: every flexor at F_mt = F0
    np.testing.assert_allclose(s.force_n[1, flex], [m.f0_n for m in np.array(prep.model.muscles)[flex]])


def test_the_force_bound_is_on_the_total_force_and_passive_force_beyond_it_is_flagged():
    """0 ≤ F_mt ≤ F0 (eq. 5): the active part gets F0 − passive; a muscle whose passive force alone is
    above F0 is held at its passive force (no active force) and the sample is flagged."""
    from dataclasses import replace

    mdl = SyntheticModel()
    # TRCm's tendon shorter: its fibre is about l0 at 40° and 1.55 l0 at 120° (passive force ≈ 1.7 F0)
    mdl.muscles = (*mdl.muscles[:2], replace(mdl.muscles[2], tendon_slack_m=0.1124), *mdl.muscles[3:])
    prep = st.PreparedModel.from_model(mdl, BED)
    s = _run(prep, np.radians([40.0, 120.0]), np.zeros(2), np.zeros(2), np.array([20.0, 20.0]))
    k = NAMES.index("TRCm")
    f0 = mdl.muscles[k].f0_n
    cos_p = math.cos(mdl.muscles[k].pennation_rad)
    assert s.passive_n[1, k] * cos_p > f0, "the test needs a passive force above the bound"
    assert s.flags[1] & st.FLAG_PASSIVE_EXCEEDS_BOUND and not s.flags[0] & st.FLAG_PASSIVE_EXCEEDS_BOUND
    assert s.active_n[1, k] == 0.0
    np.testing.assert_allclose(s.force_n[1, k], s.passive_n[1, k] * cos_p)
    big = _run(prep, np.radians([60.0]), np.zeros(1), np.zeros(1), np.array([3000.0]))
    bra = NAMES.index("BRA")
    assert big.solver_status[0] == so.LEAST_VIOLATION
    np.testing.assert_allclose(big.force_n[0, bra], mdl.muscles[bra].f0_n)  # F_mt = F0, active + passive


def test_physiological_bounds_keep_activation_feasible_paper_bounds_clip_it(prep):
    theta = np.radians([100.0])
    omega = np.radians([150.0])  # fast flexion: f(v) well below 1
    force = np.array([120.0])
    paper = _run(prep, theta, omega, np.zeros(1), force)
    phys = _run(prep, theta, omega, np.zeros(1), force, bounds="physiological")
    assert paper.flags[0] & st.FLAG_ACTIVATION_CLIPPED
    assert (paper.activation[0] <= 1).all()
    assert phys.solver_status[0] == so.LEAST_VIOLATION or not phys.flags[0] & st.FLAG_ACTIVATION_CLIPPED
    light = _run(prep, theta, omega, np.zeros(1), np.array([10.0]), bounds="physiological")
    assert light.solver_status[0] == so.SOLVED and not light.flags[0] & st.FLAG_ACTIVATION_CLIPPED


def test_options_inertia_cost_and_solver(prep):
    _, theta, omega, alpha, force = _motion(200)
    base = _run(prep, theta, omega, alpha, force)
    no_inertia = _run(prep, theta, omega, alpha, force, inertia=False)
    r = base.axis_moment_arm_m
    d = np.einsum("nm,nm->n", base.force_n - no_inertia.force_n, r)
    np.testing.assert_allclose(d, prep.inertia_kg_m2 * alpha, atol=1e-9)  # the [I]·α term of eq. 5
    piqp = _run(prep, theta, omega, alpha, force, solver="piqp")
    np.testing.assert_allclose(piqp.force_n, base.force_n, rtol=1e-6, atol=1e-6)
    assert (piqp.solver_status == base.solver_status).all()
    active = _run(prep, theta, omega, alpha, force, cost="active")
    assert np.allclose(np.einsum("nm,nm->n", active.force_n, r), np.einsum("nm,nm->n", base.force_n, r))
    with pytest.raises(ModelError, match="model option solver='osqp'"):
        st.ModelOptions(solver="osqp")


def test_zero_pcsa_in_the_model_is_a_model_error():
    from dataclasses import replace

    mdl = SyntheticModel()
    mdl.muscles = (*mdl.muscles[:3], replace(mdl.muscles[3], pcsa_m2=0.0), *mdl.muscles[4:])
    with pytest.raises(ModelError, match="muscle BRA: pcsa_m2 must be positive"):
        st.PreparedModel.from_model(mdl, BED)


def _work(states_list, t_list, reset_list, no_inc_list, carried=None):
    carried = carried or [st.WorkState.start(7) for _ in states_list]
    batches = [
        st.WorkBatch(t, s.active_power_w + s.passive_power_w, s.fiber_length_m, r, ni)
        for s, t, r, ni in zip(states_list, t_list, reset_list, no_inc_list, strict=True)
    ]
    return st.integrate_work(carried, batches)


def test_work_integral_is_the_trapezoid_and_batch_invariant(prep):
    t, theta, omega, alpha, force = _motion(300)
    whole = _run(prep, theta, omega, alpha, force)
    reset = np.zeros(300, bool)
    reset[[0, 150]] = True
    no_inc = np.zeros(300, bool)
    no_inc[200] = True  # a gap before sample 200
    ((work, change),) = _work([whole], [t], [reset], [no_inc])[0]
    p = whole.active_power_w + whole.passive_power_w
    inc = 0.5 * (p[1:] + p[:-1]) * np.diff(t)[:, None]
    inc[[149, 199]] = 0.0  # no increment into a reset or across the gap
    expected = np.vstack([np.zeros(7), np.cumsum(inc, axis=0)])
    expected[150:] -= expected[150]
    np.testing.assert_allclose(work, expected, atol=1e-12)
    np.testing.assert_allclose(change[150:], whole.fiber_length_m[150:] - whole.fiber_length_m[150])
    carried = [st.WorkState.start(7)]
    parts = []
    for a, b in ((0, 7), (7, 150), (150, 151), (151, 299), (299, 300)):
        part = _run(prep, theta[a:b], omega[a:b], alpha[a:b], force[a:b])
        res, carried = _work([part], [t[a:b]], [reset[a:b]], [no_inc[a:b]], carried)
        parts.append(res[0][0])
    np.testing.assert_array_equal(np.vstack(parts), work)  # the same bits, however the stream is cut


def test_a_bed_gets_the_same_bits_whatever_else_shares_its_pass(prep):
    """Rows of several beds (different architectures) in one pass: each bed's numbers are its own."""
    other = st.PreparedModel.from_model(SyntheticModel(pcsa_scale=np.linspace(0.7, 1.3, 7)), BED)
    _, theta, omega, alpha, force = _motion(60)
    bad_force = force.copy()
    bad_force[24] = np.nan  # the 5th sample of the second bed
    alone = [
        _run(prep, theta[:20], omega[:20], alpha[:20], force[:20]),
        _run(other, theta[20:], omega[20:], alpha[20:], bad_force[20:]),
    ]
    many = st.muscle_states_many(
        [other, prep, other],
        [
            (theta[20:], omega[20:], alpha[20:], bad_force[20:]),
            (theta[:20], omega[:20], alpha[:20], force[:20]),
            (theta[20:], omega[20:], alpha[20:], force[20:]),
        ],
    )
    for got, want in ((many[1], alone[0]), (many[0], alone[1])):
        for name in (*st.SERIES_FIELDS, "solver_status", "flags", "moment_residual_nm"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert many[0].solver_status[4] == so.SKIPPED and many[2].solver_status[4] == so.SOLVED
    # several beds' work integrals in one call equal each alone
    t = np.arange(60) / 80.0
    reset = np.zeros(60, bool)
    reset[30] = True
    res, _ = _work(
        [alone[0], alone[1]], [t[:20], t[20:]], [reset[:20], reset[20:]], [np.zeros(20, bool), np.zeros(40, bool)]
    )
    for k, s in enumerate(alone):
        ((w1, c1),) = _work(
            [s], [t[:20], t[20:]][k : k + 1], [[reset[:20], reset[20:]][k]], [np.zeros(s.n_samples, bool)]
        )[0]
        np.testing.assert_array_equal(res[k][0], w1)
        np.testing.assert_array_equal(res[k][1], c1)


def test_a_resting_bed_gets_the_same_states_again_and_owns_them(prep):
    """The rest memo (θ and ω unchanged, every ω zero) gives the values a fresh pass gives, in arrays the
    caller may change without changing the next batch's."""
    theta = np.full(10, math.radians(38.0))
    zero = np.zeros(10)
    force = np.linspace(0.0, 0.05, 10)
    first = _run(prep, theta, zero, zero, force)
    first.mt_length_m[:] = -1.0  # a caller writing into its result
    first.passive_n[:] = -1.0
    again = _run(prep, theta, zero, zero, force[::-1].copy())
    fresh = _run(st.PreparedModel.from_model(prep.model, BED), theta, zero, zero, force[::-1].copy())
    for name in (*st.SERIES_FIELDS, "solver_status", "flags", "moment_residual_nm"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name), err_msg=name)
