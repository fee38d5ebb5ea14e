"""
Both axes of the X-Y table on a circle, batched over candidate gain sets (no ROS).

The offline evaluation of the architecture (``docs/architecture.md``): both axes start at rest at
the circle's start point, run the lead-in and a settle time with the candidate gains, then
``periods`` full circle periods are recorded. The contour metrics are computed by the caller
with :mod:`contour_eval.metrics`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from servo_axis_sim.axis_model import AxisSimulator, AxisTrace
from servo_axis_sim.table_config import TableConfig
from servo_axis_sim.trajectory import CircleTrajectory

FloatArray = NDArray[np.float64]

_AXIS_THREADS: ThreadPoolExecutor | None = None
"""Steps the X and the Y axis of a circle at once (the kernel releases the GIL); made on first
use, only on a machine with more than one CPU for this process."""


def _axis_threads() -> ThreadPoolExecutor | None:
    global _AXIS_THREADS
    if _AXIS_THREADS is None and len(os.sched_getaffinity(0)) > 1:
        _AXIS_THREADS = ThreadPoolExecutor(max_workers=2, thread_name_prefix='xy_table_axis')
    return _AXIS_THREADS


def _forget_axis_threads() -> None:
    # A forked child (the benchmarks' worker processes) has the pool object but not its
    # threads: it would wait for ever on work no thread takes. It makes its own.
    global _AXIS_THREADS
    _AXIS_THREADS = None


os.register_at_fork(after_in_child=_forget_axis_threads)


BATCH_CHUNK = 64
"""Candidates simulated together; bounds the memory of the intermediate traces."""


@dataclasses.dataclass(frozen=True)
class CircleRun:
    """
    The evaluated periods of a circle test, per candidate gain set.

    Attributes
    ----------
    x_ref, y_ref : ndarray, shape (N,)
        Position command of the evaluated samples [mm].
    x_feedback, y_feedback : ndarray, shape (B, N)
        Position feedback [mm].
    x_following_error, y_following_error : ndarray, shape (B, N)
        Command minus feedback [mm].
    x_table, y_table : ndarray, shape (B, N)
        Table position as the linear scale reads it (the ground truth at the table) [mm].
    tripped : ndarray of bool, shape (B,)
        Whether either axis tripped at any time of the run.
    trip_reason : list of str, length B
        ``'x: <reason>'``, ``'y: <reason>'`` or both joined by ``'; '``; ``''`` if not tripped.
    first_seq : int
        Sample index of the first evaluated sample.
    simulated_time : float
        Simulated time per candidate, lead-in and settle included [s].
    center : tuple of float
        Circle centre ``(x, y)`` [mm].
    radius : float
        Circle radius [mm].

    """

    x_ref: FloatArray
    y_ref: FloatArray
    x_feedback: FloatArray
    y_feedback: FloatArray
    x_following_error: FloatArray
    y_following_error: FloatArray
    x_table: FloatArray
    y_table: FloatArray
    tripped: NDArray[np.bool_]
    trip_reason: list[str]
    first_seq: int
    simulated_time: float
    center: tuple[float, float]
    radius: float


def simulate_circle(table: TableConfig, gains: ArrayLike,
                    trajectory: CircleTrajectory | None = None, *, settle_time: float = 0.5,
                    periods: int = 1,
                    rng: np.random.Generator | Sequence[np.random.Generator] | None = None
                    ) -> CircleRun:
    """
    Run the circle test for a batch of gain sets.

    Parameters
    ----------
    table : TableConfig
        Plant and drive parameters of both axes (their own gains are replaced).
    gains : array_like, shape (B, 6) or (6,)
        ``[kxpp, kxvp, kxvi, kypp, kyvp, kyvi]`` per candidate [1/s, V*s/mm, V/mm].
    trajectory : CircleTrajectory, optional
        The circle; ``table.trajectory`` when omitted.
    settle_time : float
        Time run with the candidate gains after the lead-in, before the evaluated
        periods [s] (rounded to whole samples).
    periods : int
        Number of full circle periods evaluated.
    rng : numpy.random.Generator or sequence of B Generators, optional
        Source of measurement noise; needed only when an axis has ``measurement_noise > 0``.
        One generator per candidate makes each candidate's noise its own (independent of the
        batch it runs in): each is split into an X and a Y stream.

    Returns
    -------
    CircleRun

    Raises
    ------
    ValueError
        For a gain outside an axis's safety limits, a bad shape, or a negative settle time.

    """
    trajectory = trajectory if trajectory is not None else table.trajectory
    candidates = np.atleast_2d(np.asarray(gains, dtype=np.float64))
    if candidates.ndim != 2 or candidates.shape[1] != 6:
        raise ValueError(f'gains must have shape (B, 6), got {np.shape(gains)}')
    if not (math.isfinite(settle_time) and settle_time >= 0.0) or periods < 1:
        raise ValueError('settle_time must be >= 0 and periods >= 1')
    sample_period = trajectory.sample_period
    first_seq = trajectory.circle_start_seq + int(round(settle_time / sample_period))
    n_eval = periods * trajectory.samples_per_period
    lead = trajectory.samples(0, first_seq)
    window = trajectory.samples(first_seq, n_eval)
    start = trajectory.start_point
    n_candidates = candidates.shape[0]
    shape = (n_candidates, n_eval)
    feedback = {axis: np.empty(shape) for axis in 'xy'}
    table_position = {axis: np.empty(shape) for axis in 'xy'}
    tripped = np.zeros(n_candidates, dtype=bool)
    reasons = [''] * n_candidates
    if rng is None or isinstance(rng, np.random.Generator):
        axis_rngs: list[Any] = list(rng.spawn(2)) if rng is not None else [None, None]
    else:
        if len(rng) != n_candidates:
            raise ValueError(f'rng must be one Generator or {n_candidates} of them')
        per_candidate = [g.spawn(2) for g in rng]
        axis_rngs = [[pair[index] for pair in per_candidate] for index in range(2)]

    def simulate(index: int, axis: str, params: Any, rows: slice) -> AxisTrace:
        """One axis of the candidates ``rows``: the lead-in and settle time, then the window."""
        axis_rng = axis_rngs[index]
        sim = AxisSimulator(params, rows.stop - rows.start, sample_period=sample_period,
                            rng=axis_rng if not isinstance(axis_rng, list) else axis_rng[rows])
        sim.set_gains(candidates[rows, 3 * index:3 * index + 3])
        sim.reset(start[index])
        sim.run(getattr(lead, axis), getattr(lead, 'v' + axis), getattr(lead, 'a' + axis))
        return sim.run(getattr(window, axis), getattr(window, 'v' + axis),
                       getattr(window, 'a' + axis))

    threads = _axis_threads()
    # The axes are independent (each has its own noise generator): the results are the same in
    # two threads as one after the other.
    run_axes = map if threads is None else threads.map
    for first in range(0, n_candidates, BATCH_CHUNK):
        rows = slice(first, min(first + BATCH_CHUNK, n_candidates))
        chunk_reasons: list[list[str]] = [[] for _ in range(rows.stop - first)]
        traces = run_axes(simulate, (0, 1), ('x', 'y'), (table.x, table.y), (rows, rows))
        for axis, trace in zip('xy', traces):
            feedback[axis][rows] = trace.feedback_position
            table_position[axis][rows] = trace.table_scale_position
            tripped[rows] |= trace.tripped
            for row, reason in enumerate(trace.trip_reason):
                if reason:
                    chunk_reasons[row].append(f'{axis}: {reason}')
        for row, parts in enumerate(chunk_reasons):
            reasons[first + row] = '; '.join(parts)
    return CircleRun(
        x_ref=window.x, y_ref=window.y,
        x_feedback=feedback['x'], y_feedback=feedback['y'],
        x_following_error=window.x - feedback['x'],
        y_following_error=window.y - feedback['y'],
        x_table=table_position['x'], y_table=table_position['y'],
        tripped=tripped, trip_reason=reasons, first_seq=first_seq,
        simulated_time=(first_seq + n_eval) * sample_period,
        center=(trajectory.center_x, trajectory.center_y), radius=trajectory.radius)
