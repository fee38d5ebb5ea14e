"""
The state of one tuning run: the optimizer, the run log and the checkpoint (no ROS import).

:class:`TuningSession` is what the one tuning driver (:class:`ipso_tuner.tuning_run.TuningRun`)
steps, on the twin and through the graph alike: the generation's candidates still to evaluate
(:meth:`pending`, which a resumed run fills from the checkpoint's evaluations), the
evaluations as they come (:meth:`record_outcome`, which numbers them),
the generation told to the optimizer once complete (:meth:`tell`), one checkpoint schema
(:meth:`checkpoint`, :meth:`resume`) and the ``result.json`` document (:meth:`result`).

The checkpoint holds the optimizer's exact state at the start of the generation in progress,
every evaluation so far, the wall time, the simulated motion in samples, how often the run was
resumed, and what the caller adds (the node: the initial and last safe gains; the twin: the
objective's fingerprint). Replaced atomically after every change, it lets a killed run
continue: offline bit for bit, online with every evaluation done exactly once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ipso_tuner.run_log import Evaluation, Outcome, RunLog, read_checkpoint, write_checkpoint
from ipso_tuner.swarm import GenerationRecord, SwarmOptimizer, SwarmOptions
from ipso_tuner.swarm_state import solver_from_json, solver_to_json
from xy_tune_common.gains import GainBounds, Gains, bounds_matrix


class TuningSession:
    """
    The state of one tuning run and its ask / record / tell loop.

    Parameters
    ----------
    solver : SwarmOptimizer
        The optimizer.
    log : RunLog
        The run's record.
    resumed : int
        How many times the run was resumed from a checkpoint.
    wall_time_s : float
        Wall time of the earlier sessions of the run [s].
    simulated_samples : int
        Simulated motion of the earlier sessions [samples].
    state : mapping, optional
        The caller's own checkpoint fields (strict JSON), kept and written back.

    Attributes
    ----------
    simulated_samples : int
        Simulated motion of the run so far [samples]; the caller adds to it.
    state : dict
        The caller's checkpoint fields.

    """

    def __init__(self, solver: SwarmOptimizer, log: RunLog, *, resumed: int = 0,
                 wall_time_s: float = 0.0, simulated_samples: int = 0,
                 state: Mapping[str, Any] | None = None) -> None:
        self.solver = solver
        self.log = log
        self.resumed = resumed
        self.simulated_samples = int(simulated_samples)
        self.state: dict[str, Any] = dict(state or {})
        self._started = time.monotonic() - wall_time_s

    @classmethod
    def new(cls, *, mode: str, algorithm: str, seed: int, generations: int, particles: int,
            bounds: Mapping[str, GainBounds], options: SwarmOptions,
            output_dir: Path | None, state: Mapping[str, Any] | None = None) -> TuningSession:
        """
        Start a run: a fresh optimizer seeded with ``seed`` and an empty run log.

        Raises
        ------
        FileExistsError
            When ``output_dir`` holds a run already (nothing is written).

        """
        solver = SwarmOptimizer(bounds_matrix(bounds), variant=algorithm,
                                generations=generations, particles=particles,
                                rng=np.random.default_rng(seed), options=options)
        log = RunLog(mode=mode, algorithm=algorithm, seed=seed, generations=generations,
                     particles=particles, bounds=bounds, output_dir=output_dir)
        return cls(solver, log, state=state)

    @classmethod
    def resume(cls, checkpoint: Mapping[str, Any], output_dir: Path | None) -> TuningSession:
        """
        Continue the run of ``checkpoint`` (:func:`ipso_tuner.run_log.read_checkpoint`).

        ``evaluations.jsonl`` is rewritten to the checkpoint's evaluations (lines written
        after it, by a run that was then killed, are evaluated again).
        """
        own = {'format', 'solver', 'log', 'resumed', 'wall_time_s', 'simulated_samples'}
        return cls(solver_from_json(checkpoint['solver']),
                   RunLog.restore(checkpoint['log'], output_dir),
                   resumed=int(checkpoint['resumed']) + 1,
                   wall_time_s=float(checkpoint.get('wall_time_s') or 0.0),
                   simulated_samples=int(checkpoint.get('simulated_samples') or 0),
                   state={k: v for k, v in checkpoint.items() if k not in own})

    @staticmethod
    def read(output_dir: Path | None) -> dict[str, Any] | None:
        """Return the checkpoint in ``output_dir``, or None (see ``read_checkpoint``)."""
        return read_checkpoint(output_dir) if output_dir is not None else None

    @property
    def total(self) -> int:
        """Evaluations of the whole run: the initial gains and ``N x L`` candidates."""
        return self.solver.generations * self.solver.particles + 1

    @property
    def done(self) -> bool:
        """Whether every generation was told."""
        return self.solver.done

    @property
    def wall_time_s(self) -> float:
        """Wall time of the run, earlier sessions included [s]."""
        return time.monotonic() - self._started

    def pending(self) -> list[tuple[int, int, NDArray[np.float64]]]:
        """
        Return the generation in progress's candidates not evaluated yet.

        Returns
        -------
        list of (generation, particle, candidate)
            ``candidate`` has shape (6,) [1/s, V*s/mm, V/mm per axis]; a resumed run leaves
            out the particles its checkpoint has evaluations of.

        """
        generation = self.solver.generation + 1
        evaluated = {e.particle for e in self.log.evaluations_of(generation)}
        return [(generation, particle, candidate)
                for particle, candidate in enumerate(self.solver.ask())
                if particle not in evaluated]

    def record_outcome(self, generation: int, particle: int, gains: Gains, outcome: Outcome,
                       predicted_margins: Mapping[str, Any] | None = None) -> Evaluation:
        """
        Record one evaluated (or screened-out) candidate as the run's next evaluation.

        The only place where an :class:`~ipso_tuner.run_log.Evaluation` of a run is made: it
        is numbered here, in the order of the calls, and stamped with the run's wall time.

        Parameters
        ----------
        generation, particle : int
            Generation (0: the initial gains) and particle (0-based).
        gains : Gains
            The candidate [kpp 1/s, kvp V*s/mm, kvi V/mm per axis].
        outcome : Outcome
            What evaluating it gave.
        predicted_margins : mapping, optional
            The screen's prediction (``margins_to_dict``), when the run screens.

        Returns
        -------
        Evaluation
            The recorded evaluation.

        """
        evaluation = Evaluation(
            evaluation=self.log.evaluations + 1, generation=generation, particle=particle,
            gains=gains, status=outcome.status, fitness_mm=outcome.fitness_mm,
            contour_error_max_mm=outcome.contour_error_max_mm, reason=outcome.reason,
            window_id=outcome.window_id, wall_time_s=self.wall_time_s,
            predicted_margins=predicted_margins)
        self.log.add(evaluation)
        return evaluation

    def tell(self) -> GenerationRecord:
        """
        Tell the completed generation in progress to the optimizer and log it.

        Infeasible evaluations are told as NaN (never a best).
        """
        generation = self.solver.generation + 1
        evaluations = sorted(self.log.evaluations_of(generation), key=lambda e: e.particle)
        if [e.particle for e in evaluations] != list(range(self.solver.particles)):
            raise RuntimeError(f'generation {generation} is not complete: particles '
                               f'{[e.particle for e in evaluations]} evaluated')
        record = self.solver.tell([e.fitness_mm if e.ok else math.nan for e in evaluations])
        self.log.add_generation(record)
        return record

    def checkpoint(self) -> Path | None:
        """Replace ``checkpoint.json`` (nothing without an output directory)."""
        if self.log.output_dir is None:
            return None
        return write_checkpoint(self.log.output_dir, solver_to_json(self.solver),
                                self.log.to_dict(),
                                resumed=self.resumed, wall_time_s=self.wall_time_s,
                                simulated_samples=self.simulated_samples, **self.state)

    def result(self, *, sample_period: float, outcome: str = 'succeeded', message: str = '',
               final: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """
        Return the run's ``result.json`` document.

        Parameters
        ----------
        sample_period : float
            Command sample period ``Ts`` [s], to express the simulated motion in seconds.
        outcome, message, final
            As for :meth:`ipso_tuner.run_log.RunLog.result`.

        """
        document = self.log.result(wall_time_s=self.wall_time_s,
                                   simulated_time_s=self.simulated_samples * sample_period,
                                   outcome=outcome, message=message, final=final,
                                   resumed=self.resumed)
        if 'margin_limits' in self.state:
            document['margin_limits'] = dict(self.state['margin_limits'])
        if 'stall_rule' in self.state:
            document['stall_rule'] = dict(self.state['stall_rule'])
            document['stopped_stalled_after'] = self.state.get('stopped_stalled_after')
        return document

    def close(self) -> None:
        """Close the run log's file."""
        self.log.close()
