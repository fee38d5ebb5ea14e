"""
``xy_tune offline`` and ``xy_tune evaluate``: the digital twin, without ROS.

``offline`` runs the same tuning as the ``ipso_tuner`` node — the same params file, the same
optimizer, the same run log — but evaluates a whole generation in one batched simulation.
``evaluate`` runs one circle with fixed gains.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any


from xy_tune import outputs
from ipso_tuner.margin_screen import MarginLimits
from ipso_tuner.stopping import StallRule
from ipso_tuner.run_log import default_run_dir, resume_header, write_json
from ipso_tuner.session import TuningSession
from ipso_tuner.swarm import GenerationRecord
from ipso_tuner.tuner_config import TunerConfig, check_bounds_against_axes, load_tuner_config
from ipso_tuner.tuning_run import (RunAborted, RunPolicy, TuningRun, build_screen, check_start,
                                   run_to_end)
from xy_tune.twin import TwinObjective, TwinTuningObjective, evaluate_gains
from servo_axis_sim.table_config import TableConfig, default_config_path, load_table_config

MODE = 'offline'
CHECKPOINT_INTERVAL_S = 1.0
"""Least wall time between two checkpoints of an offline run [s]. A checkpoint holds the whole
log and is rewritten each time: after every one of the 50 generations it was a tenth of the
run. The last generation is checkpointed, and so is the last one told when a signal or Ctrl-C
stops the run; a kill (SIGKILL, a crash) can cost this interval and the generation in
progress, which a resumed run evaluates again, with the same results."""
SHOWN_DIFFERENCES = 3


def _flat(prefix: str, value: Any) -> dict[str, Any]:
    if isinstance(value, Mapping):
        return {key: leaf for name, item in value.items()
                for key, leaf in _flat(f'{prefix}.{name}' if prefix else name, item).items()}
    if isinstance(value, float) and not math.isfinite(value):
        # Strict JSON (the checkpoint) has no inf/NaN; the text keeps the value comparable.
        return {prefix: repr(value)}
    return {prefix: list(value) if isinstance(value, tuple) else value}


def objective_fingerprint(table: TableConfig, config: TunerConfig) -> dict[str, Any]:
    """
    Return what decides the fitness of a gain set on the twin, and its SHA-256.

    The optimizer's bounds and constants are not part of it: a resumed run takes them from
    the checkpoint's solver state. The table includes the axes' own gains, which are the
    generation-0 evaluation.

    Parameters
    ----------
    table : TableConfig
        The simulated table and tuning circle.
    config : TunerConfig
        The tuner's parameters (``settle_samples`` enters the objective).

    Returns
    -------
    dict
        ``{'sha256': hex digest, 'settings': {dotted name: value}}``, strict JSON; the digest
        is of the canonical (sorted, compact) JSON text of ``settings``.

    """
    settings = {**_flat('', dataclasses.asdict(table)),
                'settle_samples': config.settings.settle_samples,
                'objective': config.settings.objective}
    text = json.dumps(settings, sort_keys=True, separators=(',', ':'), allow_nan=False)
    return {'sha256': hashlib.sha256(text.encode('utf-8')).hexdigest(), 'settings': settings}


def _check_resumable(checkpoint: Mapping[str, Any], fingerprint: Mapping[str, Any],
                     out: Path) -> None:
    """
    Refuse a checkpoint of another mode, or of another plant, circle or settle time.

    Raises
    ------
    ValueError
        With a one-line reason (``xy_tune`` prints it and exits with 2).

    """
    mode = checkpoint['log']['header'].get('mode')
    if mode != MODE:
        raise ValueError(f'--resume {out}: the checkpoint is of a run in mode {mode!r}, not '
                         f'{MODE!r}; resume it with the xy_tune command that started it')
    stored = checkpoint.get('objective')
    if not isinstance(stored, Mapping) or 'sha256' not in stored:
        raise ValueError(f'--resume {out}: the checkpoint has no objective fingerprint '
                         f'(written by an older version); start a new run')
    if stored['sha256'] == fingerprint['sha256']:
        return
    before, now = stored.get('settings', {}), fingerprint['settings']
    differing = [f'{name} (run {before.get(name)!r}, now {now.get(name)!r})'
                 for name in sorted(set(before) | set(now)) if before.get(name) != now.get(name)]
    shown = ', '.join(differing[:SHOWN_DIFFERENCES]) or 'the SHA-256'
    if len(differing) > SHOWN_DIFFERENCES:
        shown += f' and {len(differing) - SHOWN_DIFFERENCES} more'
    raise ValueError(f'--resume {out}: the params file does not describe the run\'s table, '
                     f'circle and settle time (differing: {shown}); resume with the run\'s '
                     f'own params file')


def tune(table: TableConfig, *, algorithm: str, generations: int, particles: int, seed: int,
         params_file: Path | None, out: Path | None,
         progress: outputs.ProgressBar | None = None, resume: bool = False,
         namespace: str = '/', limits: MarginLimits = MarginLimits(),
         stall: StallRule = StallRule()) -> dict:
    """
    Run one tuning on the twin and return its ``result.json`` document.

    Parameters
    ----------
    table : TableConfig
        The simulated table and tuning circle.
    algorithm : {'ipso', 'pso'}
        Optimizer variant.
    generations, particles, seed : int
        ``N``, ``L`` and the optimizer's seed.
    params_file : Path or None
        Gives the optimizer constants and bounds (the ``/ipso_tuner`` node's parameters).
    out : Path or None
        Run directory for ``evaluations.jsonl`` and ``result.json`` (None: in memory only).
    progress : ProgressBar, optional
        Advanced after every generation.
    resume : bool
        Continue the run whose ``checkpoint.json`` is in ``out`` (written at most every
        ``CHECKPOINT_INTERVAL_S`` and after the last generation); ``algorithm``,
        ``generations``, ``particles`` and ``seed`` are then the checkpoint's. The twin is
        deterministic, so the result equals the uninterrupted run's.
    namespace : str
        The table's namespace: the ``params_file`` entries of the tuner there apply.
    limits : MarginLimits
        Least stability margins. When set, both axes are measured first
        (:func:`ipso_tuner.tuning_run.build_screen`, the measurements' motion counted in the
        simulated time) and every candidate is screened by its predicted margins before it runs
        (``unsafe`` ones never run). A resumed run takes the checkpoint's limits.
    stall : StallRule
        When active, the run stops after the first generation at which it has stalled
        (``result.json``'s ``stopped_stalled_after``). A resumed run takes the checkpoint's.

    Returns
    -------
    dict
        The ``result.json`` document.

    Raises
    ------
    ValueError
        On resume, when the checkpoint is not of an offline run, or ``table`` and the
        ``settle_samples`` of ``params_file`` differ from the run's
        (:func:`objective_fingerprint`); with limits, when the axes' own gains are below
        them; nothing in ``out`` is changed then.

    """
    config = load_tuner_config(params_file, namespace)
    twin = TwinObjective(table, settle_time=config.settle_time(table.trajectory.sample_period),
                         objective=config.settings.objective, seed=seed)
    fingerprint = objective_fingerprint(table, config)
    checkpoint = TuningSession.read(out) if resume else None
    if checkpoint is not None:
        _check_resumable(checkpoint, fingerprint, out)
        limits = MarginLimits(**checkpoint.get('margin_limits', {}))
        seed = checkpoint['log']['header']['seed']
        twin.seed = seed
    objective = TwinTuningObjective(twin)
    screen, measured = None, 0
    if limits.active:
        # Before anything is written: a start below the limits leaves ``out`` untouched.
        screen, measured = run_to_end(build_screen(objective, limits, seed))
        try:
            check_start(screen, run_to_end(objective.start_gains(None)))
        except RunAborted as refusal:
            raise ValueError(str(refusal)) from None
    if checkpoint is not None:
        session = TuningSession.resume(checkpoint, out)
        # The count of circles run decides each one's measurement noise (TwinObjective).
        twin.nfev = session.log.circles_run
    else:
        session = TuningSession.new(mode=MODE, algorithm=algorithm, seed=seed,
                                    generations=generations, particles=particles,
                                    bounds=config.bounds, options=config.options,
                                    output_dir=out, state={'objective': fingerprint,
                                                           'margin_limits': limits.to_dict(),
                                                           'stall_rule': stall.to_dict()})
        # The machine time of the measurement of both axes (a resumed run has it already).
        session.simulated_samples = measured

    async def report(_record: GenerationRecord | None) -> None:
        if progress is not None:
            best = session.log.best.fitness_mm if session.log.best is not None else math.nan
            progress.update(session.log.evaluations, best)

    def ending(outcome: str, reason: str, _summary: str) -> str:
        if outcome == 'succeeded':
            return reason  # '' after the whole budget; the stall rule's stop says so
        verb = 'interrupted' if outcome == 'canceled' else 'aborted'
        return (f'{verb} after {session.log.evaluations} evaluations; continue it with '
                f'--resume {out}')

    def annotate(result: dict[str, Any]) -> None:
        result['objective'] = config.settings.objective
        result['namespace'] = namespace
        outputs.add_margins(result, table)

    policy = RunPolicy(checkpoint_interval_s=CHECKPOINT_INTERVAL_S, on_generation=report,
                       ending_message=ending, annotate=annotate, raise_errors=True)
    return run_to_end(TuningRun(session, objective, policy, screen=screen,
                                leaves_gains=False).run()).result


def run(args: argparse.Namespace) -> int:
    """Run ``xy_tune offline``; return the exit code."""
    params_file = args.params_file or default_config_path()
    table = outputs.check_params_file(params_file, args.namespace)
    config = load_tuner_config(params_file, args.namespace)
    check_bounds_against_axes(config, {'x': table.x, 'y': table.y})
    settings = config.settings
    out = args.resume or args.out or default_run_dir()
    if args.resume is None:
        outputs.check_new_run_dir(out)
    # Checked before anything starts (MarginLimits refuses a phase margin of 90 deg or more).
    limits = MarginLimits.chosen(settings, args.min_gain_margin, args.min_phase_margin)
    stall = StallRule.chosen(settings, args.stop_when_stalled, args.stall_tolerance)
    seed = settings.seed if args.seed is None else args.seed
    generations = args.generations or settings.generations
    particles = args.particles or settings.particles
    variants = [args.algorithm or settings.algorithm]
    if args.resume is not None:
        header = resume_header(args.resume)
        variants, generations, particles, seed = ([header['algorithm']], header['generations'],
                                                  header['particles'], header['seed'])
    if args.compare:
        variants.append('pso' if variants[0] == 'ipso' else 'ipso')
    results = []
    for index, variant in enumerate(variants):
        run_out = out if index == 0 else out / f'compare_{variant}'
        # The initial gains' evaluation counts, as in result.json and the online bar.
        progress = outputs.ProgressBar(generations * particles + 1)
        with outputs.StopRequest() as stop:
            progress.stop = stop
            try:
                results.append(tune(table, algorithm=variant, generations=generations,
                                    particles=particles, seed=seed, params_file=params_file,
                                    out=run_out, progress=progress,
                                    resume=args.resume is not None and index == 0,
                                    namespace=args.namespace, limits=limits, stall=stall))
            finally:
                progress.close()
        outputs.print_run_line(variant, results[-1])
    return outputs.conclude(out, results, params_file, figures=not args.no_figures)


def _evaluation_table(args: argparse.Namespace) -> TableConfig:
    if args.plant == 'default':
        table = load_table_config(default_config_path())
    elif args.plant == 'ideal':
        base = load_table_config(default_config_path())
        table = dataclasses.replace(base, x=base.x.ideal(), y=base.y.ideal())
    else:
        table = outputs.check_params_file(Path(args.plant))
    mode = args.feedforward
    table = dataclasses.replace(
        table, x=dataclasses.replace(table.x, feedforward_mode=mode),
        y=dataclasses.replace(table.y, feedforward_mode=mode),
        trajectory=dataclasses.replace(table.trajectory, radius=args.radius, feed=args.feed))
    return table


def evaluate(args: argparse.Namespace) -> int:
    """Run ``xy_tune evaluate``: one circle with fixed gains; return the exit code."""
    table = _evaluation_table(args)
    out = args.out or default_run_dir()
    outputs.check_new_run_dir(out)
    evaluation = evaluate_gains(table, args.gains)
    out.mkdir(parents=True, exist_ok=True)
    metrics = evaluation.metrics_dict()
    write_json(out / 'metrics.json', metrics)
    outputs.write_samples_csv(out / 'samples.csv', *evaluation.samples())
    if not metrics['feasible']:
        print(f'xy_tune evaluate: the axis tripped: {metrics["reason"]}')
        return 1
    margins = metrics['margins']
    print(f'fitness {metrics["fitness_mm"] * 1e3:.3f} um, max contour error '
          f'{metrics["contour_error_max_mm"] * 1e3:.3f} um at the feedback, '
          f'{metrics["table"]["contour_error_max_mm"] * 1e3:.3f} um at the table, peak '
          f'following error X {metrics["follow_error_max_mm"]["x"] * 1e3:.3f} um, Y '
          f'{metrics["follow_error_max_mm"]["y"] * 1e3:.3f} um; velocity-loop margins X '
          f'{margins["x"]["velocity_loop"]["gain_margin_db"]:.1f} dB / '
          f'{margins["x"]["velocity_loop"]["phase_margin_deg"]:.0f} deg, Y '
          f'{margins["y"]["velocity_loop"]["gain_margin_db"]:.1f} dB / '
          f'{margins["y"]["velocity_loop"]["phase_margin_deg"]:.0f} deg -> {out}')
    return 0
