"""
The report's inputs rebuilt from a recorded bag.

The run (evaluations, best, history) and the circle-test samples of evaluation windows.

Plain numpy, no ROS: the messages are as :func:`xy_tune.bag_recorder.read_bag` returns them
(topic -> ``[(timestamp_ns, message)]``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from xy_tune.report_samples import FloatArray, TraceSamples
from xy_tune_common.names import AXES, GAIN_NAMES

BagMessages = Mapping[str, Sequence[tuple[int, Any]]]

_STATUS_OK = 0  # EvaluationRecord.STATUS_OK
_STATUS_NAMES = {0: 'ok', 1: 'infeasible', 2: 'failed', 3: 'unsafe'}  # EvaluationRecord.STATUS_*


def _gains_of(record: Any) -> dict[str, dict[str, float]]:
    return {axis: {gain: float(getattr(getattr(record, f'gains_{axis}'), gain))
                   for gain in GAIN_NAMES} for axis in AXES}


def table_messages(messages: BagMessages) -> BagMessages:
    """
    Return a bag's messages keyed as in the root namespace (``/path_setpoint``, ...).

    A table's graph run under a namespace (``xy_tune online --namespace /machine1``) records
    ``/machine1/path_setpoint`` etc.; the namespace is the one of the bag's setpoint topic
    (or evaluation record topic) and is removed from every topic under it.

    Raises
    ------
    ValueError
        When the bag has no setpoint or evaluation-record topic, or two tables' topics.

    """
    anchors = [topic for topic in messages
               if topic.rsplit('/', 1)[-1] in ('path_setpoint', 'evaluation_record')]
    namespaces = {topic.rsplit('/', 1)[0] for topic in anchors}
    if len(namespaces) != 1:
        raise ValueError(f'the bag holds {"no" if not namespaces else "several"} tables\' '
                         f'topics ({", ".join(sorted(messages)) or "none"})')
    (namespace,) = namespaces
    return {topic.removeprefix(namespace): items for topic, items in messages.items()
            if topic.startswith(namespace + '/')}


def _evaluation_records(messages: BagMessages) -> list[Any]:
    records = [msg for _, msg in messages.get('/evaluation_record', ())]
    return sorted(records, key=lambda record: int(record.evaluation))


def evaluations_from_bag(messages: BagMessages) -> list[dict[str, Any]]:
    """
    Return a bag's evaluation records as the lines of ``evaluations.jsonl`` would hold them.

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` with ``/evaluation_record``.

    Returns
    -------
    list of dict
        In evaluation order: ``evaluation``, ``generation``, ``particle``, ``gains``,
        ``status`` (``'ok'``, ``'infeasible'``, ``'failed'``, ``'unsafe'``), ``fitness_mm`` and
        ``contour_error_max_mm`` [mm] (None unless finite), ``reason``, ``window_id``.

    """
    def number(value: Any) -> float | None:
        value = float(value)
        return value if math.isfinite(value) else None

    return [{'evaluation': int(r.evaluation), 'generation': int(r.generation),
             'particle': int(getattr(r, 'particle', 0)), 'gains': _gains_of(r),
             'status': _STATUS_NAMES.get(int(r.status), f'status {int(r.status)}'),
             'fitness_mm': number(r.fitness),
             'contour_error_max_mm': number(getattr(r, 'contour_error_max', math.nan)),
             'reason': str(getattr(r, 'reason', '')), 'window_id': int(r.window_id)}
            for r in _evaluation_records(messages)]


def run_from_bag(messages: BagMessages) -> dict[str, Any]:
    """
    Rebuild the parts of ``result.json`` the report needs from the evaluation records.

    The tuner's conventions (``ipso_tuner.run_log``): generation 0 is the evaluation of the
    initial gains; the history's best fitness is the swarm's global best over generations
    1..t (the initial evaluation is not a particle); the run's best is over every feasible
    evaluation, the initial one included.

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` (:func:`xy_tune.bag_recorder.read_bag`).

    Returns
    -------
    dict
        ``algorithm`` (None: the bag does not say), ``evaluations``, ``generations``,
        ``history`` (per generation >= 1: ``generation``, ``best_fitness_mm``, None while
        nothing was feasible, and ``particles``: ``gains``, ``fitness_mm``, ``status``),
        ``initial`` (the generation-0 evaluation, else the first one)
        and ``best`` (the lowest feasible fitness, else the initial), each with ``gains``,
        ``fitness_mm``, ``evaluation`` and ``window_id``.

    Raises
    ------
    ValueError
        When the bag has no evaluation record.

    """
    records = _evaluation_records(messages)
    if not records:
        raise ValueError('the bag has no /evaluation_record message')

    def summary(record: Any) -> dict[str, Any]:
        fitness = float(record.fitness)
        return {'gains': _gains_of(record), 'evaluation': int(record.evaluation),
                'window_id': int(record.window_id),
                'fitness_mm': fitness if math.isfinite(fitness) else None}

    feasible = [r for r in records if int(r.status) == _STATUS_OK and math.isfinite(r.fitness)]
    listed = evaluations_from_bag(messages)
    history = []
    best_so_far = math.inf
    for generation in sorted({int(r.generation) for r in records} - {0}):
        fitness = [float(r.fitness) for r in feasible if int(r.generation) == generation]
        best_so_far = min([best_so_far, *fitness])
        particles = [{key: item[key] for key in ('gains', 'fitness_mm', 'status')}
                     for item in listed
                     if item['generation'] == generation]
        history.append({'generation': generation,
                        'best_fitness_mm': best_so_far if math.isfinite(best_so_far) else None,
                        'particles': particles})
    initial = next((r for r in records if int(r.generation) == 0), records[0])
    best = min(feasible, key=lambda r: float(r.fitness)) if feasible else initial
    return {'mode': 'bag', 'algorithm': None, 'evaluations': len(records),
            'generations': len(history), 'history': history,
            'initial': summary(initial), 'best': summary(best)}


def samples_from_bag(messages: BagMessages, first_seq: int | None = None,
                     last_seq: int | None = None, feedback_topics: tuple[str, str] = (
                         '/x/axis_feedback', '/y/axis_feedback')) -> TraceSamples:
    """
    Join setpoint and feedback blocks by sample index into a circle trace.

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` with ``/path_setpoint`` and both feedbacks.
    first_seq, last_seq : int, optional
        Inclusive sample-index range; the whole bag by default.
    feedback_topics : tuple of str
        X and Y feedback topics.

    Returns
    -------
    TraceSamples
        Samples present on all three topics, in index order; ``t_s = seq * sample_period``;
        circle geometry from the setpoint messages.

    Raises
    ------
    ValueError
        When no sample of the range is on all three topics.

    """
    setpoints = [msg for _, msg in messages.get('/path_setpoint', ())]
    if not setpoints:
        raise ValueError('the bag has no /path_setpoint message')
    lo = 0 if first_seq is None else int(first_seq)
    hi = np.iinfo(np.int64).max if last_seq is None else int(last_seq)

    def by_seq(blocks: list[Any], *fields: str) -> tuple[NDArray[np.int64], FloatArray]:
        """Return the in-range sample indices (sorted, unique) and the fields' values."""
        seq_parts, value_parts = [], []
        for block in blocks:
            columns = np.column_stack([np.asarray(getattr(block, f), dtype=float)
                                       for f in fields])
            seq = int(block.first_seq) + np.arange(columns.shape[0], dtype=np.int64)
            inside = (seq >= lo) & (seq <= hi)
            if inside.any():
                seq_parts.append(seq[inside])
                value_parts.append(columns[inside])
        if not seq_parts:
            return np.empty(0, dtype=np.int64), np.empty((0, len(fields)))
        # A block received twice keeps one copy: np.unique keeps the first of equal indices.
        seq, first = np.unique(np.concatenate(seq_parts), return_index=True)
        return seq, np.concatenate(value_parts)[first]

    ref_seq, reference = by_seq(setpoints, 'x', 'y')
    x_seq, x_actual = by_seq([msg for _, msg in messages.get(feedback_topics[0], ())],
                             'feedback_position')
    y_seq, y_actual = by_seq([msg for _, msg in messages.get(feedback_topics[1], ())],
                             'feedback_position')
    seqs = np.intersect1d(np.intersect1d(ref_seq, x_seq), y_seq)
    if seqs.size == 0:
        raise ValueError(f'no sample in [{lo}, {hi}] is on the setpoint and both feedbacks')
    geometry = setpoints[-1]
    return TraceSamples.from_columns(
        {'t_s': seqs * float(geometry.sample_period),
         'x_ref_mm': reference[np.searchsorted(ref_seq, seqs), 0],
         'y_ref_mm': reference[np.searchsorted(ref_seq, seqs), 1],
         'x_mm': x_actual[np.searchsorted(x_seq, seqs), 0],
         'y_mm': y_actual[np.searchsorted(y_seq, seqs), 0]},
        center_mm=(float(geometry.center_x), float(geometry.center_y)),
        radius_mm=float(geometry.radius), feed_mm_min=float(geometry.feed))


def evaluation_samples(messages: BagMessages, window_id: int) -> TraceSamples:
    """
    Return the circle trace of one evaluation window (``ContourResult.window_id``).

    Parameters
    ----------
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]``, including ``/contour_result``.
    window_id : int
        The evaluator's window id (``EvaluationRecord.window_id``), > 0.

    Returns
    -------
    TraceSamples
        Samples ``first_seq .. last_seq`` of that window.

    Raises
    ------
    ValueError
        When no contour result has that window id.

    """
    for _, result in messages.get('/contour_result', ()):
        if int(result.window_id) == int(window_id):
            return samples_from_bag(messages, int(result.first_seq), int(result.last_seq))
    raise ValueError(f'no /contour_result with window_id {window_id} in the bag')
