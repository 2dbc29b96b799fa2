"""Per-sample muscle states: geometry → passive forces → static optimization (eq. 5) → Hill model (eq. 6-9).

:func:`muscle_states` is pure and vectorized over a batch; :class:`WorkIntegrator` carries the running
work and fibre length change across batches (reset at the start of each set). Sign conventions
(docs/muscle-model.md):

- moments and moment arms: + flexion; forces ≥ 0 (magnitudes, as eq. 5);
- v_m > 0 shortening (eq. 9); power ``P = F v_m`` > 0 when the fibre shortens under load (it delivers
  work, concentric), < 0 when it is stretched (eccentric);
- cumulative work ``W = ∫ (P_A + P_P) dt``; fibre length change ``Δl_m = l_m − l_m(set start)``, + elongation.
  Table 2 uses "elongation positive" for force, length change and work, so a muscle force there is
  −F and Table-2 work is −∫F dl_m = ∫ F v_m dt = W: the same number.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from musclemon.ejaem.geometry import BedGeometry, band_moment_nm
from musclemon.errors import ModelError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model import static_opt as so
from musclemon.model.curves import HillCurves, default_curves
from musclemon.model.hill import MIN_CAPACITY, MIN_FIBER_LENGTH_NORM, MuscleParameters, activation, fiber_state

FLAG_ACTIVATION_CLIPPED = int(pb.ESTIMATE_FLAG_ACTIVATION_CLIPPED)
FLAG_ANGLE_OUT_OF_RANGE = int(pb.ESTIMATE_FLAG_ANGLE_OUT_OF_RANGE)
FLAG_LOAD_EXCEEDS_CAPACITY = int(pb.ESTIMATE_FLAG_LOAD_EXCEEDS_CAPACITY)
FLAG_FIBER_LENGTH_INVALID = int(pb.ESTIMATE_FLAG_FIBER_LENGTH_INVALID)
FLAG_SOLVER_FAILED = int(pb.ESTIMATE_FLAG_SOLVER_FAILED)
FLAG_INVALID_INPUT = int(pb.ESTIMATE_FLAG_INVALID_INPUT)

SERIES_FIELDS: tuple[str, ...] = (
    "mt_length_m",
    "moment_arm_m",
    "force_n",
    "active_n",
    "passive_n",
    "fiber_length_m",
    "fiber_velocity_m_s",
    "activation",
    "active_power_w",
    "passive_power_w",
    "work_j",
    "fiber_length_change_m",
)
"""The (n, m) arrays of :class:`MuscleStates`, named as the fields of ``musclemon.v1.MuscleSeries``."""


@dataclass(frozen=True)
class ModelOptions:
    """Choices of the muscle model (docs/adr/0030-static-optimization-reading.md).

    Attributes
    ----------
    solver : "waterfill" (exact closed form, default) or "piqp" (solver of record, a loop; docs/benchmarks.md).
    bounds : "paper" (0 ≤ F_A cos φ ≤ F0, eq. 5) or "physiological" (≤ f_A(l) f(v) F0 cos φ, as OpenSim).
    cost : "total" (Σ (F_mt / A)², the paper's eq. 5) or "active" (Σ (F_A cos φ / A)²).
    inertia : include [I]·α (True) or use the paper's α = 0 (False).
    moment_arm : "paper" (sagittal projection, Fig. 6b) or "excursion" (−dl/dθ) in the moment balance.
    """

    solver: Literal["waterfill", "piqp"] = "waterfill"
    bounds: Literal["paper", "physiological"] = "paper"
    cost: Literal["total", "active"] = "total"
    inertia: bool = True
    moment_arm: Literal["paper", "excursion"] = "paper"

    def __post_init__(self) -> None:
        allowed = {
            "solver": ("waterfill", "piqp"),
            "bounds": ("paper", "physiological"),
            "cost": ("total", "active"),
            "moment_arm": ("paper", "excursion"),
        }
        for name, values in allowed.items():
            if getattr(self, name) not in values:
                raise ModelError(f"model option {name}={getattr(self, name)!r} is not one of {values}")


@dataclass
class MuscleStates:
    """Muscle states of a batch: (n, m) arrays in SI (see :data:`SERIES_FIELDS`) plus per-sample status.

    Attributes
    ----------
    names : muscle names (columns).
    mt_length_m, moment_arm_m : geometry (moment arm: paper's definition, + flexion).
    mt_velocity_m_s : dl_mt/dt, m/s.
    force_n : muscle-tendon force F_mt, N.
    active_n, passive_n : fibre forces F_A, F_P, N.
    fiber_length_m, fiber_velocity_m_s : l_m (eq. 8), v_m (eq. 9, + shortening).
    activation : a in [0, 1].
    active_power_w, passive_power_w : F_A v_m, F_P v_m, W.
    work_j, fiber_length_change_m : running sums, filled by :class:`WorkIntegrator` (zeros before).
    solver_status : (n,) ``SolverStatus``; moment_residual_nm : (n,); flags : (n,) ``EstimateFlag`` bits.
    """

    names: tuple[str, ...]
    mt_length_m: np.ndarray
    moment_arm_m: np.ndarray
    mt_velocity_m_s: np.ndarray
    force_n: np.ndarray
    active_n: np.ndarray
    passive_n: np.ndarray
    fiber_length_m: np.ndarray
    fiber_velocity_m_s: np.ndarray
    activation: np.ndarray
    active_power_w: np.ndarray
    passive_power_w: np.ndarray
    work_j: np.ndarray
    fiber_length_change_m: np.ndarray
    solver_status: np.ndarray
    moment_residual_nm: np.ndarray
    flags: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.force_n.shape[0])

    def series(self, name: str) -> dict[str, np.ndarray]:
        """One muscle's (n,) arrays by MuscleSeries field name."""
        j = self.names.index(name)
        return {f: getattr(self, f)[:, j] for f in SERIES_FIELDS}


@dataclass
class PreparedModel:
    """What :func:`muscle_states` needs from a patient model, extracted once per bed."""

    model: object
    params: MuscleParameters
    bed: BedGeometry
    mass_kg: float
    com_m: float
    inertia_kg_m2: float
    curves: HillCurves = field(default_factory=default_curves)

    @classmethod
    def from_model(cls, model, bed: BedGeometry, curves: HillCurves | None = None) -> PreparedModel:
        """From a ``PatientModel`` (``.muscles``, ``.forearm``, ``.geometry``); validates the architecture."""
        params = MuscleParameters.from_architectures(model.muscles)
        fa = model.forearm
        return cls(
            model,
            params,
            bed,
            float(fa.mass_kg),
            float(fa.com_from_elbow_m),
            float(fa.inertia_about_elbow_kg_m2),
            curves or default_curves(),
        )


@dataclass
class _Constants:
    """Per-model constants of :func:`muscle_states`, computed once (same values as computed per call)."""

    theta_min_rad: float
    theta_max_rad: float
    cos_p: np.ndarray
    tendon_slack_m: np.ndarray
    l0_m: np.ndarray
    v0_m_s: np.ndarray
    f0_n: np.ndarray
    upper_paper_n: np.ndarray
    hi_paper_n: np.ndarray
    half_inv_weight: np.ndarray
    gravity_k: float
    l1_m: float
    s1_m: float
    h_m: float
    table: object  # the model's GeometryTable when its geometry() is PatientModel's, else None
    bounds_by_n: dict = field(default_factory=dict)
    last_kinematic: tuple | None = None  # (key, θ/ω-only arrays) of the last batch, see _muscle_states_valid

    def paper_bounds(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(lo, (lo, hi) stacked) of n samples with the paper's bounds 0 ≤ x ≤ F0 cos φ (read-only, shared)."""
        got = self.bounds_by_n.get(n)
        if got is None:
            m = self.hi_paper_n.shape[0]
            lo = np.zeros((n, m))
            lo_hi = np.stack([lo, np.broadcast_to(self.hi_paper_n, (n, m))], axis=1)
            lo.setflags(write=False)
            lo_hi.setflags(write=False)
            got = (lo, lo_hi)
            if len(self.bounds_by_n) < 64:
                self.bounds_by_n[n] = got
        return got


def _constants(prep: PreparedModel) -> _Constants:
    c = prep.__dict__.get("_constants")
    if c is None:
        from musclemon.model.patient_model import PatientModel

        table = getattr(prep.model, "table", None)
        if getattr(type(prep.model), "geometry", None) is not PatientModel.geometry:
            table = None
        p = prep.params
        cos_p = p.cos_pennation
        upper = p.f0_n * cos_p
        g = prep.bed
        c = _Constants(
            float(prep.model.theta_min_rad),
            float(prep.model.theta_max_rad),
            cos_p,
            p.tendon_slack_m,
            p.l0_m,
            p.v0_m_s,
            p.f0_n,
            upper,
            np.maximum(upper, 0.0),
            0.5 / so.weights_from_pcsa(p.pcsa_m2),
            # the same Python-float product as so.gravity_moment_nm's −m g d
            -prep.mass_kg * so.GRAVITY_M_S2 * prep.com_m,
            g.l1_m,
            g.s1_m,
            g.h_m,
            table,
        )
        prep.__dict__["_constants"] = c
    return c


def _geometry(prep: PreparedModel, theta: np.ndarray) -> tuple[np.ndarray, object]:
    """Model geometry where θ is inside the model's range; returns (in-range mask, GeometrySample at clamped θ)."""
    mdl = prep.model
    finite = np.isfinite(theta)
    inside = finite & (theta >= mdl.theta_min_rad) & (theta <= mdl.theta_max_rad)
    th = np.where(inside, theta, 0.5 * (mdl.theta_min_rad + mdl.theta_max_rad))
    return inside, mdl.geometry(th)


def muscle_states(
    prep: PreparedModel,
    *,
    theta_rad: np.ndarray,
    omega_rad_s: np.ndarray,
    alpha_rad_s2: np.ndarray,
    rope_force_n: np.ndarray,
    options: ModelOptions | None = None,
) -> MuscleStates:
    """Muscle states of a batch of n samples (vectorized; one bad sample never fails the batch).

    Parameters
    ----------
    prep : the patient's model and bed.
    theta_rad, omega_rad_s, alpha_rad_s2 : (n,) elbow angle, velocity, acceleration from the EJAEM.
    rope_force_n : (n,) band force |F_rope|, N.
    options : model choices (default :class:`ModelOptions`).

    Returns
    -------
    MuscleStates
        ``work_j`` and ``fiber_length_change_m`` are zero; :class:`WorkIntegrator` fills them.
        Samples with a non-finite input are ``SKIPPED`` with flag INVALID_INPUT; samples with θ outside the
        model's range are ``SKIPPED`` with flag ANGLE_OUT_OF_RANGE; their muscle values are NaN.
    """
    opt = options or ModelOptions()
    theta = np.asarray(theta_rad, float).reshape(-1)
    n = theta.shape[0]
    omega, alpha, force = (np.asarray(a, float).reshape(-1) for a in (omega_rad_s, alpha_rad_s2, rope_force_n))
    for name, a in (("omega_rad_s", omega), ("alpha_rad_s2", alpha), ("rope_force_n", force)):
        if a.shape != (n,):
            raise ModelError(f"{name} has shape {a.shape}, expected ({n},) like theta_rad")
    if opt.solver == "waterfill":
        fast = _muscle_states_valid(prep, theta, omega, alpha, force, opt)
        if fast is not None:
            return fast
    p = prep.params
    m = len(p.names)
    inputs_ok = np.isfinite(theta) & np.isfinite(omega) & np.isfinite(force) & np.isfinite(alpha)
    inside, geo = _geometry(prep, theta)
    ok = inputs_ok & inside
    flags = np.zeros(n, dtype=np.uint32)
    flags[~inputs_ok] |= FLAG_INVALID_INPUT
    flags[inputs_ok & ~inside] |= FLAG_ANGLE_OUT_OF_RANGE

    l_mt = np.asarray(geo.mt_length_m, float)
    r_paper = np.asarray(geo.moment_arm_m, float)
    r_eq = r_paper if opt.moment_arm == "paper" else np.asarray(geo.excursion_moment_arm_m, float)
    v_mt = np.asarray(geo.dl_dtheta_m, float) * np.where(ok, omega, 0.0)[:, None]
    fs = fiber_state(l_mt, v_mt, p, prep.curves)
    cos_p = p.cos_pennation
    passive_mt = fs.passive_fiber_n * cos_p

    th_ok = np.where(ok, theta, 0.0)
    b = so.required_active_moment_nm(
        inertia_kg_m2=prep.inertia_kg_m2 if opt.inertia else 0.0,
        alpha_rad_s2=np.where(ok, alpha, 0.0),
        band_moment_nm=band_moment_nm(th_ok, np.where(ok, force, 0.0), prep.bed),
        gravity_moment_nm=so.gravity_moment_nm(th_ok, mass_kg=prep.mass_kg, com_from_elbow_m=prep.com_m),
        passive_force_n=passive_mt,
        moment_arm_m=r_eq,
    )
    b = np.where(ok, b, np.nan)
    upper = p.f0_n * cos_p if opt.bounds == "paper" else fs.active_capacity_n * cos_p
    upper = np.broadcast_to(upper, (n, m))
    problem = so.make_problem(r_eq, b, p.pcsa_m2, upper, offset_n=passive_mt if opt.cost == "total" else None)
    sol = so.solve_waterfill(problem) if opt.solver == "waterfill" else so.solve_piqp(problem)

    x = sol.force_n  # active contribution to F_mt
    active_fiber = x / cos_p
    a, clipped = activation(active_fiber, fs.active_capacity_n)
    force_mt = x + passive_mt
    nanrow = ~ok[:, None]

    def _mask(arr: np.ndarray) -> np.ndarray:
        return np.where(nanrow, np.nan, arr)

    flags[(sol.status == so.LEAST_VIOLATION)] |= FLAG_LOAD_EXCEEDS_CAPACITY
    flags[(sol.status == so.FAILED)] |= FLAG_SOLVER_FAILED
    flags[ok & clipped.any(axis=1)] |= FLAG_ACTIVATION_CLIPPED
    flags[ok & fs.fiber_length_invalid.any(axis=1)] |= FLAG_FIBER_LENGTH_INVALID
    status = np.where(ok, sol.status, so.SKIPPED).astype(np.int32)
    resid = np.where(ok, sol.moment_residual_nm, np.nan)
    passive_fiber = _mask(fs.passive_fiber_n)
    vm = _mask(fs.fiber_velocity_m_s)
    active_fiber = _mask(active_fiber)
    return MuscleStates(
        names=p.names,
        mt_length_m=_mask(l_mt),
        moment_arm_m=_mask(r_paper),
        mt_velocity_m_s=_mask(v_mt),
        force_n=_mask(force_mt),
        active_n=active_fiber,
        passive_n=passive_fiber,
        fiber_length_m=_mask(fs.fiber_length_m),
        fiber_velocity_m_s=vm,
        activation=_mask(a),
        active_power_w=active_fiber * vm,
        passive_power_w=passive_fiber * vm,
        work_j=np.zeros((n, m)),
        fiber_length_change_m=np.zeros((n, m)),
        solver_status=status,
        moment_residual_nm=resid,
        flags=flags,
    )


def _muscle_states_valid(
    prep: PreparedModel,
    theta: np.ndarray,
    omega: np.ndarray,
    alpha: np.ndarray,
    force: np.ndarray,
    opt: ModelOptions,
) -> MuscleStates | None:
    """:func:`muscle_states` for a batch whose every sample is usable, or None when one is not.

    The same operations in the same order as the general path (so the same bits), without its masks,
    wrappers and per-call constants: the estimator calls this ~15 times a second per bed.
    """
    c = _constants(prep)
    n = theta.shape[0]
    if n == 0:
        return None
    # every input finite (a sum of finite values is finite unless it overflows, which only sends the
    # batch to the general path) and every angle inside the model's range
    if not (
        math.isfinite(float(np.add.reduce(theta + omega + alpha + force)))
        and np.minimum.reduce(theta) >= c.theta_min_rad
        and np.maximum.reduce(theta) <= c.theta_max_rad
    ):
        return None
    p = prep.params
    m = len(p.names)
    # everything that depends on θ and ω only; a resting arm (slack band: θ = θ0, ω = 0) gives the same
    # batch again and again, and then it is reused (the same inputs, so the same values)
    key = (opt, theta.tobytes(), omega.tobytes())
    cached = c.last_kinematic
    if cached is not None and cached[0] == key:
        part = cached[1]
        l_mt, r_paper, v_mt, lm, vm, passive_fiber, length_invalid = (a.copy() for a in part[:7])
        r_eq, capacity, passive_mt, slope_l, grav, passive_moment, hi, geo_ok = part[7:]
    else:
        part = _kinematic_part(prep, c, theta, omega, opt)
        c.last_kinematic = (key, part)
        l_mt, r_paper, v_mt, lm, vm, passive_fiber, length_invalid = (a.copy() for a in part[:7])
        r_eq, capacity, passive_mt, slope_l, grav, passive_moment, hi, geo_ok = part[7:]
    if not geo_ok:
        return None
    # b of eq. (5) (so.required_active_moment_nm with geometry.band_moment_nm and so.gravity_moment_nm)
    band = -force * slope_l
    b = (prep.inertia_kg_m2 if opt.inertia else 0.0) * alpha - band - grav - passive_moment
    if not math.isfinite(float(np.add.reduce(b))):
        return None  # the solver's finiteness check of b; passive_mt is in b already
    off = passive_mt if opt.cost == "total" else np.zeros((n, m))
    if opt.bounds == "paper":
        lo, lo_hi = c.paper_bounds(n)
        sol = so.solve_waterfill_valid(r_eq, b, lo, hi, off, c.half_inv_weight, lo_hi=lo_hi)
    else:
        sol = so.solve_waterfill_valid(r_eq, b, np.zeros((n, m)), hi, off, c.half_inv_weight)
    cos_p = c.cos_p

    x = sol.force_n  # active contribution to F_mt
    active_fiber = x / cos_p
    if np.minimum.reduce(capacity, axis=None) > MIN_CAPACITY:
        raw = active_fiber / capacity  # hill.activation where every capacity is positive
        clipped = (raw > 1.0 + 1e-9) | (raw < -1e-9)
        a = np.minimum(np.maximum(raw, 0.0), 1.0)
    else:
        a, clipped = activation(active_fiber, capacity)
    flags = np.zeros(n, dtype=np.uint32)
    least = sol.status == so.LEAST_VIOLATION
    if np.logical_or.reduce(least):
        flags[least] |= FLAG_LOAD_EXCEEDS_CAPACITY
    if np.logical_or.reduce(clipped, axis=None):
        flags[clipped.any(axis=1)] |= FLAG_ACTIVATION_CLIPPED
    if np.logical_or.reduce(length_invalid, axis=None):
        flags[length_invalid.any(axis=1)] |= FLAG_FIBER_LENGTH_INVALID
    return MuscleStates(
        names=p.names,
        mt_length_m=l_mt,
        moment_arm_m=r_paper,
        mt_velocity_m_s=v_mt,
        force_n=x + passive_mt,
        active_n=active_fiber,
        passive_n=passive_fiber,
        fiber_length_m=lm,
        fiber_velocity_m_s=vm,
        activation=a,
        active_power_w=active_fiber * vm,
        passive_power_w=passive_fiber * vm,
        work_j=np.zeros((n, m)),
        fiber_length_change_m=np.zeros((n, m)),
        solver_status=sol.status,
        moment_residual_nm=sol.moment_residual_nm,
        flags=flags,
    )


def _kinematic_part(prep: PreparedModel, c: _Constants, theta: np.ndarray, omega: np.ndarray, opt: ModelOptions):
    """The θ- and ω-only part of :func:`_muscle_states_valid`: geometry, fibre state, gravity and passive moments."""
    n = theta.shape[0]
    m = len(prep.params.names)
    if c.table is not None:  # PatientModel.geometry without its range check (done by the caller) and record
        v = c.table.evaluate(theta)
        l_mt, r_paper, r_exc, dl_dtheta = v[:, 0:7], v[:, 7:14], v[:, 14:21], v[:, 21:28]
    else:
        geo = prep.model.geometry(theta)
        l_mt = np.asarray(geo.mt_length_m, float)
        r_paper = np.asarray(geo.moment_arm_m, float)
        r_exc = np.asarray(geo.excursion_moment_arm_m, float)
        dl_dtheta = np.asarray(geo.dl_dtheta_m, float)
    r_eq = r_paper if opt.moment_arm == "paper" else r_exc
    v_mt = dl_dtheta * omega[:, None]

    # fibre state (hill.fiber_state, eq. 6, 8, 9)
    cos_p = c.cos_p
    lm = (l_mt - c.tendon_slack_m) / cos_p
    vm = -v_mt / cos_p
    l_norm = lm / c.l0_m
    length_invalid = l_norm <= MIN_FIBER_LENGTH_NORM
    l_eval = np.maximum(l_norm, MIN_FIBER_LENGTH_NORM)
    fa, fp, fv = prep.curves.all_forces(l_eval, vm / c.v0_m_s)
    passive_fiber = fp * c.f0_n
    capacity = fa * fv * c.f0_n
    passive_mt = passive_fiber * cos_p

    # the θ-only terms of b (geometry.band_moment_nm's dL/dθ, so.gravity_moment_nm) and Σ r p
    sin_t = np.sin(theta)
    cos_t = np.cos(theta)
    slope_l = c.l1_m * (c.s1_m * sin_t - c.h_m * cos_t) / np.hypot(c.h_m - c.l1_m * sin_t, c.s1_m - c.l1_m * cos_t)
    grav = c.gravity_k * cos_t
    passive_moment = np.einsum("nm,nm->n", r_eq, passive_mt)
    if opt.bounds == "paper":
        hi = np.broadcast_to(c.hi_paper_n, (n, m))
        geo_ok = math.isfinite(float(np.add.reduce(r_eq, axis=None)))  # the solver's finiteness checks
    else:
        hi = np.maximum(capacity * cos_p, 0.0)
        geo_ok = math.isfinite(float(np.add.reduce(r_eq, axis=None) + np.add.reduce(hi, axis=None)))
    return (
        l_mt,
        r_paper,
        v_mt,
        lm,
        vm,
        passive_fiber,
        length_invalid,
        r_eq,
        capacity,
        passive_mt,
        slope_l,
        grav,
        passive_moment,
        hi,
        geo_ok,
    )


class WorkIntegrator:
    """Running fibre work and length change per muscle, carried across batches (causal).

    ``work_j[k] = work_j[k−1] + ½ (P[k−1] + P[k]) (t[k] − t[k−1])`` with P = P_A + P_P (trapezoid);
    no increment across a gap, a restart or a skipped sample (the sum holds its value). ``reset`` marks
    samples where a new set starts: there the work is 0 and the length reference is taken.
    """

    def __init__(self, n_muscles: int) -> None:
        self._m = n_muscles
        self._work = np.zeros(n_muscles)
        self._last_power: np.ndarray | None = None
        self._last_t: float | None = None
        self._ref_length = np.full(n_muscles, np.nan)

    def update(
        self,
        t_s: np.ndarray,
        states: MuscleStates,
        *,
        reset: np.ndarray,
        no_increment: np.ndarray,
        power_w: np.ndarray | None = None,
    ) -> None:
        """Fill ``states.work_j`` and ``states.fiber_length_change_m`` in place.

        Parameters
        ----------
        t_s : (n,) sample times, s.
        states : the batch's states (from :func:`muscle_states`).
        reset : (n,) bool, a set starts at this sample.
        no_increment : (n,) bool, do not integrate from the previous sample (gap, restart, bad time).
        power_w : (n, m), optional
            ``states.active_power_w + states.passive_power_w`` when the caller has it already.
        """
        t = np.asarray(t_s, float)
        n = t.shape[0]
        if n == 0:
            return
        power = states.active_power_w + states.passive_power_w if power_w is None else power_w
        if self._last_power is not None and not np.logical_or.reduce(reset):
            self._update_carried(t, states, power, no_increment)
            return
        p_prev = np.vstack([self._last_power if self._last_power is not None else power[:1], power[:-1]])
        t_prev = np.concatenate([[self._last_t if self._last_t is not None else t[0]], t[:-1]])
        dt = t - t_prev
        inc = 0.5 * (p_prev + power) * dt[:, None]
        bad = no_increment | reset | ~(dt > 0) | ~np.isfinite(inc).all(axis=1)
        inc[bad] = 0.0
        idx = np.where(reset, np.arange(n), -1)
        last_reset = np.maximum.accumulate(idx)
        # Sequential running sum from the carried value (np.cumsum adds in order), so that the result is
        # bit-identical however the stream is cut into batches (the estimator coalesces batches).
        work = np.empty_like(inc)
        acc = self._work
        bounds = [0, *np.flatnonzero(reset).tolist(), n]
        for a, b in itertools.pairwise(bounds):
            if a == b:
                continue
            if reset[a]:
                acc = np.zeros(self._m)
            seg = np.cumsum(np.vstack([acc[None, :], inc[a:b]]), axis=0)[1:]
            work[a:b] = seg
            acc = seg[-1]
        # length reference: the fibre length at the last reset (or carried)
        lm = states.fiber_length_m
        ref = np.where(last_reset[:, None] >= 0, lm[np.maximum(last_reset, 0)], self._ref_length[None, :])
        change = lm - ref
        states.work_j = work
        states.fiber_length_change_m = change
        self._work = work[-1].copy()
        if np.isfinite(power[-1]).all():
            self._last_power, self._last_t = power[-1].copy(), float(t[-1])
        else:
            self._last_power, self._last_t = None, None
        self._ref_length = ref[-1].copy()

    def _carries(self, t: np.ndarray, power: np.ndarray, reset: np.ndarray) -> bool:
        """Whether :meth:`update` takes :meth:`_update_carried` for these (float64, (n,) and (n, m)) inputs."""
        return (
            self._last_power is not None
            and t.ndim == 1
            and t.shape[0] > 0
            and t.dtype == np.float64
            and power.dtype == np.float64
            and power.shape == (t.shape[0], self._m)
            and not np.logical_or.reduce(reset)
        )

    @staticmethod
    def update_many(
        integrators: list[WorkIntegrator],
        t_s: list[np.ndarray],
        states: list[MuscleStates],
        *,
        reset: list[np.ndarray],
        no_increment: list[np.ndarray],
        power_w: list[np.ndarray],
    ) -> list[Exception | None]:
        """:meth:`update` of each integrator (distinct ones) with its batch, bit for bit, stacked where it can be.

        The integrators in the carried case (no set start, finite power carried) with the same batch length
        are done in one pass over a (beds, samples, muscles) stack: every step is elementwise, and the
        running sum is ``np.cumsum`` along the samples of each bed, which adds in the same order as the
        bed's own ``np.cumsum(axis=0)``. The others are updated one by one.

        Returns
        -------
        list
            Per integrator, the exception its update raised, or None.
        """
        errors: list[Exception | None] = [None] * len(integrators)
        groups: dict[tuple[int, int], list[int]] = {}
        alone: list[int] = []
        for k, it in enumerate(integrators):
            try:
                t = np.asarray(t_s[k], float)
                # the stack's arithmetic is the bed's own only for these dtypes and shapes
                lm, ni = states[k].fiber_length_m, no_increment[k]
                if (
                    it._carries(t, power_w[k], reset[k])
                    and lm.shape == power_w[k].shape
                    and lm.dtype == np.float64
                    and ni.shape == t.shape
                    and ni.dtype == np.bool_
                ):
                    groups.setdefault(power_w[k].shape, []).append(k)
                else:
                    alone.append(k)
            except Exception:  # let its own update raise it
                alone.append(k)
        for idx in groups.values():
            if len(idx) == 1:
                alone.extend(idx)
                continue
            try:
                WorkIntegrator._update_carried_stacked(
                    [integrators[k] for k in idx],
                    [t_s[k] for k in idx],
                    [states[k] for k in idx],
                    [no_increment[k] for k in idx],
                    [power_w[k] for k in idx],
                )
            except Exception:  # nothing written yet: each alone (the same values, raised where they belong)
                alone.extend(idx)
        for k in alone:
            try:
                integrators[k].update(
                    t_s[k], states[k], reset=reset[k], no_increment=no_increment[k], power_w=power_w[k]
                )
            except Exception as exc:
                errors[k] = exc
        return errors

    @staticmethod
    def _update_carried_stacked(
        integrators: list[WorkIntegrator],
        t_s: list[np.ndarray],
        states: list[MuscleStates],
        no_increment: list[np.ndarray],
        power_w: list[np.ndarray],
    ) -> None:
        """:meth:`_update_carried` of beds with (n,) times and (n, m) powers alike, on (B, n[, m]) stacks."""
        power = np.stack(power_w)
        t = np.stack([np.asarray(x, float) for x in t_s])
        no_inc = np.stack(no_increment)
        p_prev = np.empty_like(power)
        p_prev[:, 0] = [it._last_power for it in integrators]
        p_prev[:, 1:] = power[:, :-1]
        t_prev = np.empty_like(t)
        t_prev[:, 0] = [it._last_t for it in integrators]
        t_prev[:, 1:] = t[:, :-1]
        dt = t - t_prev
        p_prev += power
        p_prev *= 0.5
        inc = p_prev * dt[:, :, None]
        # the general test, skipped when it cannot find anything (a finite sum: every increment finite)
        if not (
            np.minimum.reduce(dt, axis=None) > 0
            and not np.logical_or.reduce(no_inc, axis=None)
            and math.isfinite(float(np.add.reduce(inc, axis=None)))
        ):
            bad = no_inc | ~(dt > 0) | ~np.isfinite(inc).all(axis=2)
            inc[bad] = 0.0
        acc_inc = np.empty((inc.shape[0], inc.shape[1] + 1, inc.shape[2]))
        acc_inc[:, 0] = [it._work for it in integrators]
        acc_inc[:, 1:] = inc
        work = np.cumsum(acc_inc, axis=1)[:, 1:]  # per bed and muscle, the same additions in the same order
        change = np.stack([st.fiber_length_m for st in states])
        change -= np.stack([it._ref_length for it in integrators])[:, None, :]
        last_work = work[:, -1].copy()
        last_power = power[:, -1].copy()
        carry = np.isfinite(last_power).all(axis=1).tolist()
        last_t = t[:, -1].tolist()
        for k, (it, st) in enumerate(zip(integrators, states, strict=True)):
            st.work_j = work[k]
            st.fiber_length_change_m = change[k]
            it._work = last_work[k]
            if carry[k]:
                it._last_power, it._last_t = last_power[k], last_t[k]
            else:
                it._last_power, it._last_t = None, None

    def _update_carried(self, t: np.ndarray, states: MuscleStates, power: np.ndarray, no_increment: np.ndarray) -> None:
        """:meth:`update` of a batch without a set start, after a sample with finite power (same arithmetic)."""
        p_prev = np.empty_like(power)
        p_prev[0] = self._last_power
        p_prev[1:] = power[:-1]
        t_prev = np.empty_like(t)
        t_prev[0] = self._last_t
        t_prev[1:] = t[:-1]
        dt = t - t_prev
        p_prev += power
        p_prev *= 0.5
        inc = p_prev * dt[:, None]
        # the general test, skipped when it cannot find anything (a finite sum: every increment finite)
        if not (
            np.minimum.reduce(dt) > 0
            and not np.logical_or.reduce(no_increment)
            and math.isfinite(float(np.add.reduce(inc, axis=None)))
        ):
            bad = no_increment | ~(dt > 0) | ~np.isfinite(inc).all(axis=1)
            inc[bad] = 0.0
        acc_inc = np.empty((inc.shape[0] + 1, inc.shape[1]))
        acc_inc[0] = self._work
        acc_inc[1:] = inc
        work = np.cumsum(acc_inc, axis=0)[1:]
        states.work_j = work
        states.fiber_length_change_m = states.fiber_length_m - self._ref_length
        self._work = work[-1].copy()
        if math.isfinite(float(np.add.reduce(power[-1]))) or np.isfinite(power[-1]).all():
            self._last_power, self._last_t = power[-1].copy(), float(t[-1])
        else:
            self._last_power, self._last_t = None, None
