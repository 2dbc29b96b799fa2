"""The numeric batches as arrays: the one definition of how KinematicsBatch and MuscleBatch hold them.

Every batch is built and read through the protobuf API (no wire bytes by hand). A MuscleBatch holds
one packed field per quantity, muscle-major: element ``m * n + i`` is muscle ``muscle_names[m]`` at
sample ``i`` (docs/adr/0089-messages-v2-one-field-per-quantity.md). The estimator builds a chain call's
batches with :func:`muscle_batches_of_block` (others one batch with :func:`muscle_batch`), and every
reader (viewer, report, compare, tests) gets (n, muscles) arrays back from :func:`muscle_arrays`, so the
layout is written down once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from musclemon.errors import MusclemonError
from musclemon.messages import codec
from musclemon.messages import musclemon_pb2 as pb

KINEMATICS_QUANTITIES: tuple[str, ...] = tuple(
    f.name for f in pb.KinematicsBatch.DESCRIPTOR.fields if f.type == f.TYPE_DOUBLE
)
"""The (n,) double fields of a KinematicsBatch (θ, ω, α, band length and rate, rope force and power), in
field order: read from the .proto, its one definition."""

MUSCLE_QUANTITIES: tuple[str, ...] = codec.MUSCLE_ARRAYS
"""The per-muscle fields of a MuscleBatch (muscles × n values each), in field order; the same names as
the model's (n, muscles) arrays (``musclemon.model.states.SERIES_FIELDS``, a test keeps them equal)."""


class BatchShapeError(MusclemonError):
    """Arrays handed to a batch builder do not have the batch's shape (names the field and the shapes)."""


def _samples(n: int, name: str, values: object, dtype: type | None = None) -> list:
    a = np.asarray(values, dtype)
    if a.shape != (n,):
        raise BatchShapeError(f"{name} has shape {a.shape}, the batch has {n} samples")
    return a.tolist()


@dataclass(frozen=True)
class Samples:
    """The raw samples a batch's estimates derive from: its device session and (n,) sequence numbers,
    device times and host times (ns)."""

    device_session: int
    seq: np.ndarray
    t_device_ns: np.ndarray
    t_host_ns: np.ndarray

    n: int = field(init=False, repr=False, compare=False)
    _fields: dict[str, object] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # converted once, here: a raw batch's KinematicsBatch and MuscleBatch carry the same samples
        seq = np.asarray(self.seq, np.uint64)
        if seq.ndim != 1:
            raise BatchShapeError(f"seq has shape {seq.shape}, expected (n,)")
        n = seq.shape[0]
        object.__setattr__(self, "n", n)  # frozen: the dataclass's own way to set a derived field
        fields = {
            "device_session": int(self.device_session),
            "seq": seq.tolist(),
            "t_device_ns": _samples(n, "t_device_ns", self.t_device_ns, np.int64),
            "t_host_ns": _samples(n, "t_host_ns", self.t_host_ns, np.int64),
        }
        object.__setattr__(self, "_fields", fields)

    def fields(self) -> dict[str, object]:
        """The batch fields 2-5 (the same in KinematicsBatch and MuscleBatch), shapes checked."""
        return self._fields


def kinematics_batch(
    *, header: pb.Header, samples: Samples, quantities: Mapping[str, np.ndarray] | object, flags: np.ndarray
) -> pb.KinematicsBatch:
    """A KinematicsBatch of n samples.

    Parameters
    ----------
    header : pb.Header
        From ``codec.make_header(pb.KinematicsBatch, ...)``.
    samples : Samples
        The raw samples the estimates derive from.
    quantities : mapping or object
        The (n,) arrays of :data:`KINEMATICS_QUANTITIES` by name (SI units, as the names say), as
        keys or attributes (an ``EjaemResult`` or its rows).
    flags : (n,) uint32 ndarray
        ``EstimateFlag`` bits.
    """
    get = quantities.__getitem__ if isinstance(quantities, Mapping) else lambda k: getattr(quantities, k)
    values = [np.asarray(get(q), float) for q in KINEMATICS_QUANTITIES]
    for q, a in zip(KINEMATICS_QUANTITIES, values, strict=True):
        if a.shape != (samples.n,):
            raise BatchShapeError(f"{q} has shape {a.shape}, the batch has {samples.n} samples")
    return kinematics_batches_of_block(headers=[header], samples=[samples], values=np.stack(values), flags=flags)[0]


def kinematics_batches_of_block(
    *,
    headers: Sequence[pb.Header | Mapping[str, object]],
    samples: Sequence[Samples],
    values: np.ndarray,
    flags: np.ndarray,
) -> list[pb.KinematicsBatch]:
    """One KinematicsBatch per raw batch of a chain call, from the call's (quantities, N) block.

    Parameters
    ----------
    headers : sequence of pb.Header or mapping
        One per batch, from ``codec.make_header(pb.KinematicsBatch, ...)`` or its fields
        (``codec.header_fields``).
    samples : sequence of Samples
        The raw samples of each batch; their rows follow one another in the block (N = the sum of their n).
    values : (quantities, N) ndarray
        Rows in :data:`KINEMATICS_QUANTITIES` order.
    flags : (N,) uint32 ndarray
        ``EstimateFlag`` bits.

    Notes
    -----
    The shapes are checked and the arrays converted once for the call (the per-element conversion is
    the API's cost, so no Python per field); each batch takes list slices of them.
    """
    counts = [s.n for s in samples]
    n = sum(counts)
    nq = len(KINEMATICS_QUANTITIES)
    if values.shape != (nq, n):
        raise BatchShapeError(f"kinematics block has shape {values.shape}, expected ({nq}, {n})")
    rows = values.tolist()
    flag_list = _samples(n, "flags", flags, np.uint32)
    out: list[pb.KinematicsBatch] = []
    lo = 0
    for header, s, c in zip(headers, samples, counts, strict=True):
        hi = lo + c
        part = rows if c == n else [r[lo:hi] for r in rows]
        out.append(
            pb.KinematicsBatch(
                header=header,
                flags=flag_list[lo:hi],
                **s.fields(),
                **dict(zip(KINEMATICS_QUANTITIES, part, strict=True)),
            )
        )
        lo = hi
    return out


def muscle_batch(
    *,
    header: pb.Header,
    samples: Samples,
    muscle_names: Sequence[str],
    quantities: Mapping[str, np.ndarray | None],
    solver_status: np.ndarray,
    moment_residual_nm: np.ndarray,
    flags: np.ndarray,
) -> pb.MuscleBatch:
    """A MuscleBatch of n samples from (n, muscles) arrays, one column per muscle of ``muscle_names``.

    Parameters
    ----------
    header : pb.Header
        From ``codec.make_header(pb.MuscleBatch, ...)``.
    samples : Samples
        The raw samples the estimates derive from.
    muscle_names : sequence of str
        The muscles, in the order of the arrays' columns (TRClg … BICs).
    quantities : mapping of str to (n, muscles) ndarray or None
        Every field of :data:`MUSCLE_QUANTITIES` (SI units, as the names say); None (or a missing
        key) is NaN throughout.
    solver_status : (n,) int ndarray
        ``SolverStatus`` per sample.
    moment_residual_nm : (n,) ndarray
        Moment balance residual per sample (N·m).
    flags : (n,) uint32 ndarray
        ``EstimateFlag`` bits.
    """
    n = samples.n
    m = len(muscle_names)
    block = np.empty((len(MUSCLE_QUANTITIES), n, m))
    for k, q in enumerate(MUSCLE_QUANTITIES):
        v = quantities.get(q)
        if v is None:
            block[k] = np.nan
            continue
        a = np.asarray(v, float)
        if a.shape != (n, m):
            raise BatchShapeError(f"{q} has shape {a.shape}, expected ({n}, {m}) (samples, muscles)")
        block[k] = a
    return muscle_batches_of_block(
        headers=[header],
        samples=[samples],
        muscle_names=muscle_names,
        values=block,
        solver_status=solver_status,
        moment_residual_nm=moment_residual_nm,
        flags=flags,
    )[0]


def muscle_batches_of_block(
    *,
    headers: Sequence[pb.Header | Mapping[str, object]],
    samples: Sequence[Samples],
    muscle_names: Sequence[str],
    values: np.ndarray,
    solver_status: np.ndarray,
    moment_residual_nm: np.ndarray,
    flags: np.ndarray,
) -> list[pb.MuscleBatch]:
    """One MuscleBatch per raw batch of a chain call, from the call's (quantities, N, muscles) block.

    Parameters
    ----------
    headers : sequence of pb.Header or mapping
        One per batch, from ``codec.make_header(pb.MuscleBatch, ...)`` or its fields
        (``codec.header_fields``).
    samples : sequence of Samples
        The raw samples of each batch; their rows follow one another in the block (N = the sum of their n).
    muscle_names : sequence of str
        The muscles, in the order of the block's last axis (TRClg … BICs).
    values : (quantities, N, muscles) ndarray
        Quantities in :data:`MUSCLE_QUANTITIES` order.
    solver_status : (N,) int ndarray
        ``SolverStatus`` per sample.
    moment_residual_nm : (N,) ndarray
        Moment balance residual per sample (N·m).
    flags : (N,) uint32 ndarray
        ``EstimateFlag`` bits.

    Notes
    -----
    The one place of the layout: each quantity is stored transposed and flattened (muscle-major), so
    that a muscle's series is one contiguous slice, ``values[q, rows].T.ravel()``; per batch one
    transposing copy and one conversion for all the fields. The shapes are checked and the (N,) arrays
    converted once for the call.
    """
    counts = [s.n for s in samples]
    n = sum(counts)
    names = list(muscle_names)
    m = len(names)
    nq = len(MUSCLE_QUANTITIES)
    if values.shape != (nq, n, m):
        raise BatchShapeError(f"muscle block has shape {values.shape}, expected ({nq}, {n}, {m})")
    status = _samples(n, "solver_status", np.asarray(solver_status).astype(np.uint32, copy=False))
    residual = _samples(n, "moment_residual_nm", moment_residual_nm, np.float64)
    flag_list = _samples(n, "flags", flags, np.uint32)
    by_muscle = values.transpose(0, 2, 1)  # (quantities, muscles, N)
    out: list[pb.MuscleBatch] = []
    lo = 0
    for header, s, c in zip(headers, samples, counts, strict=True):
        hi = lo + c
        fields = (by_muscle if c == n else by_muscle[:, :, lo:hi]).reshape(nq, m * c).tolist()
        out.append(
            pb.MuscleBatch(
                header=header,
                muscle_names=names,
                solver_status=status[lo:hi],
                moment_residual_nm=residual[lo:hi],
                flags=flag_list[lo:hi],
                **s.fields(),
                **dict(zip(MUSCLE_QUANTITIES, fields, strict=True)),
            )
        )
        lo = hi
    return out


def muscle_arrays(msg: pb.MuscleBatch, quantities: Sequence[str] = MUSCLE_QUANTITIES) -> dict[str, np.ndarray]:
    """The (n, muscles) array of each of ``quantities`` of a MuscleBatch (columns in ``muscle_names``
    order). A decoded message (``codec.decode``) has the lengths right; this one checks them too."""
    n = len(msg.seq)
    m = len(msg.muscle_names)
    out: dict[str, np.ndarray] = {}
    for q in quantities:
        field = getattr(msg, q)
        if len(field) != n * m:
            raise BatchShapeError(f"{q} has {len(field)} values, {m} muscles × {n} samples need {n * m}")
        out[q] = np.fromiter(field, dtype=float, count=n * m).reshape(m, n).T
    return out


def muscle_series(msg: pb.MuscleBatch, name: str, quantity: str) -> np.ndarray:
    """One muscle's (n,) series of one quantity (``name`` of ``muscle_names``; KeyError if absent)."""
    names = list(msg.muscle_names)
    try:
        j = names.index(name)
    except ValueError:
        raise KeyError(f"muscle {name!r} is not in this batch ({', '.join(names)})") from None
    n = len(msg.seq)
    return np.asarray(getattr(msg, quantity)[j * n : (j + 1) * n], dtype=float)
