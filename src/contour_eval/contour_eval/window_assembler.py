"""
Align setpoint and axis feedback blocks by sample index into evaluation windows.

Plain numpy, no ROS. The evaluator node feeds every ``PathSetpoint`` block and every
``AxisFeedback`` block of both axes into a :class:`WindowAssembler`, in whatever order they
arrive; the assembler places each sample by its index (``first_seq + k``, never by arrival
time) into three bounded ring buffers (setpoint, X feedback, Y feedback) and returns a
:class:`WindowResult` for every window it completes.

Windows
-------
- Periodic windows (``window_id`` 0): circle period ``p`` covers the indices
  ``circle_start_seq + p * samples_per_period`` up to the next period's start. The first period
  reported is the one holding the first sample received (period 0 when that is in the lead-in),
  so an assembler that joins a running circle reports one incomplete (invalid) period first;
  periods that left the buffer before they could be evaluated are not reported.
- Requested windows (``window_id`` 1, 2, ...): :meth:`WindowAssembler.request_window` records
  the newest sample index seen by then (over all three streams). The window starts at the first
  later index on which both axes report exactly the requested gains, searched from period 1
  on, plus ``settle_samples``, and is one period long: period 0 (after the lead-in from
  rest) is never a requested window, so a request during the lead-in or period 0 gives the
  same window whenever it came.

When a window is final
----------------------
A window ``[first_seq, last_seq]`` is evaluated as soon as one of these holds:

1. all of its samples are present in all three streams (the normal case: no waiting);
2. every stream has delivered a sample with index ``> last_seq + lateness_samples``: samples
   still absent then are declared lost;
3. a block arrives that would overwrite the window's oldest sample in a ring (some stream ran
   ``capacity`` samples ahead of it): the window is evaluated with what it holds before the
   block is stored.

Samples that arrive after their window was evaluated, or whose ring slot already holds a newer
index, are dropped; a duplicate of a sample already held is ignored (the first copy is kept).

A window is invalid, with every reason listed in ``reason``, when any sample of any stream is
missing, an axis reported ``tripped`` on any sample, the gains (values or ``gain_revision``) of
an axis changed inside it, or (requested windows) the gains in effect are not the requested
ones. An invalid window carries NaN metrics and a
``status`` naming its worst fault (:data:`WINDOW_STATUSES`).

Memory
------
Each ring holds ``capacity = 2 * samples_per_period + lateness_samples`` samples, allocated when
the first setpoint block tells the circle geometry; at most ``max_pending_requests`` requests
are outstanding; feedback blocks that arrive before any setpoint block are kept, at most
``max_early_blocks`` of them, and replayed once the geometry is known.

New runs
--------
A setpoint block with a different geometry, or a block of any stream that jumps back to
sample 0 (the trajectory restarted, with the same circle or not), starts a new run: every
pending window is reported invalid and the rings are cleared, so no window mixes the samples
of two runs. A jump back counts when the stream had already delivered a sample more than
``lateness_samples`` past the end of the block; a nearer one is a reordered block (so a run
that ended that early is not told apart from the next one). A feedback block can be the first
to show a restart: an axis may answer the new run's first block before the evaluator has that
block itself.

"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import field
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from contour_eval.metrics import ContourMetrics, evaluate_contour
from xy_tune_common.names import AXES
from xy_tune_common.param_spec import spec

GainTriple = tuple[float, float, float]
"""Feedback gains of one axis, ``(kpp [1/s], kvp [V*s/mm], kvi [V/mm])``."""

NO_GAINS: GainTriple = (math.nan, math.nan, math.nan)
STREAMS = ('setpoint',) + AXES
PERIODIC_WINDOW_ID = 0
UNBOUNDED_DEMAND = int(np.iinfo(np.int64).max)
"""The sample demand of a requested window while the stream's position is not known."""
GEOMETRY_CHANGED = 'the circle geometry changed (a new trajectory run)'
RESTARTED = 'the trajectory restarted from sample 0 (a new run)'
WINDOW_STATUSES = ('ok', 'tripped', 'samples_missing', 'gains_mismatch')
"""A window's status, by priority when it has several faults: a trip is the gains' fault (an
evaluation of them is infeasible); missing samples (lost, or not on the circle of this run) and
gains that did not hold are the data's, and a window with them can be measured again."""


class RequestRefused(Exception):
    """A window request that cannot be served; the message says why."""


@dataclasses.dataclass(frozen=True)
class CircleGeometry:
    """
    The commanded circle and its sampling, as every ``PathSetpoint`` block carries it.

    Attributes
    ----------
    center_x, center_y : float
        Circle centre [mm].
    radius : float
        Circle radius [mm].
    sample_period : float
        Time between samples [s].
    circle_start_seq : int
        Index of the first sample after the lead-in (start of period 0).
    samples_per_period : int
        Samples in one circle period.

    """

    center_x: float
    center_y: float
    radius: float
    sample_period: float
    circle_start_seq: int
    samples_per_period: int

    def __post_init__(self) -> None:
        """Refuse a geometry no window can be built on."""
        if not (self.radius > 0.0 and self.sample_period > 0.0):
            raise ValueError(f'radius ({self.radius} mm) and sample_period '
                             f'({self.sample_period} s) must be positive')
        if self.samples_per_period < 1 or self.circle_start_seq < 0:
            raise ValueError(f'samples_per_period ({self.samples_per_period}) must be >= 1 and '
                             f'circle_start_seq ({self.circle_start_seq}) >= 0')

    def period_start(self, period_index: int) -> int:
        """Return the index of the first sample of a circle period."""
        return self.circle_start_seq + period_index * self.samples_per_period

    def period_index(self, seq: int) -> int:
        """Return the circle period of a sample index, -1 in the lead-in."""
        if seq < self.circle_start_seq:
            return -1
        return (seq - self.circle_start_seq) // self.samples_per_period


@dataclasses.dataclass(frozen=True)
class AssemblerConfig:
    """Window assembler tuning; the fields are read-only ``/contour_evaluator`` parameters."""

    publish_periodic: bool = field(default=True, metadata=spec(
        'Report one result per circle period (window_id 0); requested windows are always '
        'reported', '', read_only=True))
    lateness_samples: int = field(default=500, metadata=spec(
        'How far (in sample indices) every stream must have advanced past the end of a window '
        'before its still-absent samples are declared lost', 'samples', 0, 1_000_000,
        read_only=True))
    max_pending_requests: int = field(default=64, metadata=spec(
        'Most requested windows outstanding at once; further requests are refused',
        '-', 1, 100_000, read_only=True))
    max_gain_search_samples: int = field(default=60_000, metadata=spec(
        'Samples after a request within which both axes must report the requested gains, '
        'else the requested window is reported invalid', 'samples', 1, 1_000_000_000,
        read_only=True))
    max_early_blocks: int = field(default=64, metadata=spec(
        'Feedback blocks kept while no setpoint block has told the circle geometry yet',
        '-', 0, 100_000, read_only=True))


@dataclasses.dataclass(frozen=True)
class WindowResult:
    """
    The evaluation of one completed window.

    Attributes
    ----------
    window_id : int
        0 for a periodic window, else the id :meth:`WindowAssembler.request_window` returned.
    period_index : int
        Circle period of the first sample (-1 in the lead-in).
    first_seq, last_seq : int
        First and last sample index of the window (inclusive).
    sample_count : int
        Samples present in all three streams (``samples_per_period`` when valid).
    valid : bool
        False: ``metrics`` are NaN and must not be used.
    status : str
        One of :data:`WINDOW_STATUSES`: ``'ok'`` exactly when valid, else the worst fault.
    reason : str
        Why the window is invalid (reasons joined by ``'; '``); empty when valid.
    gains_x, gains_y : GainTriple
        Gains of the first sample each axis delivered in the window (NaN when none).
    gains_constant : bool
        True when neither axis's gains changed inside the window.
    metrics : ContourMetrics
        Tracking and contour error of the window (0-d arrays), at the loop feedback.
    table_metrics : ContourMetrics
        The same at the table (the axes' table-position readings); NaN when an axis did not
        report its table position.
    last_sample_time : float
        Time of the last sample, ``last_seq * sample_period`` [s].

    """

    window_id: int
    period_index: int
    first_seq: int
    last_seq: int
    sample_count: int
    valid: bool
    status: str
    reason: str
    gains_x: GainTriple
    gains_y: GainTriple
    gains_constant: bool
    metrics: ContourMetrics
    table_metrics: ContourMetrics
    last_sample_time: float


class _SampleRing:
    """Per-sample columns of one stream, slot ``seq % capacity``, with the index each holds."""

    def __init__(self, capacity: int, columns: dict[str, Any]) -> None:
        self.capacity = capacity
        self.seq = np.full(capacity, -1, dtype=np.int64)
        self.columns = {name: np.zeros(capacity, dtype=dtype) for name, dtype in columns.items()}
        self.newest = -1

    def write(self, first_seq: int, count: int, values: dict[str, Any]) -> None:
        """Store a block; ``values`` are arrays of ``count`` or scalars for the whole block."""
        self.newest = max(self.newest, first_seq + count - 1)
        skip = max(0, count - self.capacity)  # only the last `capacity` samples can be held
        seqs = np.arange(first_seq + skip, first_seq + count, dtype=np.int64)
        slots = seqs % self.capacity
        fresh = self.seq[slots] < seqs  # older slot content is overwritten; same or newer kept
        self.seq[slots[fresh]] = seqs[fresh]
        for name, value in values.items():
            value = np.asarray(value)
            self.columns[name][slots[fresh]] = value[skip:][fresh] if value.ndim else value

    def present(self, seqs: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Return which of the indices the ring holds."""
        return self.seq[seqs % self.capacity] == seqs

    def take(self, name: str, seqs: NDArray[np.int64]) -> NDArray[Any]:
        """Return a column at the indices (meaningful only where :meth:`present`)."""
        return self.columns[name][seqs % self.capacity]


@dataclasses.dataclass
class _Window:
    """A window waiting for its samples; a requested one first waits for its gains."""

    window_id: int
    first_seq: int | None
    requested_gains: tuple[GainTriple, GainTriple] | None = None
    settle_samples: int = 0
    search_from: int = 0
    requested_after: int = -1


class WindowAssembler:
    """
    Build evaluation windows from setpoint and feedback blocks that arrive in any order.

    Parameters
    ----------
    config : AssemblerConfig
        Lateness rule and memory bounds.

    """

    def __init__(self, config: AssemblerConfig | None = None) -> None:
        self.config = config if config is not None else AssemblerConfig()
        self._geometry: CircleGeometry | None = None
        self._rings: dict[str, _SampleRing] = {}
        self._pending: list[_Window] = []
        self._early_blocks: deque[dict[str, Any]] = deque(maxlen=self.config.max_early_blocks)
        self._newest_seen = -1
        self._next_period = 0
        self._next_window_id = PERIODIC_WINDOW_ID + 1
        self._periodic_reported = False  # in this run

    @property
    def geometry(self) -> CircleGeometry | None:
        """The circle geometry of the current run, None before the first setpoint block."""
        return self._geometry

    @property
    def capacity(self) -> int:
        """Samples each ring holds (0 before the geometry is known)."""
        return next(iter(self._rings.values())).capacity if self._rings else 0

    @property
    def pending_windows(self) -> int:
        """Windows (periodic and requested) not yet reported."""
        return len(self._pending)

    @property
    def newest_setpoint(self) -> int:
        """Index of the newest setpoint sample held in this run; -1 before any."""
        ring = self._rings.get('setpoint')
        return ring.newest if ring is not None else -1

    @property
    def pending_requests(self) -> int:
        """Requested windows not yet reported."""
        return sum(w.window_id != PERIODIC_WINDOW_ID for w in self._pending)

    def add_setpoint(self, first_seq: int, x: ArrayLike, y: ArrayLike,
                     geometry: CircleGeometry) -> list[WindowResult]:
        """
        Take one setpoint block.

        Parameters
        ----------
        first_seq : int
            Index of the block's first sample.
        x, y : array_like, shape (n,)
            Commanded positions [mm].
        geometry : CircleGeometry
            The circle the block belongs to.

        Returns
        -------
        list of WindowResult
            Windows completed by this block (and, when it starts a new run, every pending
            window as invalid).

        """
        x, y = _block_arrays(x, y)
        results = []
        if geometry != self._geometry:
            results += self._start_run(geometry, first_seq, GEOMETRY_CHANGED)
        elif self._restarts('setpoint', first_seq, len(x)):
            results += self._start_run(geometry, first_seq, RESTARTED)
        self._note_seen(first_seq, len(x))
        results += self._evaluate_before_overwrite(first_seq + len(x) - 1)
        self._rings['setpoint'].write(first_seq, len(x), {'x': x, 'y': y})
        return results + self._advance()

    def add_feedback(self, axis: str, first_seq: int, position: ArrayLike, gains: GainTriple,
                     gain_revision: int, tripped: bool, trip_reason: str = '', *,
                     table_position: ArrayLike | None = None) -> list[WindowResult]:
        """
        Take one feedback block of one axis.

        Parameters
        ----------
        axis : {'x', 'y'}
            Which axis the block is from.
        first_seq : int
            Index of the block's first sample (that of the setpoint block it answers).
        position : array_like, shape (n,)
            Feedback position per sample [mm].
        gains : GainTriple
            ``(kpp, kvp, kvi)`` in effect for the whole block.
        gain_revision : int
            The axis's gain revision for the block.
        tripped : bool
            True when the drive is tripped for the block.
        trip_reason : str
            Why it tripped.
        table_position : array_like, shape (n,), optional
            Table position per sample (the linear-scale reading) [mm]; None when the axis does
            not measure it (the window's table metrics are then NaN).

        Returns
        -------
        list of WindowResult
            Windows completed by this block (and, when it starts a new run, every pending
            window as invalid).

        """
        if axis not in AXES:
            raise ValueError(f'axis must be one of {AXES}, not {axis!r}')
        if table_position is None:
            (position,) = _block_arrays(position)
            table_position = np.full(position.shape, np.nan)
        else:
            position, table_position = _block_arrays(position, table_position)
        block = {'position': position, 'table': table_position, 'kpp': gains[0],
                 'kvp': gains[1], 'kvi': gains[2], 'revision': gain_revision,
                 'tripped': tripped, 'trip_reason': trip_reason}
        results = []
        if self._geometry is not None and self._restarts(axis, first_seq, len(position)):
            results += self._start_run(self._geometry, first_seq, RESTARTED)
        self._note_seen(first_seq, len(position))
        if self._geometry is None:
            self._early_blocks.append({'axis': axis, 'first_seq': first_seq, **block})
            return []
        results += self._evaluate_before_overwrite(first_seq + len(position) - 1)
        self._rings[axis].write(first_seq, len(position), block)
        return results + self._advance()

    def request_window(self, gains_x: GainTriple, gains_y: GainTriple,
                       settle_samples: int) -> int:
        """
        Ask for one period-long window once both axes run with the given gains.

        Parameters
        ----------
        gains_x, gains_y : GainTriple
            ``(kpp, kvp, kvi)`` the X and Y axis must report, compared exactly.
        settle_samples : int
            Samples to skip after the first sample with those gains (gain-switch transient).

        Returns
        -------
        int
            The window id its :class:`WindowResult` will carry (>= 1).

        Raises
        ------
        RequestRefused
            When ``max_pending_requests`` requests are outstanding or ``settle_samples`` < 0.

        """
        if settle_samples < 0:
            raise RequestRefused(f'settle_samples must be >= 0, not {settle_samples}')
        if self.pending_requests >= self.config.max_pending_requests:
            raise RequestRefused(f'{self.pending_requests} requested windows are outstanding '
                                 f'(max_pending_requests)')
        window_id = self._next_window_id
        self._next_window_id += 1
        self._pending.append(_Window(
            window_id, None, (tuple(map(float, gains_x)), tuple(map(float, gains_y))),
            settle_samples, self._newest_seen + 1, self._newest_seen))
        return window_id

    def cancel_request(self, window_id: int) -> bool:
        """
        Drop a requested window that is not reported yet.

        Returns
        -------
        bool
            True when the window was pending (it is never reported now), False otherwise.

        """
        kept = [w for w in self._pending
                if w.window_id == PERIODIC_WINDOW_ID or w.window_id != window_id]
        dropped = len(kept) < len(self._pending)
        self._pending = kept
        return dropped

    def request_progress(self, window_id: int) -> tuple[int | None, int]:
        """
        Return how far a pending requested window is.

        Returns
        -------
        (int or None, int)
            The window's first sample index (None while the gains are searched for) and the
            samples of the window held in all three streams so far.

        Raises
        ------
        KeyError
            When no requested window of that id is pending.

        """
        window = next((w for w in self._pending
                       if w.window_id == window_id != PERIODIC_WINDOW_ID), None)
        if window is None:
            raise KeyError(window_id)
        if window.first_seq is None or self._geometry is None:
            return None, 0
        seqs = np.arange(window.first_seq, window.first_seq + self._geometry.samples_per_period,
                         dtype=np.int64)
        held = np.ones(seqs.size, dtype=bool)
        for ring in self._rings.values():
            held &= ring.present(seqs)
        return window.first_seq, int(np.sum(held))

    def sample_demand(self, stalled: bool = False) -> int:
        """
        Return the highest sample index the assembler needs to finish its windows; -1: none.

        The windows that count are the requested ones and, until one is reported in this run,
        the first periodic window (whoever waits for "the circle runs" gets its answer). A
        placed window needs its last sample. A requested window whose gains have not appeared
        yet needs the samples up to where it ends if they appear on the first sample after
        the request, which is where they do when the gains were set while the stream stood
        still (a demand-paced trajectory): the demand is then exact, and the stream stops on
        the window's last sample whatever the latencies. Each stream arrives in order, so
        once all three reached a window's last sample its absent samples are lost: it needs
        ``lateness_samples`` more to be declared so; a requested window whose gains are not
        there by then needs the samples up to ``max_gain_search_samples`` after its request,
        where it is given up.

        Parameters
        ----------
        stalled : bool
            No block arrives although the demand was not met (a stream lost its last
            blocks), or a window is requested before any block arrived (the evaluator
            restarted while the stream stands still): every window needs what it would need
            once all streams reached it.

        Returns
        -------
        int
            A sample index; -1 when no window needs samples; :data:`UNBOUNDED_DEMAND` when
            stalled with a requested window pending before any setpoint block arrived.

        """
        if self._geometry is None:
            # Where the stream stands is not known yet. A trajectory sends its lead-in and
            # period 0 anyway; one that stands still elsewhere (this evaluator restarted) must
            # send the next block to tell.
            return UNBOUNDED_DEMAND if stalled and self.pending_requests else -1
        windows = [w for w in self._pending if w.window_id != PERIODIC_WINDOW_ID]
        if self.config.publish_periodic and not self._periodic_reported:
            periodic = [w for w in self._pending if w.window_id == PERIODIC_WINDOW_ID]
            windows.append(periodic[0] if periodic else _Window(
                PERIODIC_WINDOW_ID, self._geometry.period_start(self._next_period)))
        if not windows:
            return -1  # the evaluator asks on every block: the common case stays cheap
        period = self._geometry.samples_per_period
        reached = min(ring.newest for ring in self._rings.values())
        ends = []
        for window in windows:
            if window.first_seq is None:
                end = max(window.requested_after + 1, self._geometry.period_start(1)) \
                    + window.settle_samples + period - 1
                if stalled or reached >= end:
                    end = window.requested_after + self.config.max_gain_search_samples + 1
            else:
                end = window.first_seq + period - 1
                if stalled or reached >= end:
                    end += self.config.lateness_samples + 1
            ends.append(end)
        return max(ends)

    def _note_seen(self, first_seq: int, count: int) -> None:
        if first_seq < 0:
            raise ValueError(f'first_seq must be >= 0, not {first_seq}')
        self._newest_seen = max(self._newest_seen, first_seq + count - 1)

    def _restarts(self, stream: str, first_seq: int, count: int) -> bool:
        """Whether a block jumps back to sample 0, further than a reordering is tolerated."""
        return first_seq == 0 \
            and self._rings[stream].newest > count - 1 + self.config.lateness_samples

    def _start_run(self, geometry: CircleGeometry, first_seq: int,
                   reason: str) -> list[WindowResult]:
        """Start a (new) run: report what was pending as invalid for ``reason``, new rings."""
        results = []
        if self._geometry is not None:
            results = [self._abandoned(w, 'samples_missing', reason) for w in self._pending]
            self._pending = []
            self._newest_seen = -1  # a new run may count its samples from 0 again
        self._periodic_reported = False
        self._geometry = geometry
        capacity = 2 * geometry.samples_per_period + self.config.lateness_samples
        self._rings = {'setpoint': _SampleRing(capacity, {'x': float, 'y': float})}
        for axis in AXES:
            self._rings[axis] = _SampleRing(capacity, {
                'position': float, 'table': float, 'kpp': float, 'kvp': float, 'kvi': float,
                'revision': np.int64, 'tripped': bool, 'trip_reason': object})
        first_seq = min([first_seq] + [block['first_seq'] for block in self._early_blocks])
        self._next_period = max(0, geometry.period_index(first_seq))
        for window in self._pending:
            # Requested before any sample (an evaluator that joins a stream standing at
            # first_seq): the gains are searched, and their search counted, from there.
            if window.requested_after < first_seq - 1:
                window.requested_after, window.search_from = first_seq - 1, first_seq
        for block in self._early_blocks:
            axis, block_seq = block.pop('axis'), block.pop('first_seq')
            self._rings[axis].write(block_seq, len(block['position']), block)
        self._early_blocks.clear()
        return results

    def _advance(self) -> list[WindowResult]:
        """Open due periodic windows, place requested ones, report every final window."""
        geometry = self._geometry
        assert geometry is not None
        newest = max(ring.newest for ring in self._rings.values())
        oldest_held = newest - self.capacity + 1
        if self.config.publish_periodic:
            # Periods that already left the buffer (a stream jumped ahead) are not reported.
            self._next_period = max(self._next_period, geometry.period_index(oldest_held))
            while geometry.period_start(self._next_period) <= newest:
                self._pending.append(_Window(PERIODIC_WINDOW_ID,
                                             geometry.period_start(self._next_period)))
                self._next_period += 1
        return self._finish(lambda window: self._try_finish(window, oldest_held))

    def _evaluate_before_overwrite(self, last_seq: int) -> list[WindowResult]:
        """Evaluate the windows whose samples a block ending at ``last_seq`` would overwrite."""
        if self._geometry is None:
            return []
        horizon = last_seq - self.capacity
        return self._finish(lambda window: self._evaluate(window) if window.first_seq is not None
                            and window.first_seq <= horizon else None)

    def _finish(self, attempt: Callable[[_Window], WindowResult | None]) -> list[WindowResult]:
        """Try to finish every pending window in order; keep those that are not final."""
        results = []
        still_pending = []
        for window in self._pending:
            result = attempt(window)
            if result is None:
                still_pending.append(window)
            else:
                results.append(result)
                self._periodic_reported |= result.window_id == PERIODIC_WINDOW_ID
        self._pending = still_pending
        return results

    def _try_finish(self, window: _Window, oldest_held: int) -> WindowResult | None:
        if window.first_seq is None and not self._place(window, oldest_held):
            if self._newest_seen - window.requested_after > self.config.max_gain_search_samples:
                return self._abandoned(window, 'gains_mismatch', (
                    f'the requested gains did not appear on both axes within '
                    f'{self.config.max_gain_search_samples} samples after the request'))
            return None
        assert window.first_seq is not None and self._geometry is not None
        last_seq = window.first_seq + self._geometry.samples_per_period - 1
        newest = [ring.newest for ring in self._rings.values()]
        if min(newest) > last_seq + self.config.lateness_samples:
            return self._evaluate(window)
        if min(newest) >= last_seq:
            seqs = np.arange(window.first_seq, last_seq + 1, dtype=np.int64)
            if all(np.all(ring.present(seqs)) for ring in self._rings.values()):
                return self._evaluate(window)
        return None

    def _place(self, window: _Window, oldest_held: int) -> bool:
        """Find the first sample with the requested gains on both axes; True once placed."""
        assert window.requested_gains is not None and self._geometry is not None
        ring_x, ring_y = self._rings['x'], self._rings['y']
        limit = min(ring_x.newest, ring_y.newest)
        start = max(window.search_from, oldest_held, self._geometry.period_start(1))
        if limit < start:
            return False
        seqs = np.arange(start, limit + 1, dtype=np.int64)
        both = ring_x.present(seqs) & ring_y.present(seqs)
        match = both.copy()
        for ring, gains in zip((ring_x, ring_y), window.requested_gains):
            for name, value in zip(('kpp', 'kvp', 'kvi'), gains):
                match &= ring.take(name, seqs) == value
        # A sample still absent on an axis (not yet declared lost) may turn out to be the
        # first one with the gains: a match after it must wait for it.
        undecided = ~both & (seqs > limit - self.config.lateness_samples)
        first_undecided = int(np.argmax(undecided)) if np.any(undecided) else seqs.size
        first_match = int(np.argmax(match)) if np.any(match) else seqs.size
        if first_match < first_undecided:
            window.first_seq = int(seqs[first_match]) + window.settle_samples
            return True
        window.search_from = start + first_undecided
        return False

    def _evaluate(self, window: _Window) -> WindowResult:
        geometry = self._geometry
        assert geometry is not None and window.first_seq is not None
        seqs = np.arange(window.first_seq, window.first_seq + geometry.samples_per_period,
                         dtype=np.int64)
        reasons: list[tuple[str, str]] = []  # (status, text)
        present = {name: ring.present(seqs) for name, ring in self._rings.items()}
        missing = {name: int(np.sum(~p)) for name, p in present.items()}
        if any(missing.values()):
            reasons.append(('samples_missing', 'samples missing: ' + ', '.join(
                f'{count} {name}' for name, count in missing.items() if count)))
        first_gains = {}
        gains_constant = True
        for axis in AXES:
            ring, held = self._rings[axis], seqs[present[axis]]
            tripped = ring.take('tripped', held)
            if np.any(tripped):
                reasons.append(('tripped', f'{axis} axis tripped: '
                                f'{ring.take("trip_reason", held)[np.argmax(tripped)] or "?"}'))
            columns = np.stack([ring.take(name, held) for name in ('kpp', 'kvp', 'kvi')]
                               + [ring.take('revision', held).astype(float)])
            first_gains[axis] = tuple(float(v) for v in columns[:3, 0]) if held.size \
                else NO_GAINS
            if held.size and np.any(columns != columns[:, :1]):
                gains_constant = False
                reasons.append(('gains_mismatch', f'the {axis} gains changed inside the window'))
        if window.requested_gains is not None and gains_constant \
                and (first_gains['x'], first_gains['y']) != window.requested_gains \
                and all(present[axis].any() for axis in AXES):
            reasons.append(('gains_mismatch',
                            'the gains in the window are not the requested ones'))
        valid = not reasons
        if valid:
            setpoint, ring_x, ring_y = (self._rings[name] for name in STREAMS)
            metrics, table_metrics = (evaluate_contour(
                setpoint.take('x', seqs), setpoint.take('y', seqs),
                ring_x.take(column, seqs), ring_y.take(column, seqs),
                (geometry.center_x, geometry.center_y), geometry.radius)
                if np.all(np.isfinite(ring_x.take(column, seqs)))
                and np.all(np.isfinite(ring_y.take(column, seqs)))
                else ContourMetrics.invalid() for column in ('position', 'table'))
        else:
            metrics = table_metrics = ContourMetrics.invalid()
        last_seq = int(seqs[-1])
        return WindowResult(
            window_id=window.window_id, period_index=geometry.period_index(window.first_seq),
            first_seq=window.first_seq, last_seq=last_seq,
            sample_count=int(np.sum(present['setpoint'] & present['x'] & present['y'])),
            valid=valid, status=min((status for status, _ in reasons),
                                    key=WINDOW_STATUSES.index, default='ok'),
            reason='; '.join(text for _, text in reasons), gains_x=first_gains['x'],
            gains_y=first_gains['y'], gains_constant=gains_constant, metrics=metrics,
            table_metrics=table_metrics, last_sample_time=last_seq * geometry.sample_period)

    def _abandoned(self, window: _Window, status: str, reason: str) -> WindowResult:
        """Report a window that can no longer be evaluated."""
        first_seq = window.first_seq if window.first_seq is not None else window.search_from
        geometry = self._geometry
        assert geometry is not None
        last_seq = first_seq + geometry.samples_per_period - 1
        return WindowResult(
            window_id=window.window_id, period_index=geometry.period_index(first_seq),
            first_seq=first_seq, last_seq=last_seq, sample_count=0, valid=False, status=status,
            reason=reason,
            gains_x=NO_GAINS, gains_y=NO_GAINS, gains_constant=False,
            metrics=ContourMetrics.invalid(), table_metrics=ContourMetrics.invalid(),
            last_sample_time=last_seq * geometry.sample_period)


def _block_arrays(*arrays: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    """Return a block's per-sample arrays as 1-D floats of one common, non-zero length."""
    converted = tuple(np.asarray(a, dtype=float) for a in arrays)
    if any(a.ndim != 1 for a in converted) or len({a.size for a in converted}) != 1 \
            or converted[0].size == 0:
        raise ValueError('a block needs 1-D per-sample arrays of one common, non-zero length')
    return converted
