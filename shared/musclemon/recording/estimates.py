"""Reading a recording with its estimates, whatever the policy it was recorded with.

:func:`read_with_estimates` is :func:`musclemon.recording.read_messages` plus the estimates a ``recompute``
file left out (docs/adr/0091-recording-policy.md): they are recomputed from the file's raw batches and
setups by the estimator's own bed path, run as ``python -m musclemon.estimator.reestimate`` (shared code
does not import a service), and merged by log time with what the file holds. ``report``, ``compare`` and
``replay`` read through it, so they get the same data from a ``full`` and a ``recompute`` file.

Each recomputation is announced (``notify``) with the model version it used; when the file was recorded
with another model version, the notice says so: the recomputed estimates may then differ from those the
ward saw live.
"""

from __future__ import annotations

import heapq
import importlib.util
import json
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from musclemon import keys
from musclemon.errors import KeyParseError, RecordingError
from musclemon.recording.policy import EstimatePolicy, omitted_streams, policy_of
from musclemon.recording.reader import RecordedMessage, TopicFilter, overview, read_messages, read_metadata
from musclemon.recording.writer import METADATA_NAME

REESTIMATOR = "musclemon.estimator.reestimate"
"""The module that recomputes estimates (the estimator's bed path, run in a process of its own)."""
WARMUP_S = 1800.0
"""How far back (s of log time) the files before a rotated file are read to bring the estimator's state
(derivative filters, the open set) to where the live one was when the file opened."""
MAX_WARMUP_FILES = 48


@dataclass
class Recomputation:
    """What one recomputation did: the files, the model version used and those the files name."""

    files: list[Path]
    model_version: str
    recorded_model_versions: dict[str, str] = field(default_factory=dict)  # file name -> its metadata's version
    messages: int = 0
    beds: list[str] = field(default_factory=list)
    warmup: list[Path] = field(default_factory=list)  # earlier files read for the state only
    decode_errors: int = 0  # recorded raw batches or setups that could not be decoded (skipped)
    chain_errors: int = 0  # estimation failures (the bed's chain restarted, as live)

    @property
    def mismatched(self) -> dict[str, str]:
        """Files recorded with another model version than the one used (file name -> recorded version)."""
        return {f: v for f, v in self.recorded_model_versions.items() if v != self.model_version}

    def notice(self) -> str:
        names = ", ".join(f.name for f in self.files)
        text = (
            f"estimates of {names} recomputed (recording policy {EstimatePolicy.RECOMPUTE.value}) with model version"
            f" {self.model_version}: {self.messages} messages for bed(s) {', '.join(self.beds) or 'none'}"
        )
        if self.decode_errors or self.chain_errors:
            text += f" ({self.decode_errors} undecodable messages skipped, {self.chain_errors} estimation failures)"
        if self.warmup:
            text += f" (the estimator's state brought up on {', '.join(f.name for f in self.warmup)} first)"
        for f, v in self.mismatched.items():
            text += (
                f"; WARNING: {f} was recorded with model version {v or 'unknown'}, not {self.model_version}:"
                " the recomputed estimates may differ from those shown live"
            )
        return text


def notify_stderr(text: str) -> None:
    """The default ``notify``: one line on standard error."""
    print(f"musclemon: {text}", file=sys.stderr, flush=True)


def _paths(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    return [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]


def files_to_recompute(paths: list[Path], topic_filter: TopicFilter | None = None) -> list[Path]:
    """The files whose policy left out estimates that ``topic_filter`` would keep."""
    out = []
    for p in paths:
        omitted = omitted_streams(policy_of(read_metadata(p), path=p))
        if not omitted:
            continue
        if topic_filter is None:
            out.append(p)
            continue
        wanted = False
        for topic in overview(p)[2]:
            try:
                parsed = keys.parse_key(topic)
            except KeyParseError:
                continue
            if parsed.kind == "stream" and parsed.stream == keys.Stream.RAW and parsed.bed is not None:
                wanted = wanted or any(topic_filter(keys.bed_stream_key(parsed.ward, parsed.bed, s)) for s in omitted)
        if wanted:
            out.append(p)
    return out


def warmup_files(files: list[Path]) -> tuple[list[Path], int | None]:
    """The files a logger wrote before the earliest of ``files`` (its ``previous_file`` chain, in the same
    folder, at most :data:`WARMUP_S` back), oldest first, and the earliest file's first log time (ns).

    A rotated file opens while the estimator is mid-stream; re-estimating it alone would start its
    derivatives and its open set afresh. Reading these first gives the state the live estimator had.
    """
    starts = {f: overview(f)[0] for f in files}
    known = [f for f in files if starts[f] is not None]
    if not known:
        return [], None
    first = min(known, key=lambda f: starts[f])
    t0 = starts[first]
    assert t0 is not None
    out: list[Path] = []
    names = {f.resolve() for f in files}
    cur = first
    while len(out) < MAX_WARMUP_FILES:
        starts.setdefault(cur, overview(cur)[0])
        meta = next((d for n, d in read_metadata(cur) if n == METADATA_NAME), {})
        prev_name = meta.get("previous_file", "")
        prev = cur.parent / prev_name if prev_name else None
        if prev is None or not prev.is_file() or prev.resolve() in names:
            break
        t_prev, t_prev_end, _ = overview(prev)
        if t_prev is None or t_prev_end is None or t_prev >= t0 or (starts.get(cur) or t0) - t_prev_end > 60e9:
            break  # not the file that ended where this one began
        out.insert(0, prev)
        names.add(prev.resolve())
        if (t0 - t_prev) / 1e9 >= WARMUP_S:
            break
        cur = prev
    return out, t0


def _command(files: list[Path], out: Path, extra: list[str]) -> tuple[list[str], list[Path]]:
    """The re-estimator's command line for ``files`` and the warm-up files it reads first."""
    if importlib.util.find_spec(REESTIMATOR) is None:
        raise RecordingError(
            f"{', '.join(str(f) for f in files)}: the recording policy left the estimates out and the estimator"
            f" ({REESTIMATOR}) is not installed here to recompute them"
        )
    warmup, t0 = warmup_files(files)
    cmd = [sys.executable, "-m", REESTIMATOR, *map(str, files), "--out", str(out), *extra]
    if warmup and t0 is not None:
        cmd += [*(a for w in warmup for a in ("--warmup", str(w))), "--from-ns", str(t0)]
        cmd += ["--warmup-from-ns", str(t0 - int(WARMUP_S * 1e9))]
    return cmd, warmup


def _recomputation(files: list[Path], warmup: list[Path], returncode: int, stdout: str, stderr: str) -> Recomputation:
    """What the re-estimator's run did, from its exit code and output (:class:`RecordingError` if it failed)."""
    if returncode != 0:
        why = (stderr.strip() or stdout.strip())[-2000:]
        raise RecordingError(f"recomputing the estimates of {', '.join(map(str, files))} failed: {why}")
    summary = json.loads(stdout.strip().splitlines()[-1])
    recorded = {}
    for f in files:
        meta = next((d for n, d in read_metadata(f) if n == METADATA_NAME), {})
        recorded[f.name] = meta.get("model_version", "")
    return Recomputation(
        files=list(files),
        model_version=str(summary["model_version"]),
        recorded_model_versions=recorded,
        messages=int(summary["messages"]),
        beds=list(summary["beds"]),
        warmup=warmup,
        decode_errors=int(summary.get("decode_errors", 0)),
        chain_errors=int(summary.get("chain_errors", 0)),
    )


def recompute(files: list[Path], out: Path) -> Recomputation:
    """Recompute the estimates of ``files`` into the new file ``out`` (:class:`RecordingError` if impossible);
    the files before them (:func:`warmup_files`) are read first for the estimator's state only."""
    cmd, warmup = _command(files, out, [])
    done = subprocess.run(cmd, capture_output=True, text=True)
    return _recomputation(files, warmup, done.returncode, done.stdout, done.stderr)


@dataclass
class BedEstimates:
    """One bed's recomputed estimates as columns (no messages): one row per estimated sample.

    ``arrays`` holds ``device_session``, ``seq``, ``t_device_ns``, ``t_host_ns``, the KinematicsBatch
    quantities (``theta_rad``, ...), ``kin_flags``, the asked muscle quantities as (n, muscles) arrays,
    ``solver_status``, ``moment_residual_nm`` and ``mus_flags``, and per raw batch ``batch_rows`` (its
    rows are ``batch_rows[j]:batch_rows[j + 1]``), ``batch_log_time_ns`` (the log time its messages would
    have had) and ``batch_mode``. The values are those the per-batch messages would carry.
    """

    ward: str
    bed: str
    muscle_names: tuple[str, ...]
    arrays: dict[str, np.ndarray]

    def batch_of_rows(self) -> np.ndarray:
        """(n,) the index of each row's raw batch."""
        rows = self.arrays["batch_rows"]
        return np.repeat(np.arange(len(rows) - 1), np.diff(rows))


class ColumnsRun:
    """A recomputation into columns running in its own process (:func:`start_columns`): the caller reads
    what the files hold meanwhile, then takes the estimates with :meth:`result`."""

    def __init__(self, files: list[Path], muscle_quantities: Iterable[str]) -> None:
        self.files = files
        self._dir = tempfile.TemporaryDirectory(prefix="musclemon-estimates-")
        self._out = Path(self._dir.name) / "recomputed.npz"
        extra = ["--columns", "--muscle-quantities", ",".join(muscle_quantities)]
        cmd, self._warmup = _command(files, self._out, extra)
        self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result(self) -> tuple[Recomputation, list[BedEstimates]]:
        """Wait for the recomputation: what it did and each bed's estimates (:class:`RecordingError` if it failed)."""
        try:
            stdout, stderr = self._proc.communicate()
            rc = _recomputation(self.files, self._warmup, self._proc.returncode, stdout, stderr)
            beds: dict[str, dict[str, np.ndarray]] = {}
            with np.load(self._out) as npz:
                for name in npz.files:
                    bed_key, quantity = name.rsplit(":", 1)
                    beds.setdefault(bed_key, {})[quantity] = npz[name]
        finally:
            self._dir.cleanup()
        out = []
        for bed_key, arrays in beds.items():
            ward, bed = bed_key.rsplit("/", 1)
            names = tuple(str(n) for n in arrays.pop("muscle_names"))
            out.append(BedEstimates(ward, bed, names, arrays))
        return rc, out

    def cancel(self) -> None:
        """Stop the recomputation (the caller failed before it took the result)."""
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self._dir.cleanup()


def start_columns(
    paths: str | Path | Iterable[str | Path],
    muscle_quantities: Iterable[str],
    *,
    topic_filter: TopicFilter | None = None,
) -> ColumnsRun | None:
    """Start recomputing, as columns, the estimates the policy of ``paths`` left out (None: none to recompute).

    The same re-estimation as :func:`read_with_estimates` (the estimator's bed path, in a process of its
    own) but no message is built: for readers that want arrays (the report,
    docs/adr/0097-recomputed-estimates-as-columns.md). The files' own messages are read with
    :func:`musclemon.recording.read_messages` while it runs.
    """
    todo = files_to_recompute(_paths(paths), topic_filter)
    return ColumnsRun(todo, list(muscle_quantities)) if todo else None


def read_merged(
    paths: list[Path],
    estimate_files: list[Path],
    *,
    topic_filter: TopicFilter | None = None,
    recover: bool | None = None,
) -> Iterator[RecordedMessage]:
    """The messages of ``paths`` and of recomputed ``estimate_files`` (written by :func:`recompute`), merged by
    log time; for callers that recompute once and read several times (``replay --loop``)."""
    stored = read_messages(paths, topic_filter=topic_filter, recover=recover)
    if not estimate_files:
        return stored
    extra = read_messages(estimate_files, topic_filter=topic_filter)
    return heapq.merge(stored, extra, key=lambda m: m.log_time_ns)


def read_with_estimates(
    paths: str | Path | Iterable[str | Path],
    *,
    topic_filter: TopicFilter | None = None,
    recover: bool | None = None,
    notify: Callable[[str], None] | None = notify_stderr,
    recomputed: list[Recomputation] | None = None,
) -> Iterator[RecordedMessage]:
    """Messages of ``paths`` merged by log time, as :func:`read_messages`, with the estimates a file's
    policy left out recomputed and merged in.

    Parameters
    ----------
    paths
        One file or several (rotated files of one session are re-estimated together).
    topic_filter
        Keep only topics for which it returns True; files are re-estimated only if an omitted stream passes.
    recover
        As for :func:`musclemon.recording.read_messages` (unfinished files are read by recovery by default).
    notify
        Called with one line per recomputation (model version used; a mismatch with the file's); None: silent.
    recomputed
        If given, each :class:`Recomputation` is appended to it (for callers that show it their own way).
    """
    ps = _paths(paths)
    todo = files_to_recompute(ps, topic_filter)
    if not todo:
        yield from read_messages(ps, topic_filter=topic_filter, recover=recover)
        return
    with tempfile.TemporaryDirectory(prefix="musclemon-estimates-") as d:
        out = Path(d) / "recomputed.mcap"
        rc = recompute(todo, out)
        if recomputed is not None:
            recomputed.append(rc)
        if notify is not None:
            notify(rc.notice())
        yield from read_merged(ps, [out], topic_filter=topic_filter, recover=recover)
