"""Muscle states of several beds' batches in one vectorized pass (the estimator's round).

:func:`musclemon.model.states.muscle_states` costs about a hundred numpy calls per batch whatever its
size, so a ward of beds sending 10-sample batches spends its time on call overhead, not arithmetic.
:func:`muscle_states_many` stacks the samples of every bed of a round into one (N, 7) problem, each row
carrying its own bed's constants (architecture, bed geometry, forearm), and runs the same operations
in the same order as ``states._muscle_states_valid``: every operation is element- or row-wise, so each
bed gets the very bits it would get alone (tests/test_stacked_states.py), whatever else was in the
round. That keeps the estimator's outputs independent of the timing of its input (exact replay).

A bed whose batch the fast path would not take (a non-finite input, an angle outside the model's range,
a model without a geometry table, other curves, the piqp solver) is computed alone by ``muscle_states``,
as before (docs/adr/0082-stacked-muscle-states.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from musclemon.model import static_opt as so
from musclemon.model.hill import MIN_CAPACITY, MIN_FIBER_LENGTH_NORM
from musclemon.model.states import (
    FLAG_ACTIVATION_CLIPPED,
    FLAG_FIBER_LENGTH_INVALID,
    FLAG_LOAD_EXCEEDS_CAPACITY,
    ModelOptions,
    MuscleStates,
    PreparedModel,
    _constants,
    muscle_states,
)

KinematicsIn = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""(θ rad, ω rad/s, α rad/s², |F_rope| N) of one batch, each (n,) float."""


def muscle_states_many(
    preps: Sequence[PreparedModel], inputs: Sequence[KinematicsIn], options: ModelOptions | None = None
) -> list[MuscleStates]:
    """``[muscle_states(p, θ, ω, α, F) for each bed]``, bit for bit, in one pass for the beds that allow it.

    Parameters
    ----------
    preps : the beds' prepared models (a bed may appear once per round).
    inputs : per bed, (θ, ω, α, |F|) of its batch: (n_k,) float arrays (ω, α already zero where the
        EJAEM gave θ but no derivative, as ``_MusclePipeline`` does).
    options : model choices (default :class:`ModelOptions`).
    """
    opt = options or ModelOptions()
    if len(preps) != len(inputs):
        raise ValueError(f"{len(preps)} models for {len(inputs)} batches")
    out: list[MuscleStates | None] = [None] * len(preps)
    stack = [k for k, p in enumerate(preps) if _stackable(p, preps, inputs[k], opt)]
    if len(stack) >= 2:
        for k, states in zip(stack, _stacked([preps[k] for k in stack], [inputs[k] for k in stack], opt), strict=True):
            out[k] = states
    for k, p in enumerate(preps):
        if out[k] is None:
            th, om, al, f = inputs[k]
            out[k] = muscle_states(p, theta_rad=th, omega_rad_s=om, alpha_rad_s2=al, rope_force_n=f, options=opt)
    return out  # type: ignore[return-value]


def _stackable(p: PreparedModel, preps: Sequence[PreparedModel], kin: KinematicsIn, opt: ModelOptions) -> bool:
    """The batch would take ``_muscle_states_valid``'s fast path, with the first model's curves and muscles."""
    if opt.solver != "waterfill":
        return False
    theta, omega, alpha, force = kin
    n = theta.shape[0]
    if n == 0 or omega.shape != (n,) or alpha.shape != (n,) or force.shape != (n,):
        return False
    c = _constants(p)
    first = preps[0]
    if c.table is None or p.params.names != first.params.names:
        return False
    cv, c0 = p.curves, first.curves
    if not (cv.active is c0.active and cv.passive is c0.passive and cv.velocity is c0.velocity):
        return False
    return bool(
        math.isfinite(float(np.add.reduce(theta + omega + alpha + force)))
        and np.minimum.reduce(theta) >= c.theta_min_rad
        and np.maximum.reduce(theta) <= c.theta_max_rad
    )


def _per_row(values: list, counts: np.ndarray) -> np.ndarray:
    """Each bed's constant (scalar or (m,)) repeated over its rows: (N,) or (N, m)."""
    return np.repeat(np.asarray(values, dtype=float), counts, axis=0)


def _stacked(preps: list[PreparedModel], inputs: list[KinematicsIn], opt: ModelOptions) -> list[MuscleStates]:
    """``_muscle_states_valid`` and ``_kinematic_part`` over the stacked rows; a bed failing a check is redone alone."""
    cs = [_constants(p) for p in preps]
    counts = np.array([kin[0].shape[0] for kin in inputs], dtype=np.intp)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    theta = np.concatenate([kin[0] for kin in inputs])
    omega = np.concatenate([kin[1] for kin in inputs])
    alpha = np.concatenate([kin[2] for kin in inputs])
    force = np.concatenate([kin[3] for kin in inputs])
    n, m = theta.shape[0], len(preps[0].params.names)

    # geometry: each bed's own table (its coefficients differ), one evaluation per bed
    v = np.concatenate([c.table.evaluate(kin[0]) for c, kin in zip(cs, inputs, strict=True)])
    l_mt, r_paper, r_exc, dl_dtheta = v[:, 0:7], v[:, 7:14], v[:, 14:21], v[:, 21:28]
    r_eq = r_paper if opt.moment_arm == "paper" else r_exc
    v_mt = dl_dtheta * omega[:, None]

    cos_p = _per_row([c.cos_p for c in cs], counts)
    f0 = _per_row([c.f0_n for c in cs], counts)
    lm = (l_mt - _per_row([c.tendon_slack_m for c in cs], counts)) / cos_p
    vm = -v_mt / cos_p
    l_norm = lm / _per_row([c.l0_m for c in cs], counts)
    length_invalid = l_norm <= MIN_FIBER_LENGTH_NORM
    l_eval = np.maximum(l_norm, MIN_FIBER_LENGTH_NORM)
    fa, fp, fv = preps[0].curves.all_forces(l_eval, vm / _per_row([c.v0_m_s for c in cs], counts))
    passive_fiber = fp * f0
    capacity = fa * fv * f0
    passive_mt = passive_fiber * cos_p

    sin_t = np.sin(theta)
    cos_t = np.cos(theta)
    l1 = _per_row([c.l1_m for c in cs], counts)
    s1 = _per_row([c.s1_m for c in cs], counts)
    h = _per_row([c.h_m for c in cs], counts)
    slope_l = l1 * (s1 * sin_t - h * cos_t) / np.hypot(h - l1 * sin_t, s1 - l1 * cos_t)
    grav = _per_row([c.gravity_k for c in cs], counts) * cos_t
    passive_moment = np.einsum("nm,nm->n", r_eq, passive_mt)
    if opt.bounds == "paper":
        hi = _per_row([c.hi_paper_n for c in cs], counts)
        finite_rows = np.isfinite(r_eq).all(axis=1)
    else:
        hi = np.maximum(capacity * cos_p, 0.0)
        finite_rows = np.isfinite(r_eq).all(axis=1) & np.isfinite(hi).all(axis=1)

    band = -force * slope_l
    inertia = _per_row([p.inertia_kg_m2 if opt.inertia else 0.0 for p in preps], counts)
    b = inertia * alpha - band - grav - passive_moment
    finite_rows &= np.isfinite(b)
    bed_ok = np.logical_and.reduceat(finite_rows, starts)
    off = passive_mt if opt.cost == "total" else np.zeros((n, m))
    if not bed_ok.all():
        # leave the bed to muscle_states; the others' rows are row-wise and unaffected by its values
        row_ok = np.repeat(bed_ok, counts)
        b = np.where(row_ok, b, 0.0)
        r_eq, hi, off = (np.where(row_ok[:, None], a, 0.0) for a in (r_eq, hi, off))
    lo = np.zeros((n, m))
    sol = so.solve_waterfill_valid(r_eq, b, lo, hi, off, _per_row([c.half_inv_weight for c in cs], counts))

    x = sol.force_n
    active_fiber = x / cos_p
    with np.errstate(divide="ignore", invalid="ignore"):
        usable = capacity > MIN_CAPACITY  # hill.activation; f / capacity where every capacity is positive
        raw = np.where(usable, active_fiber / np.where(usable, capacity, 1.0), np.where(active_fiber > 0, np.inf, 0.0))
    clipped = (raw > 1.0 + 1e-9) | (raw < -1e-9)
    a = np.minimum(np.maximum(raw, 0.0), 1.0)
    flags = np.zeros(n, dtype=np.uint32)
    flags[sol.status == so.LEAST_VIOLATION] |= FLAG_LOAD_EXCEEDS_CAPACITY
    flags[clipped.any(axis=1)] |= FLAG_ACTIVATION_CLIPPED
    flags[length_invalid.any(axis=1)] |= FLAG_FIBER_LENGTH_INVALID
    force_mt = x + passive_mt
    active_power = active_fiber * vm
    passive_power = passive_fiber * vm

    result: list[MuscleStates] = []
    for k, p in enumerate(preps):
        if not bed_ok[k]:
            th, om, al, f = inputs[k]
            result.append(muscle_states(p, theta_rad=th, omega_rad_s=om, alpha_rad_s2=al, rope_force_n=f, options=opt))
            continue
        rows = slice(int(starts[k]), int(starts[k] + counts[k]))
        nk = int(counts[k])
        result.append(
            MuscleStates(
                names=p.params.names,
                mt_length_m=l_mt[rows],
                moment_arm_m=r_paper[rows],
                mt_velocity_m_s=v_mt[rows],
                force_n=force_mt[rows],
                active_n=active_fiber[rows],
                passive_n=passive_fiber[rows],
                fiber_length_m=lm[rows],
                fiber_velocity_m_s=vm[rows],
                activation=a[rows],
                active_power_w=active_power[rows],
                passive_power_w=passive_power[rows],
                work_j=np.zeros((nk, m)),
                fiber_length_change_m=np.zeros((nk, m)),
                solver_status=sol.status[rows],
                moment_residual_nm=sol.moment_residual_nm[rows],
                flags=flags[rows],
            )
        )
    return result
