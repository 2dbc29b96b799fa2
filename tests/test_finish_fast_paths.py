"""The per-bed finish's fast paths (segmenter, stacked work integral) give the old code's bits exactly.

Long simulated sessions (several sets and repetitions, a set longer than the set buffer's first capacity)
go through the current code and through the reference copy of the code before the fast paths
(tests/_reference_finish.py), in batches of 1, 7, 10, 33 samples and whole, with gaps, NaN forces (NaN
powers), NaN angles, and set starts and ends inside batches.
"""

from __future__ import annotations

import copy

import _reference_finish as ref
import numpy as np
import pytest
from test_summary import run

from musclemon.bedsetup import load_setup, parse_setup
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.chain import BedChain, _MusclePipeline, process_many, run_offline
from musclemon.model.states import MuscleStates, WorkIntegrator, muscle_states
from musclemon.model.summary import Records, Segmenter, SegmenterOptions
from musclemon.tools.bench_estimator import simulated_forces

from conftest import EXAMPLE_SETUP

RATE_HZ = 100.0
N_SAMPLES = 9000


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE_SETUP)


@pytest.fixture(scope="module")
def forces(setup):
    return simulated_forces(setup, N_SAMPLES, RATE_HZ)[:4]


@pytest.fixture(scope="module")
def session(setup, forces):
    """Records of a whole simulated session (the offline chain), with NaN angles and powers in places."""
    f = forces[0]
    t = np.arange(f.size) / RATE_HZ
    off = run_offline(setup, t, f)
    kin, m = off.kinematics, off.muscles
    theta = np.asarray(kin.theta_rad, float).copy()
    theta[[1500, 1501, 4200]] = np.nan
    power = m.active_power_w + m.passive_power_w
    power[[900, 3100, 3101]] = np.nan
    rec = Records(
        t_device_ns=np.round(t * 1e9).astype(np.int64),
        theta_rad=theta,
        omega_rad_s=np.asarray(kin.omega_rad_s, float),
        rope_force_n=np.asarray(kin.rope_force_n, float),
        band_length_m=np.asarray(kin.band_length_m, float),
        force_n=m.force_n,
        fiber_length_m=m.fiber_length_m,
        fiber_velocity_m_s=m.fiber_velocity_m_s,
        power_w=power,
    )
    sets = [s for s in off.summaries if isinstance(s, pb.SetSummary)]
    assert len(sets) >= 2 and sum(s.repetitions for s in sets) >= 8
    # a set longer than the buffer's first capacity: its buffers grow while it is open
    assert max(s.t_end_device_ns - s.t_start_device_ns for s in sets) > 1024 / RATE_HZ * 1e9
    return m.names, rec


def _feed(seg, rec: Records, sizes) -> tuple[np.ndarray, list[bytes]]:
    out, starts = run(seg, rec, sizes)  # the batches of test_summary, cut by ``sizes`` in turn
    return starts, [m.SerializeToString() for m in out]


@pytest.mark.parametrize("sizes", [(1,), (7,), (10,), (33,), (N_SAMPLES,), (10, 1, 33, 7, 2)])
@pytest.mark.parametrize(
    "options", [SegmenterOptions(), SegmenterOptions(rest_s=2.0, max_set_s=20.0, hysteresis_rad=0.0)]
)
def test_segmenter_gives_the_reference_bits(session, sizes, options):
    names, rec = session
    want_starts, want = _feed(ref.Segmenter(names, ref.SegmenterOptions(**vars(options))), rec, sizes)
    seg = Segmenter(names, options)
    got_starts, got = _feed(seg, rec, sizes)
    assert got == want
    assert got_starts.tobytes() == want_starts.tobytes()
    assert want_starts.sum() >= 2 and len(want) >= 8


def test_segmenter_times_that_could_wrap_take_the_general_path(session):
    """Times near the int64 limits: the fast path must not decide what the general one's arithmetic does."""
    names, rec = session
    part = rec.slice(0, 3000)
    for shift in (2**62 - 40 * 10**9, -(2**62) - 10**9, 2**63 - 31 * 10**9):
        shifted = copy.copy(part)
        shifted.t_device_ns = part.t_device_ns + np.int64(shift)
        want = _feed(ref.Segmenter(names), shifted, (10,))
        got = _feed(Segmenter(names), shifted, (10,))
        assert got[1] == want[1] and got[0].tobytes() == want[0].tobytes()


def _variants(setup):
    text = EXAMPLE_SETUP.read_text()
    out = [setup]
    for mass in (55.0, 92.0, 80.0):
        out.append(parse_setup(text.replace("body_mass_kg = 70.0", f"body_mass_kg = {mass}"), source="variant"))
    return out


def test_process_many_finish_gives_the_reference_bits(setup, forces):
    """Rounds of several beds (each its own batch sizes, gaps, NaN forces, beds sitting a round out):
    work, length change, flags and summaries as the reference finish of each bed alone."""
    setups = _variants(setup)
    chains = [BedChain(s, nominal_rate_hz=RATE_HZ) for s in setups]
    refs = [BedChain(s, nominal_rate_hz=RATE_HZ) for s in setups]
    ref_pipes = [ref.ReferencePipeline(c.names) for c in refs]
    sizes = (10, 7, 1, 33, 10, 10)
    f_all = [f.copy() for f in forces]
    f_all[1][[700, 701, 2500]] = np.nan  # invalid forces: NaN muscle powers
    f_all[2][1200:1210] = np.nan
    pos = [0] * len(chains)
    rng = np.random.default_rng(5)
    rounds = n_summaries = 0
    while any(p < N_SAMPLES for p in pos):
        members, batches = [], []
        for k in range(len(chains)):
            if pos[k] >= N_SAMPLES or rng.random() < 0.1:
                continue
            n = sizes[(rounds + k) % len(sizes)]
            a, b = pos[k], min(N_SAMPLES, pos[k] + n)
            seq = np.arange(a, b, dtype=np.uint64)
            t_ns = np.round(seq * (1e9 / RATE_HZ)).astype(np.int64)
            gap = None
            if rounds % 97 == 13:
                gap = np.zeros(b - a, bool)
                gap[0] = True
            batches.append((seq, t_ns, f_all[k][a:b], gap))
            members.append(k)
            pos[k] = b
        got = process_many([chains[k] for k in members], batches)
        for k, batch, res in zip(members, batches, got, strict=True):
            assert not isinstance(res, Exception), res
            kin = refs[k].ejaem.process(*batch)
            th, om, al, fo = _MusclePipeline.inputs(kin)
            st = muscle_states(refs[k].prep, theta_rad=th, omega_rad_s=om, alpha_rad_s2=al, rope_force_n=fo)
            want, summaries = ref_pipes[k].finish(batch[1], kin, st)
            for name in ("work_j", "fiber_length_change_m", "flags", "force_n"):
                x, y = getattr(want, name), getattr(res.muscles, name)
                assert x.shape == y.shape and x.tobytes() == y.tobytes(), f"round {rounds} bed {k}: {name}"
            assert [s.SerializeToString() for s in summaries] == [s.SerializeToString() for s in res.summaries]
            n_summaries += len(summaries)
        rounds += 1
    assert n_summaries >= 20


def test_update_many_equals_each_update(setup):
    """The stacked work integral: beds carried or not, of different lengths, with resets, gaps and NaNs."""
    rng = np.random.default_rng(11)
    m = 7
    ints = [WorkIntegrator(m) for _ in range(6)]
    refs = [ref.WorkIntegrator(m) for _ in range(6)]
    t0 = [0.0] * 6
    for r in range(300):
        args = []
        for k in range(6):
            n = (10, 10, 10, 7, 7, 1)[k] if r % 5 else 10
            t = t0[k] + np.arange(1, n + 1) * 0.01
            t0[k] = float(t[-1])
            power = rng.normal(size=(n, m)) * 10.0 ** rng.integers(-3, 3)
            if rng.random() < 0.05:
                power[rng.integers(n)] = np.nan
            if rng.random() < 0.03:
                power[-1, 2] = np.inf
            reset = np.zeros(n, bool)
            if rng.random() < 0.05:
                reset[rng.integers(n)] = True
            no_inc = rng.random(n) < 0.03
            if rng.random() < 0.02:
                t = t.copy()
                t[0] = t[0] - 1.0  # time going back: no increment
            lm = rng.normal(size=(n, m))
            args.append((t, power, reset, no_inc, lm))
        new_states = [_fake_states(a[4], m) for a in args]
        ref_states = [_fake_states(a[4], m) for a in args]
        errs = WorkIntegrator.update_many(
            ints,
            [a[0] for a in args],
            new_states,
            reset=[a[2] for a in args],
            no_increment=[a[3] for a in args],
            power_w=[a[1] for a in args],
        )
        assert errs == [None] * 6
        for k, a in enumerate(args):
            refs[k].update(a[0], ref_states[k], reset=a[2], no_increment=a[3], power_w=a[1])
            for name in ("work_j", "fiber_length_change_m"):
                x, y = getattr(ref_states[k], name), getattr(new_states[k], name)
                assert x.tobytes() == y.tobytes(), f"step {r} bed {k} {name}"


def _fake_states(lm: np.ndarray, m: int) -> MuscleStates:
    n = lm.shape[0]
    z = np.zeros((n, m))
    return MuscleStates(
        names=tuple(f"m{j}" for j in range(m)),
        mt_length_m=z,
        moment_arm_m=z,
        mt_velocity_m_s=z,
        force_n=z,
        active_n=z,
        passive_n=z,
        fiber_length_m=lm,
        fiber_velocity_m_s=z,
        activation=z,
        active_power_w=z,
        passive_power_w=z,
        work_j=np.zeros((n, m)),
        fiber_length_change_m=np.zeros((n, m)),
        solver_status=np.zeros(n, np.int32),
        moment_residual_nm=np.zeros(n),
        flags=np.zeros(n, np.uint32),
    )
