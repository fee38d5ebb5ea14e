"""
The optimizer's state as strict JSON, beside (not inside) the algorithm of ``swarm.py``.

:func:`solver_to_json` / :func:`solver_from_json` store a :class:`ipso_tuner.swarm.SwarmState`
(a run's ``checkpoint.json`` holds it): floats exact, NaN and inf as null, the generator's bit
generator state included, so a restored solver continues bit for bit.
:func:`generation_to_json` / :func:`generation_from_json` do the same for one
:class:`ipso_tuner.swarm.GenerationRecord`. Plain numpy, no ROS.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipso_tuner.swarm import GenerationRecord, SwarmOptimizer, SwarmOptions, SwarmState
from xy_tune_common.param_spec import from_mapping, to_mapping

STATE_FORMAT = 'xy_servo_tune.swarm/1'
BIT_GENERATORS = ('PCG64', 'PCG64DXSM', 'MT19937', 'Philox', 'SFC64')
"""numpy bit generators a state may name (the ones numpy ships)."""


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _array_to_json(values: NDArray[np.float64]) -> list[Any]:
    return _nested_finite_or_none(np.asarray(values, dtype=float).tolist())


def _nested_finite_or_none(values: Any) -> Any:
    if isinstance(values, list):
        return [_nested_finite_or_none(v) for v in values]
    return _finite_or_none(values)


def _array_from_json(values: Any, missing: float = np.nan) -> NDArray[np.float64]:
    return np.array(_nested_none_to(values, missing), dtype=float)


def _nested_none_to(values: Any, missing: float) -> Any:
    if isinstance(values, list):
        return [_nested_none_to(v, missing) for v in values]
    return missing if values is None else float(values)


def _rng_state_to_json(state: Any) -> Any:
    """Return a bit generator's state with its arrays as lists (MT19937, Philox, SFC64)."""
    if isinstance(state, dict):
        return {key: _rng_state_to_json(value) for key, value in state.items()}
    # Unsigned integer arrays: tolist() gives exact Python ints, and the state setter of
    # every numpy bit generator converts lists back to its own dtype.
    return state.tolist() if isinstance(state, np.ndarray) else state


def generation_to_json(record: GenerationRecord) -> dict[str, Any]:
    """Return one generation's record as a strict-JSON mapping (NaN as None, floats exact)."""
    return {'generation': record.generation, 'w': record.w, 'c1': record.c1, 'c2': record.c2,
            'vmax_scale': record.vmax_scale,
            'positions': _array_to_json(record.positions),
            'fitness': _array_to_json(record.fitness),
            'best_fitness': _finite_or_none(record.best_fitness),
            'best_x': _array_to_json(record.best_x)}


def generation_from_json(data: dict[str, Any]) -> GenerationRecord:
    """Inverse of :func:`generation_to_json`."""
    best = data['best_fitness']
    return GenerationRecord(
        int(data['generation']), float(data['w']), float(data['c1']), float(data['c2']),
        float(data['vmax_scale']), _array_from_json(data['positions']),
        _array_from_json(data['fitness']), np.nan if best is None else float(best),
        _array_from_json(data['best_x']))


def solver_to_json(solver: SwarmOptimizer) -> dict[str, Any]:
    """
    Export a solver's complete state as strict JSON (exact floats, NaN/inf as None).

    Returns
    -------
    dict
        Restoring it with :func:`solver_from_json` continues bit for bit as if never stopped.

    """
    state = solver.state()
    return {
        'format': STATE_FORMAT,
        'variant': state.variant,
        'generations': state.generations,
        'particles': state.particles,
        'bounds': state.bounds.tolist(),
        'options': to_mapping(state.options),
        'generation': state.completed,
        'positions': state.positions.tolist(),
        'velocities': state.velocities.tolist(),
        'personal_best_positions': state.personal_best_positions.tolist(),
        'personal_best_fitness': _array_to_json(state.personal_best_fitness),
        'global_best_position': _array_to_json(state.global_best_position),
        'global_best_fitness': _finite_or_none(state.global_best_fitness),
        'rng_state': _rng_state_to_json(state.rng_state),
        'history': [generation_to_json(record) for record in state.history],
    }


def solver_from_json(data: dict[str, Any]) -> SwarmOptimizer:
    """
    Rebuild a solver from :func:`solver_to_json` output, with its own restored generator.

    Raises
    ------
    ValueError
        When ``data`` is not a state of STATE_FORMAT or names an unknown bit generator.

    """
    if data.get('format') != STATE_FORMAT:
        raise ValueError(f'not a swarm state of format {STATE_FORMAT}')
    rng_state = data['rng_state']
    if rng_state.get('bit_generator') not in BIT_GENERATORS:
        raise ValueError(f'unknown bit generator {rng_state.get("bit_generator")!r}; '
                         f'known: {", ".join(BIT_GENERATORS)}')
    best = data['global_best_fitness']
    state = SwarmState(
        variant=data['variant'], generations=data['generations'],
        particles=data['particles'], bounds=np.array(data['bounds'], dtype=float),
        options=from_mapping(SwarmOptions, data['options']), completed=int(data['generation']),
        positions=np.array(data['positions'], dtype=float),
        velocities=np.array(data['velocities'], dtype=float),
        personal_best_positions=np.array(data['personal_best_positions'], dtype=float),
        personal_best_fitness=_array_from_json(data['personal_best_fitness'], np.inf),
        global_best_position=_array_from_json(data['global_best_position']),
        global_best_fitness=np.inf if best is None else float(best),
        history=[generation_from_json(record) for record in data['history']],
        rng_state=rng_state)
    return SwarmOptimizer.from_state(state)
