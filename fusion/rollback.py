"""Late-frame roll-back: snapshots and an input log so that an out-of-sequence frame is applied
in its place (pure; the caller owns the filters).

A camera frame older than the filter time (its bytes arrived after IMU samples taken later, e.g.
camera readout latency) is not thrown away: the caller restores the last snapshot at or before the
frame and re-applies, in device-time order, every input applied since that snapshot with the late
frame in its place, so that no correction made in between is lost. Snapshots are taken every
``snapshot_every`` IMU samples and kept for ``history_s`` of device time; the log holds every input
applied after the oldest snapshot. Estimates already emitted are not revised.

Ordering of the re-applied inputs: by device time, an IMU sample before a camera frame of the same
instant (the wire order). A "frame" is any input with ``t_s`` that is not an IMU sample (a
camera observation, or the indirect filter's exposure of several).

The caller logs every re-applied input again (:meth:`Rollback.record`, in the order re-applied), so
the log stays in application order and snapshots are taken along the re-application. A snapshot
only after it (at the latest IMU sample) is not enough with a camera latency: it falls after the
next frame's exposure whenever the latency exceeds a frame interval by less than an IMU period (20.05
ms at 50 Hz / 250 Hz), every late frame then removed the only snapshot after the previous one and
the re-application grew to the whole history (a 30-s replay did not end). With the snapshots along
the way a re-application spans the latency plus at most ``snapshot_every`` IMU samples.

A replay's compiled run (:meth:`fusion.tracker.Tracker.run_arrays`) logs its inputs -- IMU samples
and the camera frames it took -- by their rows in the replay's input arrays (:meth:`record_run`, one
call per run); :attr:`Rollback.source` turns such a row into its input (:class:`ImuSample` or
camera observation) when a roll-back re-applies it (the object the per-input path logs: equal values).
"""
from __future__ import annotations

from collections import deque
from typing import Any, Callable

from fusion.types import ImuSample


class _Run:
    """Inputs logged by their rows (:meth:`Rollback.record_run`): sequence numbers ``seq, seq + 1, ...``,
    rows ``row, row + 1, ...``, times ``t_s``."""

    __slots__ = ("seq", "row", "t_s")

    def __init__(self, seq: int, row: int, t_s: list[float]):
        self.seq, self.row, self.t_s = seq, row, t_s


class Rollback:
    """Snapshots ``(seq, t_s, snapshot)`` and the log ``(seq, t_s, input)`` of applied inputs."""

    def __init__(self, history_s: float = 0.3, snapshot_every: int = 5):
        if not history_s > 0.0 or snapshot_every < 1:
            raise ValueError(f"history_s must be > 0 and snapshot_every >= 1, got {history_s}, {snapshot_every}")
        self.history_s = float(history_s)
        self.snapshot_every = int(snapshot_every)
        self.clear()

    #: input row -> the input (:class:`ImuSample`, camera observation), for the rows :meth:`record_run` logged
    source: Callable[[int], Any] | None = None

    def clear(self) -> None:
        self._snaps: deque = deque()
        self._log: deque = deque()
        self._seq = 0
        self._n_imu = 0

    def start(self, t_s: float, snapshot: Any) -> None:
        """Forget everything; the state at ``t_s`` is ``snapshot`` (e.g. after an initialisation)."""
        self.clear()
        self._snaps.append((self._seq, t_s, snapshot))

    def record(self, inp, t_filter_s: float, take_snapshot: Callable[[], Any]) -> None:
        """Log an applied input; every ``snapshot_every`` IMU samples keep a snapshot (taken after
        the input, at filter time ``t_filter_s``) and forget what is older than the history."""
        self._seq += 1
        self._log.append((self._seq, inp.t_s, inp))
        if isinstance(inp, ImuSample):
            self._n_imu += 1
            if self._n_imu % self.snapshot_every == 0 or not self._snaps:
                self._snaps.append((self._seq, t_filter_s, take_snapshot()))
                horizon = t_filter_s - self.history_s
                while len(self._snaps) > 1 and self._snaps[1][1] < horizon:
                    self._snaps.popleft()
                oldest = self._snaps[0][0]
                while self._log and self._log[0][0] <= oldest:
                    self._log.popleft()

    def record_imu_run(self, t_s: list[float], row0: int, snaps: list[tuple[int, Any]]) -> None:
        """:meth:`record_run` of IMU samples only."""
        self.record_run(t_s, row0, snaps, len(t_s))

    def record_run(self, t_s: list[float], row0: int, snaps: list[tuple[int, Any]], n_imu: int) -> None:
        """:meth:`record` of consecutive inputs at once (``n_imu`` IMU samples, each of which moved the
        filter to its time, and camera frames at their times ``t_s[k]``), logged by their input rows
        ``row0, row0 + 1, ...`` (one log entry, split when a roll-back reaches into it); ``snaps`` the
        ``(k, snapshot)`` taken after input ``k``, an IMU sample (every ``snapshot_every``-th IMU record,
        counted as :meth:`record` counts; there must be a snapshot already). The same log and snapshots
        as one :meth:`record` per input: the pruning by the history, done once at the last snapshot, is
        the pruning at each (times increase), and an entry kept because its last inputs are recent holds
        older inputs no roll-back asks for."""
        seq0 = self._seq
        n = len(t_s)
        self._seq = seq0 + n
        self._n_imu += n_imu
        self._log.append((seq0 + n, t_s[-1], _Run(seq0 + 1, row0, t_s)))
        if snaps:
            for k, snap in snaps:
                self._snaps.append((seq0 + k + 1, t_s[k], snap))
            horizon = t_s[snaps[-1][0]] - self.history_s
            while len(self._snaps) > 1 and self._snaps[1][1] < horizon:
                self._snaps.popleft()
            oldest = self._snaps[0][0]
            while self._log and self._log[0][0] <= oldest:
                self._log.popleft()

    @property
    def n_snapshots(self) -> int:
        return len(self._snaps)

    @property
    def n_imu(self) -> int:
        """IMU samples recorded since the last :meth:`clear` (the snapshot count's phase)."""
        return self._n_imu

    def rewind(self, late, tol_s: float) -> tuple[Any, list] | None:
        """For a late frame: ``(snapshot, inputs)`` -- the snapshot to restore and every input to
        re-apply after it, in order, the late frame among them -- or ``None`` when the frame is
        older than every snapshot (too late). Those inputs leave the log and the later snapshots
        (which lack the late frame) are dropped: the caller records each input again as it
        re-applies it (:meth:`record`)."""
        snaps = self._snaps
        k = len(snaps) - 1
        while k >= 0 and snaps[k][1] > late.t_s + tol_s:
            k -= 1
        if k < 0:
            return None
        seq0, _, snap = snaps[k]
        while len(snaps) > k + 1:
            snaps.pop()
        redo = []
        while self._log and self._log[-1][0] > seq0:
            e = self._log.pop()
            if type(e[2]) is _Run:  # inputs logged by their rows (record_run): the part after seq0
                run = e[2]
                k0 = max(0, seq0 + 1 - run.seq)
                for k in range(len(run.t_s) - 1, k0 - 1, -1):
                    redo.append((run.seq + k, run.t_s[k], self.source(run.row + k)))
                if k0:  # the older samples stay logged
                    self._log.append((run.seq + k0 - 1, run.t_s[k0 - 1], _Run(run.seq, run.row, run.t_s[:k0])))
                    break
            else:
                redo.append(e)
        redo.reverse()  # application order: the sort below is stable for inputs of one instant
        redo.append((self._seq + 1, late.t_s, late))
        redo.sort(key=lambda e: (e[1], not isinstance(e[2], ImuSample)))
        return snap, [e[2] for e in redo]
