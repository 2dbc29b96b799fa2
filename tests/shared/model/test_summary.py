"""Sets, repetitions, phases and Table-2 statistics (signs as the paper's Table 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from musclemon.bedsetup import load_setup
from musclemon.ejaem.geometry import band_length_m
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model.summary import Records, Segmenter, SegmenterOptions, group_velocities

from helpers.muscle_fixtures import NAMES, cosine_trial
from helpers.paths import EXAMPLE_SETUP

FLEXORS = [NAMES.index(m) for m in ("BRA", "BRD", "BICl", "BICs")]
# a fibre length that shortens 3 cm per radian of flexion for flexors and lengthens 2 cm/rad for extensors
SLOPE = np.array([0.02, 0.02, 0.02, -0.03, -0.03, -0.03, -0.03])


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE_SETUP)


def records(setup, t, theta, force) -> Records:
    """Per-sample records as the chain makes them (θ clamped at θ0 while the band is slack, as the EJAEM does)."""
    g = setup.geometry
    theta = np.maximum(theta, setup.taut_angle_rad)
    length = np.where(force > 0, band_length_m(theta, g), g.l0_m)
    omega = np.gradient(theta, t)
    lm = 0.1 + SLOPE[None, :] * theta[:, None]
    vm = -np.gradient(lm, t, axis=0)
    fm = np.where(np.isin(np.arange(7), FLEXORS), 10.0 * force[:, None], 1.0)
    return Records(
        t_device_ns=np.round(t * 1e9).astype(np.int64),
        theta_rad=theta,
        omega_rad_s=omega,
        rope_force_n=force,
        band_length_m=length,
        force_n=fm,
        fiber_length_m=lm,
        fiber_velocity_m_s=vm,
        power_w=fm * vm,
    )


def run(seg: Segmenter, rec: Records, sizes=(10_000,)) -> tuple[list, np.ndarray]:
    out, starts, a, k = [], [], 0, 0
    while a < len(rec):
        b = min(len(rec), a + sizes[k % len(sizes)])
        st, s = seg.feed(rec.slice(a, b))
        starts.append(st)
        out += s
        a, k = b, k + 1
    out += seg.flush()
    return out, np.concatenate(starts)


def test_two_sets_with_their_repetitions_and_phases(setup):
    t, th, f = cosine_trial(setup, reps=3, sets=2, rest_s=12.0, up_s=1.5, down_s=2.0)
    out, starts = run(Segmenter(NAMES), records(setup, t, th, f))
    kinds = [type(m).__name__ for m in out]
    assert kinds == ["RepetitionSummary"] * 3 + ["SetSummary"] + ["RepetitionSummary"] * 3 + ["SetSummary"]
    assert starts.sum() == 2
    reps = [m for m in out if isinstance(m, pb.RepetitionSummary)]
    assert [(r.set_index, r.rep_index) for r in reps] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    for r in reps:
        # the band is slack below θ0: the EJAEM clamps there, and so the ROM is top − θ at the start
        assert math.degrees(r.theta_max_rad) == pytest.approx(125.0, abs=0.01)
        # the concentric phase runs from the last sample within 0.5° of θ0 (where the band gets taut) to the
        # first within 0.5° of the top; the eccentric one from there until the band goes slack (|F| ≤ 1 N)
        lo, top, tol = setup.taut_angle_rad - math.radians(8.0), math.radians(125.0), math.radians(0.5)
        u_start = math.acos(1 - 2 * (setup.taut_angle_rad + tol - lo) / (top - lo)) / math.pi
        u_top = math.acos(2 * tol / (top - lo) - 1) / math.pi
        assert r.concentric_duration_s == pytest.approx(1.5 * (u_top - u_start), abs=0.03)
        t_peak = r.t_start_device_ns * 1e-9 + r.concentric_duration_s
        t_slack = t[(t > t_peak) & (f <= 1.0)][0]
        assert r.eccentric_duration_s == pytest.approx(t_slack - t_peak, abs=1e-6)
        assert 0 < r.time_under_tension_s <= r.concentric_duration_s + r.eccentric_duration_s + 1e-9
        assert r.peak_rope_force_n == pytest.approx(f.max(), rel=1e-9)
        assert r.velocity_loss_pct < 1.0  # all repetitions equally fast
    sets = [m for m in out if isinstance(m, pb.SetSummary)]
    assert [s.repetitions for s in sets] == [3, 3]
    assert sets[0].t_end_device_ns < sets[1].t_start_device_ns


def test_table2_signs_and_rope_work(setup):
    t, th, f = cosine_trial(setup, reps=1)
    rec = records(setup, t, th, f)
    out, _ = run(Segmenter(NAMES), rec)
    rep, st = out
    rope = st.loads[0]
    assert rope.name == "rope" and [x.name for x in st.loads[1:]] == list(NAMES)
    assert rope.max_length_change_m > 0.2, "the band elongates: positive length change"
    assert rope.mean_force_n < 0 and rope.max_force_n == pytest.approx(-f.max())
    # Table 2's work of the rope: the extreme of the running −∫|F| dL, reached at the top (≈ −∫ over the stretch)
    top = int(np.argmax(th))
    L = rec.band_length_m
    expected = -np.sum(0.5 * (f[1 : top + 1] + f[:top]) * np.diff(L[: top + 1]))
    assert rope.work_j == pytest.approx(expected, rel=1e-3)
    assert rope.work_j < 0 and abs(rope.net_work_j) < 0.05 * abs(rope.work_j)  # an elastic band gives it back
    assert rope.concentric_work_j == pytest.approx(expected, rel=0.02)
    assert rope.eccentric_work_j == pytest.approx(-expected, rel=0.02)
    bra = st.loads[1 + NAMES.index("BRA")]
    trc = st.loads[1 + NAMES.index("TRClt")]
    assert bra.max_length_change_m < 0 and trc.max_length_change_m > 0  # flexors shorten, extensors lengthen
    assert bra.work_j > 0 and bra.concentric_work_j > 0 > bra.eccentric_work_j
    assert bra.mean_force_n < 0 and bra.max_force_n < bra.mean_force_n
    assert rep.loads[0].work_j == pytest.approx(rope.work_j, rel=0.05)


def test_small_tremor_does_not_split_repetitions(setup):
    t, th, f = cosine_trial(setup, reps=3)
    rng = np.random.default_rng(3)
    th = th + np.radians(rng.uniform(-1.0, 1.0, th.size)) * (f > 0)
    out, _ = run(Segmenter(NAMES), records(setup, t, th, f))
    assert [type(m).__name__ for m in out] == ["RepetitionSummary"] * 3 + ["SetSummary"]


def test_velocity_loss_against_the_best_repetition(setup):
    t, th, f = cosine_trial(setup, reps=4, slow_down=0.2)
    out, _ = run(Segmenter(NAMES), records(setup, t, th, f))
    reps = out[:4]
    v = [r.mean_concentric_omega_rad_s for r in reps]
    expect = [100 * (1 - x / max(v[: i + 1])) for i, x in enumerate(v)]
    assert [r.velocity_loss_pct for r in reps] == pytest.approx(expect)
    assert reps[3].velocity_loss_pct == pytest.approx(100 * (1 - 1 / 1.6), abs=1.0)
    assert out[4].max_velocity_loss_pct == pytest.approx(reps[3].velocity_loss_pct)


def test_a_set_without_a_full_repetition_is_dropped_and_counted(setup):
    t, th, f = cosine_trial(setup, reps=2, top_rad=setup.taut_angle_rad + math.radians(10.0))
    seg = Segmenter(NAMES)
    out, starts = run(seg, records(setup, t, th, f))
    assert out == [] and seg.dropped_sets == 1 and starts.sum() == 1


def test_segmentation_is_batch_invariant(setup):
    t, th, f = cosine_trial(setup, reps=3, sets=2, slow_down=0.1)
    rec = records(setup, t, th, f)
    a, sa = run(Segmenter(NAMES), rec)
    b, sb = run(Segmenter(NAMES), rec, sizes=(1, 5, 33, 2, 80))
    assert [m.SerializeToString() for m in a] == [m.SerializeToString() for m in b]
    np.testing.assert_array_equal(sa, sb)


def test_group_velocities_are_fig13_group_means(setup):
    t, th, f = cosine_trial(setup, reps=1)
    rec = records(setup, t, th, f)
    groups = {g.group: g for g in group_velocities(rec, NAMES)}
    assert sorted(groups) == [1, 2, 3, 4]
    v = rec.fiber_velocity_m_s
    g1 = v[:, [NAMES.index("BICs"), NAMES.index("BICl")]].mean(axis=1)
    assert groups[1].mean_fiber_velocity_m_s == pytest.approx(g1.mean())
    assert groups[1].peak_shortening_velocity_m_s == pytest.approx(g1.max())
    assert groups[2].peak_shortening_velocity_m_s > 0  # extensors shorten during the eccentric phase


def test_nan_angles_inside_a_set_do_not_break_it(setup):
    t, th, f = cosine_trial(setup, reps=3)
    rec = records(setup, t, th, f)
    rec.theta_rad = rec.theta_rad.copy()
    rec.theta_rad[400:405] = np.nan
    rec.power_w = rec.power_w.copy()
    rec.power_w[400:405] = np.nan
    out, _ = run(Segmenter(NAMES, SegmenterOptions(rest_s=3.0)), rec)
    assert [type(m).__name__ for m in out] == ["RepetitionSummary"] * 3 + ["SetSummary"]
    assert all(np.isfinite(x.work_j) for x in out[-1].loads)
