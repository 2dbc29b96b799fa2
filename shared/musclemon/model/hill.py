"""Hill-type muscle-tendon model with a rigid tendon and constant pennation (paper §2.4, eq. 6-9).

Per muscle i and sample (arrays of shape (n, m), SI)::

    l_m = (l_mt − l_ts) / cos φ                      eq. (8), rigid tendon: l_t = l_ts (tendon slack)
    v_m = −(dl_mt/dt) / cos φ                        eq. (9), v_m > 0 shortening
    F_P = f_P(l_m / l0) F0                           passive fibre force, eq. (6)
    F_A = f_A(l_m / l0) f(v_m / v0) a F0             active fibre force, eq. (6)
    F_mt = (F_A + F_P) cos φ

Activation follows from the active force static optimization assigns:
``a = F_A / (f_A f(v) F0)``, clipped to [0, 1] (and flagged when clipping changed it).

Guard values (documented as OpenSim's ``Millard2012EquilibriumMuscle.h`` documents its own):
``MIN_FIBER_LENGTH_NORM`` = 0.01: a fibre shorter than 1 % of l0 (the path is shorter than the tendon
slack length, an inconsistent model) is evaluated at 0.01 l0 and flagged; ``MIN_CAPACITY`` = 1e-9:
capacities f_A f(v) below it give activation 1 when any active force is asked for (flagged).

References
----------
Li et al. (2019), doi:10.1155/2019/8963289, eq. (6)-(9).
Zajac (1989), Crit Rev Biomed Eng 17:359 (rigid-tendon, constant-pennation Hill model).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from musclemon.errors import ModelError
from musclemon.model.curves import HillCurves, default_curves, piece_at

MIN_FIBER_LENGTH_NORM = 0.01
MIN_CAPACITY = 1e-9


@dataclass(frozen=True)
class MuscleParameters:
    """Architecture of m muscles as (m,) arrays, SI (paper Table 1), or as (n, m) rows of several beds.

    The functions of this module broadcast the arrays against (n, m) samples, so one bed's (m,) parameters
    and a round's per-row (n, m) parameters (``musclemon.model.states``' row constants) go through the same arithmetic.

    Attributes
    ----------
    names : muscle names, in the model's order.
    pcsa_m2, f0_n, l0_m, v0_m_s, tendon_slack_m, pennation_rad : (m,) or (n, m) ndarray
    """

    names: tuple[str, ...]
    pcsa_m2: np.ndarray
    f0_n: np.ndarray
    l0_m: np.ndarray
    v0_m_s: np.ndarray
    tendon_slack_m: np.ndarray
    pennation_rad: np.ndarray

    @cached_property
    def cos_pennation(self) -> np.ndarray:
        """cos φ, the constant-pennation factor of eq. (6) and (8)."""
        return np.cos(self.pennation_rad)

    @cached_property
    def fibre_table(self) -> np.ndarray:
        """(5, rows, m): tendon slack (m), cos φ, l0 (m), v0 (m/s) and F0 (N), rows 1 for one bed's (m,)
        parameters: what the compiled fibre loop of :func:`fiber_state` reads."""
        cols = (self.tendon_slack_m, self.cos_pennation, self.l0_m, self.v0_m_s, self.f0_n)
        table = np.stack([np.asarray(c, float).reshape(-1, np.shape(c)[-1]) for c in cols])
        table.flags.writeable = False
        return table

    @classmethod
    def from_architectures(cls, muscles: Sequence) -> MuscleParameters:
        """From ``MuscleArchitecture`` records; raises :class:`ModelError` naming the muscle and the value."""
        names = tuple(str(m.name) for m in muscles)
        cols = {
            k: np.array([float(getattr(m, k)) for m in muscles])
            for k in ("pcsa_m2", "f0_n", "l0_m", "v0_m_s", "tendon_slack_m", "pennation_rad")
        }
        for k in ("pcsa_m2", "f0_n", "l0_m", "v0_m_s"):
            bad = np.flatnonzero(~(np.isfinite(cols[k]) & (cols[k] > 0)))
            if bad.size:
                i = int(bad[0])
                raise ModelError(f"muscle {names[i]}: {k} must be positive and finite, got {float(cols[k][i])!r}")
        bad = np.flatnonzero(~(np.isfinite(cols["tendon_slack_m"]) & (cols["tendon_slack_m"] >= 0)))
        if bad.size:
            i = int(bad[0])
            raise ModelError(
                f"muscle {names[i]}: tendon_slack_m must be >= 0, got {float(cols['tendon_slack_m'][i])!r}"
            )
        pen = cols["pennation_rad"]
        bad = np.flatnonzero(~(np.isfinite(pen) & (pen >= 0) & (pen < np.pi / 2)))
        if bad.size:
            i = int(bad[0])
            raise ModelError(f"muscle {names[i]}: pennation_rad must be in [0, π/2), got {float(pen[i])!r}")
        return cls(names, **cols)


@dataclass(frozen=True)
class FiberState:
    """Fibre kinematics and force capacities, (n, m) arrays.

    Attributes
    ----------
    fiber_length_m : l_m (eq. 8), m.
    fiber_velocity_m_s : v_m (eq. 9), m/s, + shortening.
    f_active_length, f_passive_length, f_velocity : the normalised curve values (dimensionless).
    passive_fiber_n : F_P = f_P F0, N (along the fibre).
    active_capacity_n : f_A f(v) F0, N: the active fibre force at full activation.
    fiber_length_invalid : bool, l_mt − l_ts ≤ MIN_FIBER_LENGTH_NORM l0 cos φ.
    """

    fiber_length_m: np.ndarray
    fiber_velocity_m_s: np.ndarray
    f_active_length: np.ndarray
    f_passive_length: np.ndarray
    f_velocity: np.ndarray
    passive_fiber_n: np.ndarray
    active_capacity_n: np.ndarray
    fiber_length_invalid: np.ndarray


def fiber_state(
    mt_length_m: np.ndarray,
    mt_velocity_m_s: np.ndarray,
    params: MuscleParameters,
    curves: HillCurves | None = None,
) -> FiberState:
    """Fibre length, velocity and force capacities from the muscle-tendon kinematics (eq. 6, 8, 9).

    Parameters
    ----------
    mt_length_m : (n, m) ndarray, muscle-tendon length l_mt, m.
    mt_velocity_m_s : (n, m) ndarray, dl_mt/dt, m/s (+ lengthening).
    params : the muscles' architecture ((m,) or (n, m) arrays).
    curves : the Hill curves (default :func:`musclemon.model.curves.default_curves`).

    Notes
    -----
    One compiled loop over the elements (:func:`_fibre_rows`), the one home of eq. (8)
    ``l_m = (l_mt − l_ts) / cos φ`` (rigid tendon) and eq. (9) ``v_m = −(dl_mt/dt) / cos φ``
    (+ shortening), then the curves at the guarded normalised length and velocity
    (:func:`musclemon.model.curves.piece_at`).
    """
    curves = curves or default_curves()
    lmt = np.asarray(mt_length_m, float)
    vmt = np.asarray(mt_velocity_m_s, float)
    if lmt.ndim != 2 or vmt.shape != lmt.shape:  # (m,) samples or broadcasting shapes: (n, m) copies
        lmt, vmt = (np.ascontiguousarray(a) for a in np.broadcast_arrays(np.atleast_2d(lmt), np.atleast_2d(vmt)))
    n, m = lmt.shape
    out = np.empty((7, n, m))
    invalid = np.empty((n, m), np.bool_)
    _fibre_rows(lmt, vmt, params.fibre_table, *curves.tables, MIN_FIBER_LENGTH_NORM, out, invalid)
    return FiberState(
        fiber_length_m=out[0],
        fiber_velocity_m_s=out[1],
        f_active_length=out[2],
        f_passive_length=out[3],
        f_velocity=out[4],
        passive_fiber_n=out[5],
        active_capacity_n=out[6],
        fiber_length_invalid=invalid,
    )


@numba.njit(cache=True)
def _fibre_rows(
    lmt, vmt, ptab, ac, ai, alo, ahi, pc, pi, plo, phi, vc, vi, vlo, vhi, min_norm, out, invalid
) -> None:  # pragma: no cover - compiled
    """Per element (i, j): l_m (eq. 8), v_m (eq. 9), f_A, f_P at max(l_m / l0, ``min_norm``), f at
    −v_m / v0, F_P = f_P F0 and the capacity f_A f F0, into ``out[0..6]``; ``invalid`` where
    l_m / l0 ≤ ``min_norm``. ``ptab`` is :attr:`MuscleParameters.fibre_table`; one row applies to all."""
    n, m = lmt.shape
    l_ts, cos_p, l0, v0, f0 = ptab[0], ptab[1], ptab[2], ptab[3], ptab[4]
    per_row = l_ts.shape[0] > 1
    for i in range(n):
        r = i if per_row else 0
        for j in range(m):
            lm = (lmt[i, j] - l_ts[r, j]) / cos_p[r, j]
            vm = -vmt[i, j] / cos_p[r, j]
            l_norm = lm / l0[r, j]
            invalid[i, j] = l_norm <= min_norm
            l_eval = min_norm if l_norm < min_norm else l_norm  # NaN stays NaN, as np.maximum
            fa = piece_at(ac, ai, alo, ahi, l_eval)
            fp = piece_at(pc, pi, plo, phi, l_eval)
            fv = piece_at(vc, vi, vlo, vhi, -(vm / v0[r, j]))
            out[0, i, j] = lm
            out[1, i, j] = vm
            out[2, i, j] = fa
            out[3, i, j] = fp
            out[4, i, j] = fv
            out[5, i, j] = fp * f0[r, j]
            out[6, i, j] = fa * fv * f0[r, j]


def activation(active_fiber_n: np.ndarray, active_capacity_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a = F_A / (f_A f(v) F0), eq. (6) solved for a; returns (a clipped to [0, 1], clipped mask), (n, m).

    Parameters
    ----------
    active_fiber_n : (n, m) array_like
        Active fibre force F_A, N.
    active_capacity_n : (n, m) array_like
        f_A(l) f(v) F0, N.

    Each element is :func:`activation_at`, the one home of this rule (the muscle states' compiled pass
    calls it too).
    """
    f, cap = (np.ascontiguousarray(a, dtype=float) for a in np.broadcast_arrays(active_fiber_n, active_capacity_n))
    a = np.empty(f.shape)
    clipped = np.empty(f.shape, np.bool_)
    _activation_flat(f.reshape(-1), cap.reshape(-1), a.reshape(-1), clipped.reshape(-1))
    return a, clipped


@numba.njit(cache=True)
def activation_at(active_fiber_n: float, active_capacity_n: float) -> tuple[float, bool]:  # pragma: no cover
    """One element of :func:`activation`: (a in [0, 1], clipped).

    A capacity below ``MIN_CAPACITY`` gives 1 when any active force is asked for, else 0. "Clipped" means
    the unclipped value was outside [0, 1] by more than 1e-9 (the paper's bounds 0 ≤ F ≤ F0 allow more
    active force than the curves can give at that length and velocity). NaN stays NaN, not clipped.
    """
    if active_capacity_n > MIN_CAPACITY:
        raw = active_fiber_n / active_capacity_n
    else:
        raw = np.inf if active_fiber_n > 0.0 else 0.0
    clipped = raw > 1.0 + 1e-9 or raw < -1e-9
    if raw < 0.0:
        raw = 0.0
    elif raw > 1.0:
        raw = 1.0
    return raw, clipped


@numba.njit(cache=True)
def _activation_flat(f, cap, a, clipped) -> None:  # pragma: no cover - compiled
    for k in range(f.shape[0]):
        a[k], clipped[k] = activation_at(f[k], cap[k])
