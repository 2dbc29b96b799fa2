"""The bed chain (force → θ → muscle states → summaries): batching never changes a result, bad samples are flags."""

from __future__ import annotations

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model import static_opt as so
from musclemon.model.chain import BedChain, ChainOptions, run_offline
from musclemon.model.states import SERIES_FIELDS, ModelOptions

from helpers.muscle_fixtures import cosine_trial
from helpers.paths import EXAMPLE_SETUP


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE_SETUP)


@pytest.fixture(scope="module")
def trial(setup):
    return cosine_trial(setup, reps=3, slow_down=0.15)


def _live(setup, t, f, sizes, *, gap_at: int | None = None):
    chain = BedChain(setup, nominal_rate_hz=80.0)
    results, summaries = [], []
    a = 0
    k = 0
    while a < t.size:
        b = min(t.size, a + sizes[k % len(sizes)])
        gap = None
        if gap_at is not None and a <= gap_at < b:
            gap = np.zeros(b - a, bool)
            gap[gap_at - a] = True
        r = chain.process(np.arange(a, b, dtype=np.uint64), np.round(t[a:b] * 1e9).astype(np.int64), f[a:b], gap)
        results.append(r)
        summaries += r.summaries
        a = b
        k += 1
    summaries += chain.flush()
    return results, summaries


def _stack(results, name):
    return np.concatenate([getattr(r.muscles, name) for r in results])


def test_batching_never_changes_a_result(setup, trial):
    t, _, f = trial
    one, s_one = _live(setup, t, f, [t.size])
    many, s_many = _live(setup, t, f, [1, 7, 64, 3, 100])
    for name in (*SERIES_FIELDS, "solver_status", "moment_residual_nm", "flags"):
        np.testing.assert_allclose(_stack(many, name), _stack(one, name), rtol=0, atol=1e-9, err_msg=name)
    assert [m.SerializeToString() for m in s_many] == [m.SerializeToString() for m in s_one]
    assert [type(m).__name__ for m in s_one] == ["RepetitionSummary"] * 3 + ["SetSummary"]


def test_chain_results_have_the_documented_shapes_and_statuses(setup, trial):
    t, theta, f = trial
    (r,), _ = _live(setup, t, f, [t.size])
    n = t.size
    for name in SERIES_FIELDS:
        assert getattr(r.muscles, name).shape == (n, 7), name
    assert r.muscles.names == ("TRClg", "TRClt", "TRCm", "BRA", "BRD", "BICl", "BICs")
    assert r.kinematics.theta_rad.shape == (n,)
    taut = f > 0.5
    assert (r.muscles.solver_status[taut] == so.SOLVED).mean() > 0.99
    assert np.nanmax(np.abs(r.muscles.moment_residual_nm[r.muscles.solver_status == so.SOLVED])) < 1e-6
    # θ from the EJAEM follows the trial where the band is taut
    assert np.abs(np.degrees(r.kinematics.theta_rad[taut] - theta[taut])).max() < 0.5
    # cumulative work restarts at the set start and the flexors deliver energy over the concentric phases
    bra = r.muscles.names.index("BRA")
    assert np.nanmax(r.muscles.work_j[:, bra]) > 1.0


def test_bad_force_samples_are_skipped_and_flagged_never_raised(setup, trial):
    t, _, f = trial
    f = f.copy()
    f[[300, 301]] = np.nan
    f[400] = -50.0
    results, _ = _live(setup, t, f, [50])
    status = _stack(results, "solver_status")
    flags = _stack(results, "flags")
    assert (status[[300, 301, 400]] == so.SKIPPED).all()
    assert (flags[[300, 301, 400]] & pb.ESTIMATE_FLAG_INVALID_INPUT).all()
    assert (status[[299, 302, 399, 401]] == so.SOLVED).all()


def test_a_gap_stops_the_work_integral_for_one_step(setup, trial):
    t, _, f = trial
    results, _ = _live(setup, t, f, [40], gap_at=500)
    work = _stack(results, "work_j")
    flags = _stack(results, "flags")
    assert flags[500] & pb.ESTIMATE_FLAG_GAP_BEFORE
    np.testing.assert_allclose(work[500], work[499])


def test_offline_run_matches_live_summaries_and_piqp_matches_the_closed_form(setup, trial):
    t, _, f = trial
    off = run_offline(setup, t, f)
    kinds = [type(m).__name__ for m in off.summaries]
    assert kinds == ["RepetitionSummary"] * 3 + ["SetSummary"]
    loss = [m.velocity_loss_pct for m in off.summaries[:3]]
    assert loss[0] == 0.0 and loss[1] > 5.0 and loss[2] > loss[1]  # the trial slows by 15 % per rep
    sl = slice(0, 600)
    piqp = run_offline(setup, t[sl], f[sl], options=ChainOptions(model=ModelOptions(solver="piqp")))
    wf = run_offline(setup, t[sl], f[sl])
    np.testing.assert_allclose(piqp.muscles.force_n, wf.muscles.force_n, rtol=1e-6, atol=1e-5)


def test_chain_results_map_onto_the_bus_messages(setup, trial):
    """The estimator's output functions turn a chain result into valid MuscleBatch and Summary messages."""
    outputs = pytest.importorskip("musclemon.estimator.outputs")
    from musclemon.messages import batches, codec

    t, _, f = trial
    (r,), summaries = _live(setup, t, f, [t.size])
    n = t.size
    seq = np.arange(n, dtype=np.uint64)
    t_ns = np.round(t * 1e9).astype(np.int64)
    common = {
        "ward": "w1",
        "bed": "b1",
        "modes": [pb.GENERATION_MODE_TEST],
        "first_batch_seq": 0,
        "samples": [batches.Samples(1, seq, t_ns, t_ns)],
    }
    (mb,) = outputs.muscle_batches(muscles=r.muscles, flags=r.muscles.flags, names=r.muscles.names, **common)
    back = codec.decode(codec.encode(mb), pb.MuscleBatch)
    assert list(back.muscle_names) == list(r.muscles.names)
    np.testing.assert_allclose(batches.muscle_series(back, "BRA", "force_n"), r.muscles.force_n[:, 3])
    np.testing.assert_allclose(
        batches.muscle_series(back, "BRA", "fiber_length_change_m"), r.muscles.fiber_length_change_m[:, 3]
    )
    assert list(back.solver_status) == r.muscles.solver_status.tolist()
    (kb,) = outputs.kinematics_batches(kinematics=r.kinematics, flags=r.kinematics.flags, **common)
    codec.decode(codec.encode(kb), pb.KinematicsBatch)
    msgs = outputs.summary_messages(
        ward="w1", bed="b1", mode=pb.GENERATION_MODE_TEST, first_batch_seq=0, summaries=summaries
    )
    kinds = [codec.decode(codec.encode(m), pb.Summary).WhichOneof("kind") for m in msgs]
    assert kinds == ["repetition"] * 3 + ["set"]


def test_simulated_patient_sets_repetitions_and_fatigue(setup):
    """The simulated patient's plan (2 sets × 6, 15 % velocity loss by the last repetition) is recovered."""
    sim = pytest.importorskip("musclemon.simulate.patient")
    plan = sim.ExercisePlan(rest_between_sets_s=15.0)
    tr = sim.simulate_trial(setup, plan, rate_hz=80.0, seed=3)
    res = run_offline(setup, tr.t_s, tr.force_n)
    sets = [m for m in res.summaries if isinstance(m, pb.SetSummary)]
    reps = [m for m in res.summaries if isinstance(m, pb.RepetitionSummary)]
    assert [s.repetitions for s in sets] == [6, 6]
    assert [(r.set_index, r.rep_index) for r in reps] == [(s, k) for s in range(2) for k in range(6)]
    for r in reps:
        assert np.degrees(r.theta_max_rad) == pytest.approx(plan.theta_max_deg, abs=1.0)
        assert np.degrees(r.theta_min_rad) == pytest.approx(np.degrees(setup.taut_angle_rad), abs=1.0)
    firsts = [r for r in reps if r.rep_index == 0]
    lasts = [r for r in reps if r.rep_index == 5]
    for r in firsts:
        assert np.degrees(r.peak_concentric_omega_rad_s) == pytest.approx(plan.peak_omega_deg_s, abs=2.0)
        assert r.velocity_loss_pct == 0.0
    for r in lasts:
        assert 10.0 < r.velocity_loss_pct < 22.0  # planned: peak velocity down 15 % by the last repetition
    loss = [r.velocity_loss_pct for r in reps[:6]]
    assert loss == sorted(loss)
    assert all(s.loads[0].max_force_n == pytest.approx(-31.3, abs=0.5) for s in sets)


def test_a_simulated_session_is_segmented_alike_whatever_the_batching(setup):
    """Sets of a simulated patient with rests longer than the segmenter's first buffers and invalid
    forces here and there: in 10-sample batches and in mixed ones, the summaries (every bit) are the
    whole stream's at once."""
    sim = pytest.importorskip("musclemon.simulate.patient")
    tr = sim.simulate_trial(setup, sim.ExercisePlan(rest_between_sets_s=15.0), rate_hz=100.0, seed=5)
    f = np.asarray(tr.force_n, float).copy()
    f[np.random.default_rng(0).choice(f.size, 200, replace=False)] = np.nan
    _, whole = _live(setup, tr.t_s, f, [f.size])
    assert [type(m).__name__ for m in whole].count("SetSummary") == 2
    for sizes in ([10], [1, 7, 37, 250, 3]):
        _, parts = _live(setup, tr.t_s, f, sizes)
        assert [m.SerializeToString() for m in parts] == [m.SerializeToString() for m in whole]


def test_empty_and_single_sample_batches(setup):
    chain = BedChain(setup, nominal_rate_hz=80.0)
    r = chain.process(np.array([], np.uint64), np.array([], np.int64), np.array([]))
    assert r.muscles.force_n.shape == (0, 7) and r.muscles.solver_status.shape == (0,) and r.summaries == []
    r = chain.process(np.array([0], np.uint64), np.array([0], np.int64), np.array([5.0]))
    assert r.muscles.solver_status.tolist() == [so.SOLVED]  # θ known, no derivative yet: ω = α = 0, flagged
    assert r.muscles.flags[0] & pb.ESTIMATE_FLAG_WARMUP


def test_a_bed_gets_the_same_bits_whatever_else_shares_its_round(setup, trial):
    """process_many over rounds of varying composition (two patients, a bad batch in one round) gives each
    bed exactly what it gets when it is alone: the one round path has no cross-bed arithmetic."""
    from musclemon.bedsetup import parse_setup
    from musclemon.model.chain import process_many

    other = parse_setup(
        EXAMPLE_SETUP.read_text()
        .replace("body_mass_kg = 70.0", "body_mass_kg = 55.0")
        .replace("forearm_rotation_deg = 0.0", "forearm_rotation_deg = -40.0")
    )
    t, _, f = trial
    t_ns = np.round(t * 1e9).astype(np.int64)
    bad = f.copy()
    bad[100:104] = np.nan
    streams = [(setup, f), (other, f), (setup, bad)]
    alone = [BedChain(s, nominal_rate_hz=80.0) for s, _ in streams]
    shared = [BedChain(s, nominal_rate_hz=80.0) for s, _ in streams]
    rng = np.random.default_rng(3)
    a = 0
    while a < t.size:
        b = min(t.size, a + int(rng.integers(1, 40)))
        batches = [(np.arange(a, b, dtype=np.uint64), t_ns[a:b], x[a:b], None) for _, x in streams]
        members = [k for k in range(3) if rng.random() < 0.7] or [0]
        want = {k: alone[k].process(*batches[k]) for k in members}
        got = dict(zip(members, process_many([shared[k] for k in members], [batches[k] for k in members]), strict=True))
        for k in range(3):
            if k not in members:  # it sits this round out in both worlds
                alone[k].process(*batches[k])
                process_many([shared[k]], [batches[k]])
        for k in members:
            for name in (*SERIES_FIELDS, "solver_status", "moment_residual_nm", "flags"):
                np.testing.assert_array_equal(getattr(got[k].muscles, name), getattr(want[k].muscles, name), name)
            np.testing.assert_array_equal(got[k].kinematics.theta_rad, want[k].kinematics.theta_rad)
            assert [m.SerializeToString() for m in got[k].summaries] == [
                m.SerializeToString() for m in want[k].summaries
            ]
        a = b


def test_a_bed_whose_segmentation_fails_gets_its_error_and_the_round_goes_on(setup, trial):
    """A segmenter that raises (injected on one bed of a round) fails that bed only: the others get what
    they get alone, work integral included, and the failing bed's running work is not carried on."""
    from musclemon.model.chain import process_many

    t, _, f = trial
    t_ns = np.round(t * 1e9).astype(np.int64)
    alone = [BedChain(setup, nominal_rate_hz=80.0) for _ in range(3)]
    shared = [BedChain(setup, nominal_rate_hz=80.0) for _ in range(3)]
    for a in range(0, 400, 40):
        batch = (np.arange(a, a + 40, dtype=np.uint64), t_ns[a : a + 40], f[a : a + 40], None)
        for c in alone:
            c.process(*batch)
        process_many(shared, [batch] * 3)
    work_before = shared[1].muscles.work.work_j.copy()

    def broken(rec):
        raise FloatingPointError("injected")

    shared[1].muscles.segmenter.feed = broken
    batch = (np.arange(400, 440, dtype=np.uint64), t_ns[400:440], f[400:440], None)
    got = process_many(shared, [batch] * 3)
    assert isinstance(got[1], FloatingPointError)
    np.testing.assert_array_equal(shared[1].muscles.work.work_j, work_before)
    for k in (0, 2):
        want = alone[k].process(*batch)
        for name in ("work_j", "fiber_length_change_m", "force_n", "flags"):
            np.testing.assert_array_equal(getattr(got[k].muscles, name), getattr(want.muscles, name), name)
        assert np.any(got[k].muscles.work_j != 0.0), "the trial is under way: the work is not all zero"
