"""Per-sample muscle states: geometry → passive forces → static optimization (eq. 5) → Hill model (eq. 6-9).

One implementation, over rows: :func:`muscle_state_rows` takes the samples of any number of beds one after
the other as one (N, 7) problem in which every row carries its own bed's constants (architecture, bed
geometry, forearm, PCSA weights), and runs each equation once for all rows; :func:`muscle_states_many`
stacks the beds' batches for it, and :func:`muscle_states` is that for one bed (a round of one). Every
operation is element- or row-wise, so a bed's numbers do not depend on which other beds shared its round
(tests/shared/model/test_states.py), which keeps replay exact.

:func:`integrate_work_rows` carries the running work and fibre length change of each bed across batches
(reset at the start of each set), again over the rows of all beds at once, with each bed's carried value
an explicit :class:`WorkState`; :func:`integrate_work` stacks the beds' batches for it.

Sign conventions (docs/muscle-model.md):

- moments and moment arms: + flexion; forces ≥ 0 (magnitudes, as eq. 5);
- v_m > 0 shortening (eq. 9); power ``P = F v_m`` > 0 when the fibre shortens under load (it delivers
  work, concentric), < 0 when it is stretched (eccentric);
- cumulative work ``W = ∫ (P_A + P_P) dt``; fibre length change ``Δl_m = l_m − l_m(set start)``, + elongation.
  Table 2 uses "elongation positive" for force, length change and work, so a muscle force there is
  −F and Table-2 work is −∫F dl_m = ∫ F v_m dt = W: the same number.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import TYPE_CHECKING, Literal

import numba
import numpy as np

from musclemon.ejaem.geometry import BedGeometry, band_moment_nm
from musclemon.errors import ModelError
from musclemon.messages import musclemon_pb2 as pb
from musclemon.model import static_opt as so
from musclemon.model.curves import HillCurves, default_curves
from musclemon.model.hill import FiberState, MuscleParameters, activation_at, fiber_state

if TYPE_CHECKING:
    from musclemon.model.geometry_table import GeometryTable

FLAG_ACTIVATION_CLIPPED = int(pb.ESTIMATE_FLAG_ACTIVATION_CLIPPED)
FLAG_ANGLE_OUT_OF_RANGE = int(pb.ESTIMATE_FLAG_ANGLE_OUT_OF_RANGE)
FLAG_LOAD_EXCEEDS_CAPACITY = int(pb.ESTIMATE_FLAG_LOAD_EXCEEDS_CAPACITY)
FLAG_FIBER_LENGTH_INVALID = int(pb.ESTIMATE_FLAG_FIBER_LENGTH_INVALID)
FLAG_SOLVER_FAILED = int(pb.ESTIMATE_FLAG_SOLVER_FAILED)
FLAG_INVALID_INPUT = int(pb.ESTIMATE_FLAG_INVALID_INPUT)
FLAG_PASSIVE_EXCEEDS_BOUND = int(pb.ESTIMATE_FLAG_PASSIVE_EXCEEDS_BOUND)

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
"""The (n, m) arrays of :class:`MuscleStates`, named as the fields of ``musclemon.v2.MuscleBatch``."""


@dataclass(frozen=True)
class ModelOptions:
    """Choices of the muscle model (docs/adr/0030-static-optimization-reading.md).

    Attributes
    ----------
    solver : "waterfill" (exact closed form, default), "piqp" (solver of record, a loop) or "slsqp" (scipy,
        the naive baseline of ``musclemon bench model``); docs/benchmarks.md.
    bounds : "paper" (0 ≤ F_mt ≤ F0, eq. 5 as written) or "physiological" (0 ≤ F_A ≤ f_A(l) f(v) F0, as OpenSim).
    cost : "total" (Σ (F_mt / A)², the paper's eq. 5) or "active" (Σ (F_A cos φ / A)²).
    inertia : include [I]·α (True) or use the paper's α = 0 (False).
    """

    solver: Literal["waterfill", "piqp", "slsqp"] = "waterfill"
    bounds: Literal["paper", "physiological"] = "paper"
    cost: Literal["total", "active"] = "total"
    inertia: bool = True

    def __post_init__(self) -> None:
        allowed = {
            "solver": ("waterfill", "piqp", "slsqp"),
            "bounds": ("paper", "physiological"),
            "cost": ("total", "active"),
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
    mt_length_m : l_mt (eq. 7), m.
    moment_arm_m : the paper's moment arm r' (Fig. 6b: distance of the sagittally projected line of action
        to the axis), m, + flexion; reported, not used in the balance.
    axis_moment_arm_m : r' |e'|, the moment about the elbow axis per newton of muscle force (= −dl_mt/dθ),
        m; what eq. (5)'s balance uses.
    mt_velocity_m_s : dl_mt/dt, m/s.
    force_n : muscle-tendon force F_mt, N.
    active_n, passive_n : fibre forces F_A, F_P, N.
    fiber_length_m, fiber_velocity_m_s : l_m (eq. 8), v_m (eq. 9, + shortening).
    activation : a in [0, 1].
    active_power_w, passive_power_w : F_A v_m, F_P v_m, W.
    work_j, fiber_length_change_m : running sums, filled by :func:`integrate_work` (zeros before).
    solver_status : (n,) ``SolverStatus``; moment_residual_nm : (n,); flags : (n,) ``EstimateFlag`` bits.
    """

    names: tuple[str, ...]
    mt_length_m: np.ndarray
    moment_arm_m: np.ndarray
    axis_moment_arm_m: np.ndarray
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
    """What the muscle states need from a patient model, extracted once per bed.

    Attributes
    ----------
    model : a ``PatientModel`` (or any object with ``muscles``, ``forearm``, ``geometry(θ)``,
        ``theta_min_rad``, ``theta_max_rad``).
    params : the muscles' architecture as (m,) arrays.
    bed : the bed's geometry (for the band's moment).
    mass_kg, com_m, inertia_kg_m2 : the forearm-hand segment.
    curves : the Hill curves.
    """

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
        so.weights_from_pcsa(params.pcsa_m2)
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

    @cached_property
    def _table(self) -> GeometryTable | None:
        """The model's Ψ4 table when its ``geometry`` is PatientModel's table lookup (looked up once)."""
        table = getattr(self.model, "table", None)
        return table if table is not None and _has_table_geometry(self.model) else None

    def geometry_columns(self, theta_rad: np.ndarray) -> np.ndarray:
        """(n, 28): l_mt, the paper's moment arm, the axis (excursion) moment arm and dl_mt/dθ, 7 columns each.

        θ must be finite and inside the model's range (the caller replaces other angles first).
        """
        if self._table is not None:
            return self._table.evaluate(theta_rad)
        g = self.model.geometry(theta_rad)
        return np.hstack(
            [np.asarray(a, float) for a in (g.mt_length_m, g.moment_arm_m, g.excursion_moment_arm_m, g.dl_dtheta_m)]
        )


def _has_table_geometry(model: object) -> bool:
    """Whether ``model.geometry`` is PatientModel's table lookup (then ``model.table`` is used directly)."""
    from musclemon.model.patient_model import PatientModel

    return getattr(type(model), "geometry", None) is PatientModel.geometry


KinematicsIn = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""(θ rad, ω rad/s, α rad/s², |F_rope| N) of one batch, each (n,) float."""


def muscle_states(
    prep: PreparedModel,
    *,
    theta_rad: np.ndarray,
    omega_rad_s: np.ndarray,
    alpha_rad_s2: np.ndarray,
    rope_force_n: np.ndarray,
    options: ModelOptions | None = None,
) -> MuscleStates:
    """Muscle states of one bed's batch of n samples: :func:`muscle_states_many` with one bed.

    Parameters
    ----------
    prep : the patient's model and bed.
    theta_rad, omega_rad_s, alpha_rad_s2 : (n,) elbow angle, velocity, acceleration from the EJAEM.
    rope_force_n : (n,) band force |F_rope|, N.
    options : model choices (default :class:`ModelOptions`).

    Returns
    -------
    MuscleStates
        ``work_j`` and ``fiber_length_change_m`` are zero; :func:`integrate_work` fills them.
        Samples with a non-finite input are ``SKIPPED`` with flag INVALID_INPUT; samples with θ outside the
        model's range are ``SKIPPED`` with flag ANGLE_OUT_OF_RANGE; their muscle values are NaN.
    """
    return muscle_states_many([prep], [(theta_rad, omega_rad_s, alpha_rad_s2, rope_force_n)], options)[0]


def muscle_states_many(
    preps: Sequence[PreparedModel], inputs: Sequence[KinematicsIn], options: ModelOptions | None = None
) -> list[MuscleStates]:
    """Muscle states of several beds' batches, each equation evaluated once over all their samples.

    Parameters
    ----------
    preps : the beds' prepared models (one per batch; a bed may appear more than once).
    inputs : per bed, (θ, ω, α, |F|) of its batch: (n_k,) arrays.
    options : model choices (default :class:`ModelOptions`), the same for all.

    Returns
    -------
    list of MuscleStates
        One per batch, in order; a bed's values do not depend on the other beds of the call.

    Raises
    ------
    ModelError
        For arrays of mismatched shape (naming the bed's index and the array).
    """
    opt = options or ModelOptions()
    if len(preps) != len(inputs):
        raise ModelError(f"{len(preps)} models for {len(inputs)} batches")
    arrays = [_checked_inputs(k, kin) for k, kin in enumerate(inputs)]
    out: list[MuscleStates | None] = [None] * len(preps)
    # one pass per set of curves and muscles (a ward's beds share them)
    groups: dict[tuple[int, tuple[str, ...]], list[int]] = {}
    for k, p in enumerate(preps):
        groups.setdefault((id(p.curves), p.params.names), []).append(k)
    for idx in groups.values():
        counts, rows = _stacked([arrays[k] for k in idx])
        per_bed, _ = muscle_state_rows([preps[k] for k in idx], counts, *rows, opt)
        for k, st in zip(idx, per_bed, strict=True):
            out[k] = st
    return out  # type: ignore[return-value]


def muscle_state_rows(
    preps: Sequence[PreparedModel],
    counts: np.ndarray,
    theta_rad: np.ndarray,
    omega_rad_s: np.ndarray,
    alpha_rad_s2: np.ndarray,
    rope_force_n: np.ndarray,
    options: ModelOptions | None = None,
) -> tuple[list[MuscleStates], MuscleStates]:
    """Eq. (5)-(9) over the rows of several beds' batches, given as one (N,) array per input: bed ``k``'s
    are the next ``counts[k]`` rows. The beds share their curves and muscles (:func:`muscle_states_many`
    groups them so).

    Returns
    -------
    (per_bed, rows)
        Each bed's :class:`MuscleStates` (views of the rows'), and the states of all the rows (the same
        arrays), for a caller that goes on over the rows (the live chain's work integral).
    """
    opt = options or ModelOptions()
    rows = (theta_rad, omega_rad_s, alpha_rad_s2, rope_force_n)
    return _rows_pass(list(preps), np.asarray(counts, np.intp), rows, opt)


def _stacked(arrays: Sequence[KinematicsIn]) -> tuple[np.ndarray, KinematicsIn]:
    """The batches' row counts and their (θ, ω, α, |F|) one after the other."""
    counts = np.array([a[0].shape[0] for a in arrays], np.intp)
    if len(arrays) == 1:
        return counts, arrays[0]
    return counts, tuple(np.concatenate([a[j] for a in arrays]) for j in range(4))  # type: ignore[return-value]


def _checked_inputs(k: int, kin: KinematicsIn) -> KinematicsIn:
    arrays = [np.asarray(x, float) for x in kin]
    theta, omega, alpha, force = [a if a.ndim == 1 else a.reshape(-1) for a in arrays]
    n = theta.shape[0]
    if omega.shape[0] != n or alpha.shape[0] != n or force.shape[0] != n:
        for name, a in (("omega_rad_s", omega), ("alpha_rad_s2", alpha), ("rope_force_n", force)):
            if a.shape != (n,):
                raise ModelError(f"batch {k}: {name} has shape {a.shape}, expected ({n},) like theta_rad")
    return theta, omega, alpha, force


@dataclass(frozen=True)
class _Rows:
    """Per-row constants of a pass: (N, m) or (N,) arrays (one bed: (1, m) / (1,) that broadcast)."""

    params: MuscleParameters
    weight: np.ndarray
    mass_kg: np.ndarray
    com_m: np.ndarray
    inertia_kg_m2: np.ndarray
    bed: BedGeometry
    theta_min_rad: np.ndarray
    theta_max_rad: np.ndarray


_ROUND_CACHE: dict[tuple[int, ...], tuple[tuple[PreparedModel, ...], _Rows]] = {}
_ROUND_CACHE_SIZE = 8  # the estimator's rounds repeat a few compositions


def _row_constants(preps: Sequence[PreparedModel], counts: np.ndarray) -> _Rows:
    """Per-row constants; one bed's are (1, m) / (1,) arrays that broadcast over its samples (kept on it)."""
    if len(preps) == 1:
        got = preps[0].__dict__.get("_rows")
        if got is None:
            got = preps[0].__dict__["_rows"] = _make_rows(preps, np.ones(1, np.intp))
        return got
    key = (*map(id, preps), *counts.tolist())
    hit = _ROUND_CACHE.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], preps, strict=True)):
        return hit[1]
    rows = _make_rows(preps, counts)
    if len(_ROUND_CACHE) >= _ROUND_CACHE_SIZE:
        _ROUND_CACHE.pop(next(iter(_ROUND_CACHE)))
    _ROUND_CACHE[key] = (tuple(preps), rows)
    return rows


_FIBRE_FIELDS = ("tendon_slack_m", "cos_pennation", "l0_m", "v0_m_s", "f0_n")
"""The blocks of :attr:`MuscleParameters.fibre_table`, in its order: the row vector starts with them."""
_OTHER_FIELDS = ("pcsa_m2", "pennation_rad")
_BED_FIELDS = ("s1_m", "s2_m", "l1_m", "l2_m", "l0_m", "h_m")


def _row_vector(prep: PreparedModel) -> np.ndarray:
    """One bed's per-row constants as one vector (kept on it): the fibre table's five blocks, PCSA, φ
    and the eq.-(5) weights (m each), then mass, centre of mass, inertia, the bed's six lengths and the
    angle range."""
    got = prep.__dict__.get("_row_vector")
    if got is None:
        p = prep.params
        scalars = [prep.mass_kg, prep.com_m, prep.inertia_kg_m2, *(getattr(prep.bed, f) for f in _BED_FIELDS)]
        scalars += [prep.model.theta_min_rad, prep.model.theta_max_rad]
        got = np.concatenate(
            [
                *(np.asarray(getattr(p, f), float) for f in (*_FIBRE_FIELDS, *_OTHER_FIELDS)),
                so.weights_from_pcsa(p.pcsa_m2),
                np.array([float(x) for x in scalars]),
            ]
        )
        got.flags.writeable = False
        prep.__dict__["_row_vector"] = got
    return got


def _make_rows(preps: Sequence[PreparedModel], counts: np.ndarray) -> _Rows:
    """The beds' row vectors stacked and repeated per sample in one step, then cut into the fields (the
    fibre table in one copy, its blocks the parameters of those names)."""
    vectors = [_row_vector(p) for p in preps]
    table = np.repeat(np.stack(vectors), counts, axis=0) if len(vectors) > 1 else vectors[0][None, :]
    n, m = table.shape[0], len(preps[0].params.names)
    nf, no = len(_FIBRE_FIELDS), len(_OTHER_FIELDS)
    fibre = np.ascontiguousarray(table[:, : nf * m].reshape(n, nf, m).transpose(1, 0, 2))
    fibre.flags.writeable = False
    *others, weight = [np.ascontiguousarray(table[:, (nf + k) * m : (nf + k + 1) * m]) for k in range(no + 1)]
    scalar = iter(np.ascontiguousarray(table[:, (nf + no + 1) * m :].T))
    by_name = dict(zip(_FIBRE_FIELDS, fibre, strict=True)) | dict(zip(_OTHER_FIELDS, others, strict=True))
    params = MuscleParameters(preps[0].params.names, **{k: v for k, v in by_name.items() if k != "cos_pennation"})
    params.__dict__["cos_pennation"] = by_name["cos_pennation"]
    params.__dict__["fibre_table"] = fibre
    return _Rows(
        params=params,
        weight=weight,
        mass_kg=next(scalar),
        com_m=next(scalar),
        inertia_kg_m2=next(scalar),
        bed=BedGeometry(*(next(scalar) for _ in _BED_FIELDS)),
        theta_min_rad=next(scalar),
        theta_max_rad=next(scalar),
    )


@dataclass
class _Stage:
    """A pass's rows up to eq. (5): the inputs (stand-ins where not usable), geometry, fibre state, problem."""

    counts: np.ndarray
    constants: _Rows
    ok: np.ndarray
    inputs_ok: np.ndarray
    inside: np.ndarray
    geometry: np.ndarray
    v_mt: np.ndarray
    fibre: FiberState
    passive_mt: np.ndarray
    passive_over: np.ndarray
    problem: so.Problem


def _stage(preps: Sequence[PreparedModel], counts: np.ndarray, rows: KinematicsIn, opt: ModelOptions) -> _Stage:
    """Geometry (eq. 7), fibre state (eq. 6, 8, 9) and the problem of eq. (5) over the stacked rows."""
    bounds = np.array([0, *itertools.accumulate(counts.tolist())], dtype=np.intp)
    theta, omega, alpha, force = rows
    c = _row_constants(preps, counts)
    p = c.params

    # usable rows: finite inputs and θ inside the model's range; the others are computed at a harmless
    # stand-in (mid-range, at rest) and reported as SKIPPED with NaN values
    inputs_ok = np.isfinite(theta + omega + alpha + force)
    inside = (theta >= c.theta_min_rad) & (theta <= c.theta_max_rad)
    ok = inputs_ok & inside
    if not np.logical_and.reduce(ok):
        theta = np.where(ok, theta, 0.5 * (c.theta_min_rad + c.theta_max_rad))
        omega, alpha, force = (np.where(ok, a, 0.0) for a in (omega, alpha, force))

    geo, v_mt, fs, passive_mt = _kinematic(preps, c, bounds, theta, omega)
    l_mt, r_axis = geo[:, 0:7], geo[:, 14:21]

    # eq. (5): Σ F_mt,i r'_i |e'_i| + M' = [I] α, i.e. the moments about the elbow axis, with the passive
    # part of F_mt known (ADR 0030); b, the bounds and the cost offsets row by row in one compiled pass
    n, m = l_mt.shape
    inertia = c.inertia_kg_m2 if opt.inertia else np.zeros(1)
    b = np.empty(n)
    upper = np.empty((n, m))
    offset = np.empty((n, m))
    passive_over = np.empty((n, m), np.bool_)
    _problem_rows(
        inertia,
        np.ascontiguousarray(alpha),
        band_moment_nm(theta, force, c.bed),
        so.gravity_moment_nm(theta, mass_kg=c.mass_kg, com_from_elbow_m=c.com_m),
        passive_mt,
        r_axis,
        p.fibre_table,
        fs.active_capacity_n,
        opt.bounds == "paper",
        opt.cost == "total",
        b,
        upper,
        offset,
        passive_over,
    )
    problem = so.Problem(r_axis, b, c.weight, np.zeros((n, m)), upper, offset)
    return _Stage(counts, c, ok, inputs_ok, inside, geo, v_mt, fs, passive_mt, passive_over, problem)


def _kinematic(
    preps: Sequence[PreparedModel], c: _Rows, bounds: np.ndarray, theta: np.ndarray, omega: np.ndarray
) -> tuple[np.ndarray, np.ndarray, FiberState, np.ndarray]:
    """What depends on θ and ω only: geometry (eq. 7), dl_mt/dt, fibre state (eq. 6, 8, 9), passive F_mt."""
    # Ψ4 (eq. 7): each bed's own table
    if len(preps) == 1:
        geo = preps[0].geometry_columns(theta)
    else:
        geo = np.concatenate(
            [pr.geometry_columns(theta[a:b]) for pr, a, b in zip(preps, bounds[:-1], bounds[1:], strict=True)]
        )
    v_mt = geo[:, 21:28] * omega[:, None]  # eq. (9): dl_mt/dt = (dl_mt/dθ) ω
    fs = fiber_state(geo[:, 0:7], v_mt, c.params, preps[0].curves)  # eq. (6), (8), (9)
    passive_mt = fs.passive_fiber_n * c.params.cos_pennation
    return geo, v_mt, fs, passive_mt


def _fibre_arrays(fs: FiberState) -> tuple[np.ndarray, ...]:
    """The arrays of a :class:`FiberState`, in field order."""
    return tuple(getattr(fs, f.name) for f in fields(fs))


def static_optimization_problems(
    preps: Sequence[PreparedModel], inputs: Sequence[KinematicsIn], options: ModelOptions | None = None
) -> so.Problem:
    """The eq.-(5) problems of the stacked rows of ``inputs`` (what :func:`muscle_states_many` solves).

    Rows that are not usable (non-finite input, θ outside the model's range) hold a stand-in problem.
    """
    counts, rows = _stacked([_checked_inputs(k, kin) for k, kin in enumerate(inputs)])
    return _stage(preps, counts, rows, options or ModelOptions()).problem


@dataclass(frozen=True)
class RelaxedArm:
    """The passive state of a relaxed arm held still at each angle (no band force, ω = α = 0).

    Attributes
    ----------
    theta_rad : (n,) elbow angles, rad.
    passive_moment_nm : (n,) Σ F_P,i cos φ_i r'_i |e'_i|, the passive muscles' moment about the elbow axis,
        N·m, + flexion (eq. 5's passive term of M').
    fiber_length_norm : (n, m) l_m / l0.
    passive_n : (n, m) passive fibre force F_P, N.
    """

    theta_rad: np.ndarray
    passive_moment_nm: np.ndarray
    fiber_length_norm: np.ndarray
    passive_n: np.ndarray


def relaxed_arm(prep: PreparedModel, theta_rad: np.ndarray) -> RelaxedArm:
    """The relaxed arm's passive moment and fibre state at ``theta_rad`` (the same stage as the estimates)."""
    th = np.asarray(theta_rad, float).reshape(-1)
    z = np.zeros_like(th)
    sg = _stage([prep], np.array([th.shape[0]], np.intp), _checked_inputs(0, (th, z, z, z)), ModelOptions())
    if not sg.ok.all():
        bad = float(th[~sg.ok][0])
        raise ModelError(f"elbow angle {bad:g} rad is not finite or outside the model's range")
    moment = np.einsum("nm,nm->n", sg.problem.moment_arm_m, sg.passive_mt)
    return RelaxedArm(th, moment, sg.fibre.fiber_length_m / sg.constants.params.l0_m, sg.fibre.passive_fiber_n)


_SOLVERS = {"waterfill": so.solve_waterfill, "piqp": so.solve_piqp, "slsqp": so.solve_slsqp}


def _rows_pass(
    preps: list[PreparedModel], counts: np.ndarray, rows: KinematicsIn, opt: ModelOptions
) -> tuple[list[MuscleStates], MuscleStates]:
    """Eq. (5)-(9) over the stacked rows of ``preps``' batches (same curves and muscles)."""
    sg = _stage(preps, counts, rows, opt)
    fs = sg.fibre
    pr = sg.problem
    if opt.solver == "waterfill":  # every row is finite (stand-ins replaced the others): the kernel directly
        sol = so.solve_waterfill_valid(
            pr.moment_arm_m, pr.required_moment_nm, pr.lower_n, pr.upper_n, pr.offset_n, 0.5 / pr.weight
        )
    else:
        sol = _SOLVERS[opt.solver](pr)

    n, m = pr.moment_arm_m.shape
    out = np.empty((5, n, m))  # F_A, a, F_mt, P_A, P_P
    flags = np.empty(n, dtype=np.uint32)
    _state_rows(
        np.ascontiguousarray(sol.force_n, float),
        np.ascontiguousarray(sol.status, np.int32),
        sg.constants.params.fibre_table,
        fs.active_capacity_n,
        sg.passive_mt,
        fs.passive_fiber_n,
        fs.fiber_velocity_m_s,
        fs.fiber_length_invalid,
        sg.passive_over,
        out,
        flags,
    )
    geo = sg.geometry
    values = {
        "mt_length_m": geo[:, 0:7],
        "moment_arm_m": geo[:, 7:14],
        "axis_moment_arm_m": geo[:, 14:21],
        "mt_velocity_m_s": sg.v_mt,
        "force_n": out[2],
        "active_n": out[0],
        "passive_n": fs.passive_fiber_n,
        "fiber_length_m": fs.fiber_length_m,
        "fiber_velocity_m_s": fs.fiber_velocity_m_s,
        "activation": out[1],
        "active_power_w": out[3],
        "passive_power_w": out[4],
    }
    status = sol.status.astype(np.int32)
    resid = sol.moment_residual_nm
    if not np.logical_and.reduce(sg.ok):
        bad = ~sg.ok
        for arr in values.values():
            arr[bad] = np.nan
        flags[bad] = 0
        flags[~sg.inputs_ok] |= FLAG_INVALID_INPUT
        flags[sg.inputs_ok & ~sg.inside] |= FLAG_ANGLE_OUT_OF_RANGE
        status[bad] = so.SKIPPED
        resid = np.where(sg.ok, resid, np.nan)
    m = geo.shape[1] // 4
    n_rows = geo.shape[0]
    names = sg.constants.params.names
    work = np.zeros((n_rows, m))  # filled by integrate_work
    change = np.zeros((n_rows, m))
    everything = MuscleStates(
        names=names,
        **values,
        work_j=work,
        fiber_length_change_m=change,
        solver_status=status,
        moment_residual_nm=resid,
        flags=flags,
    )
    if len(preps) == 1:
        return [everything], everything
    result = []
    for a0, b0 in itertools.pairwise([0, *itertools.accumulate(sg.counts.tolist())]):
        rows = slice(int(a0), int(b0))
        result.append(
            MuscleStates(
                names=names,
                **{k: v[rows] for k, v in values.items()},
                work_j=work[rows],
                fiber_length_change_m=change[rows],
                solver_status=status[rows],
                moment_residual_nm=resid[rows],
                flags=flags[rows],
            )
        )
    return result, everything


@numba.njit(cache=True)
def _problem_rows(
    inertia, alpha, band, gravity, passive_mt, r_axis, ptab, capacity, paper, total, b, upper, offset, over
) -> None:  # pragma: no cover - compiled
    """Eq. (5)'s problem per row: b (:func:`musclemon.model.static_opt.required_moment_row`), the upper
    bounds and the cost offsets, and where the passive force alone exceeds the paper's bound.

    ``paper``: 0 ≤ F_mt ≤ F0 on the total force, so the active part gets ``F0 − p`` (flagged where that is
    negative); else the physiological bound ``f_A f(v) F0 cos φ``. ``total``: the cost is on F_mt (offset
    p), else on the active part alone. ``inertia`` and ``ptab`` (:attr:`MuscleParameters.fibre_table`)
    have one row for all or one per row.
    """
    n, m = r_axis.shape
    per_row = ptab.shape[1] > 1
    per_row_i = inertia.shape[0] > 1
    cos_p, f0 = ptab[1], ptab[4]
    for i in range(n):
        r = i if per_row else 0
        b[i] = so.required_moment_row(
            inertia[i if per_row_i else 0], alpha[i], band[i], gravity[i], passive_mt[i], r_axis[i]
        )
        for j in range(m):
            if paper:
                room = f0[r, j] - passive_mt[i, j]
                over[i, j] = room < 0.0
                upper[i, j] = room if room > 0.0 else 0.0
            else:
                over[i, j] = False
                u = capacity[i, j] * cos_p[r, j]
                upper[i, j] = u if u > 0.0 else 0.0
            offset[i, j] = passive_mt[i, j] if total else 0.0


@numba.njit(cache=True)
def _state_rows(
    x, status, ptab, capacity, passive_mt, passive_fibre, velocity, length_invalid, passive_over, out, flags
) -> None:  # pragma: no cover - compiled
    """From eq. (5)'s active contributions x = F_A cos φ: per element F_A, a (:func:`activation_at`),
    F_mt = x + p, P_A = F_A v_m, P_P = F_P v_m into ``out[0..4]``; per row the ``EstimateFlag`` bits of
    the solver status, clipped activation, invalid fibre length and passive force above the bound."""
    n, m = x.shape
    per_row = ptab.shape[1] > 1
    cos_p = ptab[1]
    for i in range(n):
        r = i if per_row else 0
        st = status[i]
        fl = 0
        if st == so.LEAST_VIOLATION:
            fl |= FLAG_LOAD_EXCEEDS_CAPACITY
        elif st == so.FAILED:
            fl |= FLAG_SOLVER_FAILED
        for j in range(m):
            af = x[i, j] / cos_p[r, j]
            a, clipped = activation_at(af, capacity[i, j])
            v = velocity[i, j]
            out[0, i, j] = af
            out[1, i, j] = a
            out[2, i, j] = x[i, j] + passive_mt[i, j]
            out[3, i, j] = af * v
            out[4, i, j] = passive_fibre[i, j] * v
            if clipped:
                fl |= FLAG_ACTIVATION_CLIPPED
            if length_invalid[i, j]:
                fl |= FLAG_FIBER_LENGTH_INVALID
            if passive_over[i, j]:
                fl |= FLAG_PASSIVE_EXCEEDS_BOUND
        flags[i] = fl


# ---- running work and fibre length change ---------------------------------------------------------------


@dataclass
class WorkState:
    """What one bed's work integral carries from a batch to the next.

    Attributes
    ----------
    work_j : (m,) running fibre work since the set start, J.
    last_power_w : (m,) P_A + P_P of the last sample, W, or None (no finite last sample: no increment to it).
    last_t_s : time of that sample, s, or None.
    ref_length_m : (m,) fibre length at the set start, m (NaN before the first set).
    """

    work_j: np.ndarray
    last_power_w: np.ndarray | None
    last_t_s: float | None
    ref_length_m: np.ndarray

    @classmethod
    def start(cls, n_muscles: int) -> WorkState:
        return cls(np.zeros(n_muscles), None, None, np.full(n_muscles, np.nan))


@dataclass(frozen=True)
class WorkBatch:
    """One bed's batch for :func:`integrate_work`.

    Attributes
    ----------
    t_s : (n,) sample times, s.
    power_w : (n, m) P_A + P_P, W.
    fiber_length_m : (n, m) l_m, m.
    reset : (n,) bool, a set starts at this sample (work 0, length reference taken).
    no_increment : (n,) bool, do not integrate from the previous sample (gap, restart, bad time).
    """

    t_s: np.ndarray
    power_w: np.ndarray
    fiber_length_m: np.ndarray
    reset: np.ndarray
    no_increment: np.ndarray


def integrate_work(
    carried: Sequence[WorkState], batches: Sequence[WorkBatch]
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[WorkState]]:
    """Running fibre work (trapezoid of P_A + P_P) and fibre length change of several beds' batches.

    ``W[k] = W[k−1] + ½ (P[k−1] + P[k]) (t[k] − t[k−1])``, with no increment across a gap, a restart, a
    non-increasing time or a non-finite power (the sum holds its value); at a set start W = 0 and the
    length reference is the fibre length there. The running sums are ``np.cumsum`` along each set's
    samples, starting from the carried value, so a bed's numbers are the same bits however its stream is
    cut into batches and whichever beds share the call.

    Parameters
    ----------
    carried : one :class:`WorkState` per batch (distinct beds).
    batches : the beds' batches.

    Returns
    -------
    (results, states)
        Per batch (work_j, fiber_length_change_m), each (n, m); and each bed's new :class:`WorkState`.
    """
    if len(carried) != len(batches):
        raise ModelError(f"{len(carried)} work states for {len(batches)} batches")
    results: list[tuple[np.ndarray, np.ndarray]] = [None] * len(batches)  # type: ignore[list-item]
    new_states = list(carried)
    live = []
    for k, bt in enumerate(batches):
        if bt.t_s.shape[0]:
            live.append(k)
        else:
            m = carried[k].work_j.shape[0]
            results[k] = (np.zeros((0, m)), np.zeros((0, m)))
    if not live:
        return results, new_states
    bs = [batches[k] for k in live]
    counts = [b.t_s.shape[0] for b in bs]
    first = np.array([0, *itertools.accumulate(counts)], np.intp)
    if len(bs) == 1:
        b1 = bs[0]
        t, power, lm = np.asarray(b1.t_s, float), b1.power_w, b1.fiber_length_m
        reset, no_inc = np.asarray(b1.reset, bool), np.asarray(b1.no_increment, bool)
    else:
        t = np.concatenate([np.asarray(b.t_s, float) for b in bs])
        power = np.concatenate([b.power_w for b in bs])
        lm = np.concatenate([b.fiber_length_m for b in bs])
        reset = np.concatenate([np.asarray(b.reset, bool) for b in bs])
        no_inc = np.concatenate([np.asarray(b.no_increment, bool) for b in bs])
    work, change, states = integrate_work_rows([carried[k] for k in live], first, t, power, lm, reset, no_inc)
    for j, k in enumerate(live):
        a0, b0 = int(first[j]), int(first[j + 1])
        new_states[k] = states[j]
        results[k] = (work[a0:b0], change[a0:b0])
    return results, new_states


def integrate_work_rows(
    carried: Sequence[WorkState],
    first: np.ndarray,
    t_s: np.ndarray,
    power_w: np.ndarray,
    fiber_length_m: np.ndarray,
    reset: np.ndarray,
    no_increment: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, list[WorkState]]:
    """:func:`integrate_work` over the rows of several beds given as one array per input: bed ``k``'s are
    rows ``first[k]:first[k + 1]``, its carried value ``carried[k]``.

    Returns
    -------
    (work_j, fiber_length_change_m, states)
        (N, m) arrays over the rows, and each bed's new :class:`WorkState`.
    """
    m = carried[0].work_j.shape[0]
    nb = len(carried)
    work0 = np.empty((nb, m))
    have_last = np.empty(nb, np.bool_)
    last_p = np.zeros((nb, m))
    last_t = np.zeros(nb)
    ref = np.empty((nb, m))
    for k, s in enumerate(carried):  # the carried values, one row per bed
        work0[k] = s.work_j
        ref[k] = s.ref_length_m
        have_last[k] = s.last_power_w is not None
        if s.last_power_w is not None:
            last_p[k] = s.last_power_w
            last_t[k] = s.last_t_s
    t = np.asarray(t_s, float)
    power = np.asarray(power_w, float)
    n = t.shape[0]
    work = np.empty((n, m))
    change = np.empty((n, m))
    _work_rows(
        t,
        power,
        np.asarray(fiber_length_m, float),
        np.asarray(reset, bool),
        np.asarray(no_increment, bool),
        np.asarray(first, np.intp),
        work0,
        have_last,
        last_p,
        last_t,
        ref,
        work,
        change,
    )
    states = []
    for k in range(nb):
        b0 = int(first[k + 1])
        if b0 == int(first[k]):  # no rows: nothing changes
            states.append(carried[k])
            continue
        p_last = power[b0 - 1]
        finite = bool(np.logical_and.reduce(np.isfinite(p_last)))
        states.append(
            WorkState(
                work[b0 - 1].copy(),
                np.array(p_last, dtype=float) if finite else None,
                float(t[b0 - 1]) if finite else None,
                ref[k].copy(),
            )
        )
    return work, change, states


@numba.njit(cache=True)
def _work_rows(
    t, power, lm, reset, no_inc, first, work0, have_last, last_p, last_t, ref, work, change
) -> None:  # pragma: no cover - compiled
    """The rows of :func:`integrate_work`, bed k's rows being ``first[k]:first[k+1]``; ``ref`` is updated.

    Each row's increment ½ (P[k−1] + P[k]) (t[k] − t[k−1]) is 0 for the whole row at a reset, a
    no-increment row, a non-increasing time or when any muscle's increment is not finite; the sum is
    sequential in row order (the same bits however the stream is cut).
    """
    m = power.shape[1]
    inc = np.empty(m)
    for k in range(first.shape[0] - 1):
        w = work0[k].copy()
        for row in range(first[k], first[k + 1]):
            if row == first[k]:
                if have_last[k]:
                    t_prev = last_t[k]
                    p_prev = last_p[k]
                else:
                    t_prev = t[row]
                    p_prev = power[row]
            else:
                t_prev = t[row - 1]
                p_prev = power[row - 1]
            dt = t[row] - t_prev
            bad = no_inc[row] or reset[row] or not (dt > 0.0)
            if not bad:
                for j in range(m):
                    v = (p_prev[j] + power[row, j]) * 0.5 * dt
                    inc[j] = v
                    if not np.isfinite(v):
                        bad = True
            if reset[row]:
                for j in range(m):
                    w[j] = 0.0
                    ref[k, j] = lm[row, j]
            elif not bad:
                for j in range(m):
                    w[j] += inc[j]
            for j in range(m):
                work[row, j] = w[j]
                change[row, j] = lm[row, j] - ref[k, j]
