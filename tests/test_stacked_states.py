"""Several beds' batches in one stacked pass give each bed the very bits it gets alone (exact replay)."""

from __future__ import annotations

import numpy as np
import pytest
from _muscle_fixtures import cosine_trial

from musclemon.bedsetup import load_setup, parse_setup
from musclemon.model.chain import BedChain, process_many
from musclemon.model.stacked import muscle_states_many
from musclemon.model.states import SERIES_FIELDS, ModelOptions, PreparedModel, muscle_states

from conftest import EXAMPLE_SETUP

PER_SAMPLE = ("solver_status", "moment_residual_nm", "flags")


def _variant(text: str, mass_kg: float, s1_mm: float, h_mm: float) -> str:
    """The example setup for another patient at another bed (different constants per row)."""
    return (
        text.replace("body_mass_kg = 70.0", f"body_mass_kg = {mass_kg}")
        .replace("S1_mm = 1080", f"S1_mm = {s1_mm}")
        .replace("H_mm = 230", f"H_mm = {h_mm}")
    )


@pytest.fixture(scope="module")
def setups():
    text = EXAMPLE_SETUP.read_text()
    out = [load_setup(EXAMPLE_SETUP)]
    for mass, s1, h in ((55.0, 1050, 220), (92.0, 1110, 245), (70.0, 1080, 260)):
        varied = _variant(text, mass, s1, h)
        assert varied != text
        out.append(parse_setup(varied, source="variant"))
    return out


@pytest.fixture(scope="module")
def trials(setups):
    return [(t, f) for t, _, f in (cosine_trial(s, reps=2, slow_down=0.1 * k) for k, s in enumerate(setups))]


def _assert_same_bits(a, b, where: str) -> None:
    for name in (*SERIES_FIELDS, *PER_SAMPLE):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, f"{where}: {name} shape {x.shape} vs {y.shape}"
        assert x.tobytes() == y.tobytes(), f"{where}: {name} differs (max |Δ| {np.nanmax(np.abs(x - y))})"


def test_stacked_chains_equal_chains_run_alone_bit_for_bit(setups, trials, monkeypatch):
    import musclemon.model.stacked as stacked_module

    stacked_beds = []
    real = stacked_module._stacked

    def counting(preps, inputs, opt):
        stacked_beds.append(len(preps))
        return real(preps, inputs, opt)

    monkeypatch.setattr(stacked_module, "_stacked", counting)
    alone = [BedChain(s, nominal_rate_hz=80.0) for s in setups]
    stacked = [BedChain(s, nominal_rate_hz=80.0) for s in setups]
    sizes = (10, 7, 1, 13)  # each bed its own batch sizes: the rounds' compositions vary
    pos = [0] * len(setups)
    rng = np.random.default_rng(3)
    rounds = 0
    while any(p < t[0].size for p, t in zip(pos, trials, strict=True)):
        members, batches = [], []
        for k, (t, f) in enumerate(trials):
            if pos[k] >= t.size or rng.random() < 0.2:  # a bed may sit a round out
                continue
            n = sizes[(rounds + k) % len(sizes)]
            a, b = pos[k], min(t.size, pos[k] + n)
            force = f[a:b].copy()
            if rounds == 5 and k == 1:
                force[0] = np.nan  # an invalid sample: that bed leaves the stack for this round
            batches.append((np.arange(a, b, dtype=np.uint64), np.round(t[a:b] * 1e9).astype(np.int64), force, None))
            members.append(k)
            pos[k] = b
        results = process_many([stacked[k] for k in members], batches)
        for k, batch, got in zip(members, batches, results, strict=True):
            assert not isinstance(got, Exception), got
            want = alone[k].process(*batch[:3], batch[3])
            _assert_same_bits(want.muscles, got.muscles, f"round {rounds} bed {k}")
            assert [s.SerializeToString() for s in want.summaries] == [s.SerializeToString() for s in got.summaries]
        rounds += 1
    assert rounds > 50
    assert len(stacked_beds) > 0.8 * rounds and max(stacked_beds) == len(setups), stacked_beds[:20]


def test_beds_the_fast_path_refuses_are_computed_alone(setups):
    preps = [PreparedModel.from_model(BedChain(s).prep.model, s.geometry) for s in setups[:3]]
    theta = np.linspace(0.3, 2.0, 12)
    omega = np.full(12, 0.8)
    alpha = np.zeros(12)
    force = np.linspace(5.0, 40.0, 12)
    out_of_range = theta.copy()
    out_of_range[3] = 3.5  # beyond the model's range: skipped and flagged by the general path
    inputs = [
        (theta, omega, alpha, force),
        (out_of_range, omega, alpha, force),
        (theta[:5], omega[:5], alpha[:5], force[:5]),
    ]
    other = ModelOptions(bounds="physiological", cost="active", inertia=False)
    options = (ModelOptions(), other, ModelOptions(solver="piqp"))
    for opts in options:
        many = muscle_states_many(preps, inputs, opts)
        for k, (p, (th, om, al, f)) in enumerate(zip(preps, inputs, strict=True)):
            one = muscle_states(p, theta_rad=th, omega_rad_s=om, alpha_rad_s2=al, rope_force_n=f, options=opts)
            _assert_same_bits(one, many[k], f"{opts} bed {k}")
    assert np.isnan(many[1].force_n[3]).all()


def test_a_failing_chain_gets_its_error_and_the_others_their_results(setups, trials):
    good = BedChain(setups[0], nominal_rate_hz=80.0)
    bad = BedChain(setups[1], nominal_rate_hz=80.0)
    t, f = trials[0]
    batch = (np.arange(10, dtype=np.uint64), np.round(t[:10] * 1e9).astype(np.int64), f[:10], None)
    wrong = (np.arange(10, dtype=np.uint64), np.round(t[:10] * 1e9).astype(np.int64), f[:4], None)  # lengths differ
    got = process_many([good, bad], [batch, wrong])
    assert isinstance(got[1], Exception)
    alone = BedChain(setups[0], nominal_rate_hz=80.0).process(*batch[:3])
    _assert_same_bits(alone.muscles, got[0].muscles, "the good bed")
