"""The live EJAEM of one bed: force samples in, elbow kinematics out, causally (paper §2.2).

Per sample: force → band length (eq. 1, :class:`~musclemon.ejaem.band.BandModel`) → θ (eq. 2,
:class:`~musclemon.ejaem.angle.AngleSolver`) → ω, α (eq. 4, causal local quadratic on device
timestamps, :mod:`musclemon.ejaem.derivative`) → band elongation rate and rope power.

Rules, each sample flagged with :class:`musclemon.messages.musclemon_pb2.EstimateFlag` bits:

- **Slack** (``-negative_tolerance_n ≤ F ≤ slack_force_n``): θ is not observable. θ = θ0, L = L0
  (the paper's clamp, §3.1) and ``SLACK``. ω and α keep coming from the differentiator, which sees the
  constant θ0, so they decay to 0.
- **Invalid force** (NaN, ±inf, or below ``-negative_tolerance_n``): every output NaN,
  ``INVALID_INPUT``; the sample is left out of the derivative window.
- **Out of range** (F above the band's calibrated range): θ from the tangent continuation of the fit,
  ``FORCE_OUT_OF_RANGE``; a length no angle reaches gives NaN with ``INVALID_INPUT`` as well.
- **Time**: a device time not after the last accepted one (repeated, out of order) is
  ``TIME_INVALID``: θ is reported, ω/α are NaN, the sample is left out of the window. After N such
  samples in a row the clock is taken to have stepped back unflagged: a discontinuity, ``GAP_BEFORE``.
- **Gaps** (``gap_before`` from acquisition, a jump in ``seq``, or a time step above
  ``gap_factor`` nominal periods): the derivative restarts, ``GAP_BEFORE`` on that sample; the first
  N − 1 samples of every (re)start are ``WARMUP`` (fits over fewer samples; ω NaN on the very first).
  A ``gap_before`` sample also restarts the time and seq references (a device reset or clock step
  starts both again), as :meth:`EjaemStream.reset` does.

Sign conventions (the paper's Table 2: elongation along the rope is positive): ``rope_force_n`` is
|F_rope| ≥ 0; the band force on the hand, in that convention, is −|F_rope|; ``band_rate_m_s`` is
dL/dt, + elongation; ``rope_power_w = −|F_rope| · dL/dt``, the power the band delivers to the hand,
negative while the patient stretches the band (concentric flexion), positive while it recoils.

One implementation: :class:`EjaemStream` owns one bed's constants and state and runs the kernel of
:mod:`musclemon.ejaem.kernel` on a round of one bed; :func:`musclemon.ejaem.stacked.process_round` runs
it on a round of many beds (the estimator's), with the same results bit for bit.

References
----------
Li et al. (2019), BioMed Research International, doi:10.1155/2019/8963289, eq. (1)-(4), Table 2.
"""

from __future__ import annotations

import numpy as np

from musclemon.bedsetup import BedSetup
from musclemon.ejaem.angle import AngleSolver
from musclemon.ejaem.band import BandModel
from musclemon.ejaem.kernel import (
    DEFAULT_GAP_FACTOR,
    DEFAULT_NEGATIVE_TOLERANCE_N,
    DEFAULT_SLACK_FORCE_N,
    DEFAULT_WINDOW_S,
    FORCE_OUT_OF_RANGE,
    GAP_BEFORE,
    INITIAL_STATE,
    INVALID_INPUT,
    SLACK,
    TIME_INVALID,
    WARMUP,
    WARMUP_LINEAR_FRACTION,
    Batch,
    EjaemConstants,
    EjaemResult,
    EjaemState,
    run_lengths,
    sample_map,
    step,
)
from musclemon.errors import ModelError

__all__ = [
    "DEFAULT_GAP_FACTOR",
    "DEFAULT_NEGATIVE_TOLERANCE_N",
    "DEFAULT_SLACK_FORCE_N",
    "DEFAULT_WINDOW_S",
    "FORCE_OUT_OF_RANGE",
    "GAP_BEFORE",
    "INVALID_INPUT",
    "SLACK",
    "TIME_INVALID",
    "WARMUP",
    "WARMUP_LINEAR_FRACTION",
    "EjaemResult",
    "EjaemStream",
    "checked_batch",
    "run_lengths",
]


def checked_batch(
    seq: np.ndarray, t_device_ns: np.ndarray, force_n: np.ndarray, gap_before: np.ndarray | None = None
) -> Batch:
    """A batch as the kernel takes it: uint64, int64, float and bool (or None) arrays, 1-D, of one length.

    Raises
    ------
    ModelError
        For arrays that are not numeric, not 1-D or of different lengths (the message gives the shapes).
    """
    try:
        seq = np.asarray(seq, dtype=np.uint64)
        t = np.asarray(t_device_ns, dtype=np.int64)
        f = np.asarray(force_n, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f"EJAEM batch: seq, t_device_ns and force_n must be numeric arrays: {exc}") from None
    if f.ndim != 1 or seq.shape != f.shape or t.shape != f.shape:
        raise ModelError(
            f"EJAEM batch arrays must be 1-D and of equal length: seq {seq.shape}, t_device_ns {t.shape},"
            f" force_n {f.shape}"
        )
    gb = None
    if gap_before is not None:
        gb = np.asarray(gap_before, dtype=bool)
        if gb.shape != f.shape:
            raise ModelError(f"gap_before has shape {gb.shape}, expected {f.shape}")
    return seq, t, f, gb


class EjaemStream:
    """Causal, stateful EJAEM of one bed (deterministic; batches of any size give the same output).

    Holds the bed's :class:`~musclemon.ejaem.kernel.EjaemConstants` and its current
    :class:`~musclemon.ejaem.kernel.EjaemState` (:attr:`state`); :meth:`process` runs
    :func:`~musclemon.ejaem.kernel.step` on a round of this one bed.

    Parameters
    ----------
    setup : BedSetup
        The bed (geometry, band fit or points). Its angle must be observable.
    nominal_rate_hz : float
        Device sample rate (Hz): sets the window length in samples and the gap threshold.
    slack_force_n, negative_tolerance_n : float
        Slack and invalid thresholds (N), see the module docstring.
    window_s : float
        Causal derivative window (s).
    gap_factor : float
        A time step above ``gap_factor / nominal_rate_hz`` restarts the derivatives.
    """

    def __init__(
        self,
        setup: BedSetup,
        *,
        nominal_rate_hz: float,
        slack_force_n: float = DEFAULT_SLACK_FORCE_N,
        negative_tolerance_n: float = DEFAULT_NEGATIVE_TOLERANCE_N,
        window_s: float = DEFAULT_WINDOW_S,
        gap_factor: float = DEFAULT_GAP_FACTOR,
    ) -> None:
        self.constants = EjaemConstants.from_setup(
            setup,
            nominal_rate_hz=nominal_rate_hz,
            slack_force_n=slack_force_n,
            negative_tolerance_n=negative_tolerance_n,
            window_s=window_s,
            gap_factor=gap_factor,
        )
        self.state: EjaemState = INITIAL_STATE

    @property
    def setup(self) -> BedSetup:
        return self.constants.setup

    @property
    def band(self) -> BandModel:
        return self.constants.band

    @property
    def solver(self) -> AngleSolver:
        return self.constants.solver

    @property
    def theta0_rad(self) -> float:
        """θ0 (rad): where the band becomes taut; reported while it is slack."""
        return self.constants.theta0_rad

    @property
    def nominal_rate_hz(self) -> float:
        return self.constants.nominal_rate_hz

    @property
    def slack_force_n(self) -> float:
        return self.constants.slack_force_n

    @property
    def negative_tolerance_n(self) -> float:
        return self.constants.negative_tolerance_n

    @property
    def n_window(self) -> int:
        """Samples N of the causal derivative window."""
        return self.constants.n_window

    def reset(self) -> None:
        """Forget all history (device restart): the next sample starts a new warm-up."""
        self.state = INITIAL_STATE

    def angle(self, force_n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """θ (rad), L (m) and flags for forces (N), without derivatives or state (eq. 1-2)."""
        return sample_map(self.constants.column, np.asarray(force_n, dtype=float))

    def process(
        self,
        seq: np.ndarray,
        t_device_ns: np.ndarray,
        force_n: np.ndarray,
        gap_before: np.ndarray | None = None,
    ) -> EjaemResult:
        """Estimate the kinematics of the next batch of samples.

        Parameters
        ----------
        seq : (n,) uint64 ndarray
            Device sequence numbers (consecutive unless samples were lost).
        t_device_ns : (n,) int64 ndarray
            Device times (ns).
        force_n : (n,) float ndarray
            Band force |F_rope| (N) from the load-cell calibration.
        gap_before : (n,) bool ndarray, optional
            A discontinuity before the sample: acquisition's RAW_FLAG_GAP_BEFORE, DEVICE_RESET or
            CLOCK_STEP. Derivatives, time and seq references restart there.

        Returns
        -------
        EjaemResult
            One element per sample; problems are flags, never exceptions.

        Raises
        ------
        ModelError
            Only for a malformed batch (arrays of different lengths or not 1-D).
        """
        batch = checked_batch(seq, t_device_ns, force_n, gap_before)
        (res,), (self.state,), _ = step((self.constants,), (self.state,), (batch,))
        return res
