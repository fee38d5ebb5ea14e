#!/usr/bin/env python3
"""
``make mutation``: mutation testing of the pure cores with mutmut (not part of CI).

Cores and their test subsets are in :data:`CORES`. For each core the script

1. lays out a copy of the workspace in ``--workdir`` (default ``/tmp/xy-mutation/<core>``):
   the three Python packages flattened to ``src/<package>/`` and ``test/``, from ``git HEAD``
   by default (with the working tree's ``test/test_*_mutants.py`` and :data:`OWN_TESTS` laid
   over it), or all from the working tree with ``--src worktree``; and ``config/`` and
   ``pytest.ini``; mutmut then copies that into its own ``mutants/`` directory and mutates the
   copy, so ``src/`` of the repository is never touched;
2. checks that the copy, not the colcon install (whose symlinks point at this repository's
   ``src/``), is what the tests import;
3. runs ``mutmut run`` on the core's file(s) with the core's test subset, one or two worker
   processes (``--max-children``);
4. reads mutmut's result of every mutant, describes every survivor (``file:line``, function,
   the line before and after the mutation) and matches it against :data:`EQUIVALENT`.

mutmut skips decorated functions, so it never mutates the axis model's numba kernels
(``_step_kernel``, ``_friction``, ``_quantize``, ``@numba.njit(cache=True)``). The script
generates their mutants with mutmut's own mutation operators, tests a seeded random sample of
``--kernel-sample`` of them (each needs a fresh numba compile: a fresh ``NUMBA_CACHE_DIR`` per
mutant) and reports them as a separate row.

With ``--baseline results.json`` (the ``results.json`` of an earlier run, in the work
directory) the report gives the earlier kill rates too and, for every mutant that survived then
and is killed now, the test that kills it now (found by running the test subset with that
mutant active). The report is printed and written to ``docs/mutation.md`` (``--doc``).

Cores may run in separate processes (``--workdir`` each, ``--doc ''``); ``--report-from
A/results.json B/results.json ...`` then writes one report of them (a core from the first file
that has it, the equivalent survivors counted with :data:`EQUIVALENT` as it is then).

Usage: ``python scripts/mutation.py [--cores optimizer,session,...] [--max-children N]
[--kernel-sample K] [--baseline FILE] [--src head|worktree] [--doc PATH]``.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import datetime
import difflib
import fnmatch
import io
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tarfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
REV = ['HEAD']
"""The commit whose sources and tests are mutated with ``--src head`` (``--rev``)."""
PACKAGES = ['ipso_tuner', 'contour_eval', 'servo_axis_sim']
"""The workspace's Python packages (``src/<name>/<name>/__init__.py``); completed at start."""


def _find_packages(source: str) -> list[str]:
    if source == 'worktree':
        return sorted(p.parent.parent.name for p in (ROOT / 'src').glob('*/*/__init__.py')
                      if p.parent.name == p.parent.parent.name)
    listing = subprocess.run(['git', 'ls-tree', '-r', '--name-only', REV[0], 'src'], cwd=ROOT,
                             check=True, capture_output=True, text=True).stdout.split()
    return sorted(path.split('/')[1] for path in listing
                  if re.fullmatch(r'src/(\w+)/\1/__init__\.py', path))


# test_frequency_response: the simulator's excitation and drive-rate record paths (the drive's
# measurement function) are exercised there.
AXIS_TESTS = ('test/test_axis_model.py', 'test/test_physics_reference.py',
              'test/test_calibration.py', 'test/test_frequency_response.py',
              'test/test_plant_discretization.py', 'test/test_axis_model_mutants.py')
# test_5 is a whole offline tuning (8 s); the other calibration targets take 0.1 s each.
AXIS_DESELECT = ('test/test_calibration.py::'
                 'test_5_a_full_offline_tuning_cuts_the_contour_error_at_feedback_and_table',)
KERNELS = ('_step_kernel', '_friction', '_quantize')
STATUS_KILLED = ('killed', 'timeout', 'segfault')
# Test files this mutation work extends; with --src head they are taken from the working tree.
OWN_TESTS = ('test/test_swarm_update.py', 'test/test_metrics_reference.py',
             'test/test_physics_reference.py', 'test/test_twin.py',
             'test/test_plant_discretization.py')


@dataclasses.dataclass(frozen=True)
class Core:
    """One core under mutation: its files, the functions counted, and its test subset."""

    package: str
    files: tuple[str, ...]
    tests: tuple[str, ...]
    patterns: tuple[str, ...] = ()
    deselect: tuple[str, ...] = ()
    keyword: str = ''
    sample: int = 0
    """Test a seeded random sample of this many of the core's mutants (0: all of them)."""
    test_timeout: int = 0
    """pytest-timeout's limit per test [s] (0: none): a mutant that makes a live-node test wait
    for an answer that never comes fails there instead of hanging until mutmut's timeout."""
    fresh_process_verdicts: bool = False
    """Run each mutant mutmut reports as a timeout or a crash again in a fresh process of its
    own and take that verdict. mutmut forks every mutant's tests from its own process, which
    has run the tests once for its statistics: a child forked after rclpy's middleware started
    there inherits its state without its threads, and its live-node tests spin in DDS until
    mutmut's timeout or abort (SIGABRT) in it (every ``apply_run`` mutant ended so, also those
    whose tests fail at once when run alone, and 8 of 11 aborted mutants passed every test in a
    process of their own; mutmut's fork server fails its clean run). A low
    ``timeout_multiplier`` lets mutmut give up on such a child early."""

    def path(self, name: str) -> str:
        """Return a file of the core relative to the copy: ``package/file`` names its package."""
        return f'src/{name}' if '/' in name else f'src/{self.package}/{name}'


CORES = {
    'optimizer': Core('ipso_tuner', ('swarm.py', 'swarm_state.py'),
                      ('test/test_swarm.py', 'test/test_swarm_update.py',
                       'test/test_swarm_mutants.py')),
    # The session: TuningSession, the run log, the one tuning driver and the offline twin's
    # use of it (tune() and the helpers only it calls), not the command-line glue (run,
    # evaluate).
    'session': Core('ipso_tuner', ('session.py', 'run_log.py', 'tuning_run.py',
                                   'xy_tune/offline_run.py'),
                    ('test/test_session_mutants.py', 'test/test_tuning_run.py',
                     'test/test_run_record_files.py', 'test/test_twin.py',
                     'test/test_run_directory.py', 'test/test_reliability_resume.py',
                     'test/test_safe_tuning.py'),
                    patterns=('ipso_tuner.session.*', 'ipso_tuner.run_log.*',
                              'ipso_tuner.tuning_run.*', 'xy_tune.offline_run.x_tune__*',
                              'xy_tune.offline_run.x__check_resumable__*',
                              'xy_tune.offline_run.x_objective_fingerprint__*',
                              'xy_tune.offline_run.x__flat__*'),
                    # No subprocess runs of the installed xy_tune (they import the repository's
                    # src/, not the mutants) and never a ROS node.
                    keyword=('not online and not sigkill and not killed_mid_generation'
                             ' and not terminated_offline_run'),
                    # Its tests run tunings (about 5 s per surviving mutant): a sample.
                    sample=300),
    'metrics': Core('contour_eval', ('metrics.py',),
                    ('test/test_metrics.py', 'test/test_metrics_reference.py',
                     'test/test_metrics_mutants.py')),
    'assembler': Core('contour_eval', ('window_assembler.py',),
                      ('test/test_window_assembler.py', 'test/test_window_assembler_mutants.py')),
    'axis_model': Core('servo_axis_sim', ('axis_model.py',), AXIS_TESTS, deselect=AXIS_DESELECT),
    # The cores added since the first rounds (issue 27): the linearized loops and their margin
    # selection, the drive's measurement, the margin screen, the params-file rules, the tuned
    # params and `xy_tune apply` (against live axis nodes in the test's own rclpy context).
    # Their tests simulate and measure (seconds per mutant): a seeded sample of each.
    'loop_margins': Core('servo_model', ('loop_margins.py', 'servo_axis_sim/model_margins.py'),
                         ('test/test_loop_margins.py', 'test/test_plant_discretization.py',
                          'test/test_margin_screen.py', 'test/test_loop_margin_selection.py'),
                         sample=150),
    # The measurement's own tests: a mutant that lengthens the measurement times out in the
    # slower node and twin tests (a third of them did), which only costs time.
    'frequency_response': Core('servo_model',
                               ('measurement.py', 'servo_axis_sim/frequency_response.py'),
                               ('test/test_frequency_response.py',), sample=80),
    'margin_screen': Core('ipso_tuner', ('margin_screen.py',), ('test/test_margin_screen.py',),
                          sample=100),
    'params_file': Core('xy_tune_common', ('params_file.py',),
                        ('test/test_params_file.py', 'test/test_params_file_live.py'),
                        sample=100, test_timeout=15, fresh_process_verdicts=True),
    'tuned_params': Core('xy_tune', ('tuned_params.py', 'apply_run.py'),
                         ('test/test_tuned_params.py', 'test/test_apply_run.py',
                          'test/test_apply_live.py'), sample=100, test_timeout=15,
                         fresh_process_verdicts=True),
}
TARGETS = {'optimizer': 0.9, 'session': 0.9, 'metrics': 0.9, 'assembler': 0.9,
           'axis_model': 0.8, 'axis_kernel': 0.8, 'loop_margins': 0.9,
           'frequency_response': 0.9, 'margin_screen': 0.9, 'params_file': 0.9,
           'tuned_params': 0.9}

# Surviving mutants that cannot be killed because they do not change behaviour. Key: (file
# relative to src/, function, original line, mutated line), the lines stripped; value: why.
_INT64_DEFAULT = ('numpy gives an int64 array for these int arguments without the dtype too '
                  '(Linux, 64-bit).')
_TAKE_AXIS = 'numpy 2.x `take_along_axis` defaults to `axis=-1`, the axis given.'
_SEED_OVERWRITTEN = ('the seed of the bit generator is overwritten by the stored state on the '
                     'next line; only which seed is drawn first differs.')
_TO_JSON = ('the values go through `_finite_or_none`, which returns `float(value)` or None '
            'whatever the array dtype was.')
_FITNESS_TELL = ('`tell` converts the fitness with `np.asarray(..., dtype=float)` itself, so '
                 'ints, None and numeric strings end up the same.')
_UNIT_LOW = ('positions are in [0, 1] (the initial draw and the clip after every move), so '
             '`low + u * (high - low)` is never below `low` in floating point: adding a '
             'non-negative product cannot round below the first operand.')
_REVISION = '`astype(None)` converts to float64, the same as `astype(float)`.'


EQUIVALENT: dict[tuple[str, str, str, str], str] = {}


def _equivalent(file: str, function: str, pairs: Sequence[tuple[str, str]], why: str) -> None:
    for before, after in pairs:
        EQUIVALENT[(file, function, before, after)] = why


_LOOPS = 'servo_model/loop_margins.py'
_MODEL_LOOPS = 'servo_axis_sim/model_margins.py'
_FLOAT_INPUT = ('the gains and frequencies come in as floats, or as ints that numpy promotes to '
                'float64 in the first arithmetic with the complex and float arrays: the same '
                'values.')
_equivalent(_LOOPS, 'loop_margins_batch', [
    ('rows = np.atleast_2d(np.asarray(gains, dtype=np.float64))',
     'rows = np.atleast_2d(np.asarray(gains, dtype=None))')], _FLOAT_INPUT)
_equivalent(_LOOPS, 'loop_margins', [
    ('values = np.asarray(gains, dtype=np.float64)', 'values = np.asarray(gains, dtype=None)')],
    _FLOAT_INPUT)
_equivalent(_LOOPS, 'velocity_loop_cliff', [
    ('found = [open_loop_margin(plant.frequency_hz, row, row) for row in loops.velocity_open]',
     'found = [open_loop_margin(plant.frequency_hz, row) for row in loops.velocity_open]'),
    ('found = [open_loop_margin(plant.frequency_hz, row, row) for row in loops.velocity_open]',
     'found = [open_loop_margin(plant.frequency_hz, row, ) for row in loops.velocity_open]')],
    'the third argument is only the closed loop the bandwidth is read from; the cliff reads '
    'the gain and phase margins alone.')
_equivalent(_LOOPS, 'open_loop_margin', [
    ('and not (index.size and index[-1] == open_loop.size - 2):',
     'and not (index.size and index[-1] == open_loop.size + 2):')],
    'the guard keeps a crossing found between the last two points from being counted again '
    'at the last point; counted twice, the two candidates are the same crossing, whose '
    'interpolated magnitude equals |L| at the last point to within the 1e-9 rad the phase '
    'may miss -180 deg by there: the smallest is the same gain margin.')
_equivalent(_LOOPS, 'velocity_loop_cliff', [
    ('return float(optimize.brentq(lambda k: float(margins(k)[0, 0]), float(scan[high - 1]),',
     'return float(optimize.brentq(lambda k: float(margins(k)[0, 0]), float(scan[high - 2]),')],
    'a wider bracket one scan point lower holds the same single sign change (the margins are '
    'positive from the first stable scan point up to it), which Brent\'s method refines to '
    'the same root within `rtol`.')
_equivalent(_LOOPS, 'velocity_loop_cliff', [
    ('stable = np.flatnonzero((scanned[:, 0] > 0.0) & (scanned[:, 1] > 0.0))',
     'stable = np.flatnonzero((scanned[:, 0] > 0.0) | (scanned[:, 1] > 0.0))'),
    ('stable = np.flatnonzero((scanned[:, 0] > 0.0) & (scanned[:, 1] > 0.0))',
     'stable = np.flatnonzero((scanned[:, 0] > 1.0) & (scanned[:, 1] > 0.0))')],
    'the first stable scan point only starts the search for the upper sign change of the gain '
    'margin: on the shipped loops the margins are both positive, by far more than 1 dB, from '
    'the scan\'s lowest kvp up to the point before the cliff, so the same bracket is found '
    '(an equivalent of these loops, like the scan points above, not of every loop).')
_equivalent(_MODEL_LOOPS, '_transfer', [('n = a.shape[0]', 'n = a.shape[1]')],
            'A is square (the plant states by the plant states).')
_equivalent(_LOOPS, 'loop_responses', [
    ('values = np.asarray(gains, dtype=np.float64)', 'values = np.asarray(gains, )')],
    _FLOAT_INPUT)
_equivalent(_MODEL_LOOPS, 'model_plant_response', [
    ('else np.asarray(frequency_hz, dtype=np.float64)',
     'else np.asarray(frequency_hz, dtype=None)')], _FLOAT_INPUT)
_equivalent(_MODEL_LOOPS, 'closed_loop_state_space', [
    ('integral_next[integ] += 1.0', 'integral_next[integ] = 1.0')],
    'the velocity error does not depend on the integral state: `error[integ]` is 0, so the '
    'entry is 1.0 either way.')
_equivalent(_LOOPS, 'open_loop_margin', [
    ('above = log_mag > 0.0', 'above = log_mag >= 0.0')],
    'differs only where |L| is exactly 1 at a grid point (log 0.0 to the last bit); a crossing '
    'there is found between the same two points either way.')
_equivalent(_LOOPS, 'velocity_loop_cliff', [
    ('scan = np.geomspace(bracket[0], bracket[1], scan_points)',
     'scan = np.geomspace(bracket[0], bracket[1], )'),
    ('stable = np.flatnonzero((scanned[:, 0] > 0.0) & (scanned[:, 1] > 0.0))',
     'stable = np.flatnonzero((scanned[:, 0] > 0.0) & (scanned[:, 1] >= 0.0))'),
    ('negative = first + np.flatnonzero(~(scanned[first:, 0] > 0.0))',
     'negative = first + np.flatnonzero(~(scanned[first:, 0] >= 0.0))')],
    'the scan only brackets the sign change that Brent\'s method then refines to `rtol`: '
    'numpy\'s default 50 scan points bracket the same one on these loops, and a margin of '
    'exactly 0.0 on a scan point does not occur.')
_equivalent(_LOOPS, 'velocity_loop_cliff', [
    ('return float(optimize.brentq(lambda k: float(margins(k)[0, 0]), float(scan[high - 1]),',
     'return float(optimize.brentq(lambda k: float(margins(k)[0, 1]), float(scan[high - 1]),')],
    'at the stability limit the gain and the phase crossover coincide (L = -1): the gain and '
    'the phase margin change sign at the same kvp, and Brent\'s method finds it on either.')
_KERNEL = 'servo_axis_sim/axis_model.py'
_equivalent(_KERNEL, '_step_kernel', [('trip[b] = -1', 'trip[b] = -2')],
            'a negative trip code only marks an axis tripped in an earlier sample: every later '
            'test of it is `== 0`, `!= 0`, `>= 0` or `> 0`, the same for -1 and -2.')
_equivalent(_KERNEL, '_step_kernel', [
    ('elif abs(state[b, _OMEGA]) * rg_mm > const[_C_MAX_V]:',
     'elif abs(state[b, _OMEGA]) * rg_mm >= const[_C_MAX_V]:')],
    'differs only where the speed equals the overspeed limit to the last bit, which a '
    'simulated float speed does not hit.')
_AXIS = 'servo_axis_sim/axis_model.py'
_equivalent(_AXIS, 'discrete_plant', [
    ('a[filtered], b[filtered], friction[filtered] = 0.0, 1.0, 0.0',
     'a[filtered], b[filtered], friction[filtered] = 0.0, 2.0, 0.0'),
    ('a[filtered], b[filtered], friction[filtered] = 0.0, 1.0, 0.0',
     'a[filtered], b[filtered], friction[filtered] = 0.0, 1.0, 1.0')],
    'with the torque filter off nothing reads its state: `continuous_plant` passes the input '
    'straight on (the column of A of the filter state is zero, and with the current loop '
    'off too the current state, a copy of it, is read by nothing either); the outputs are '
    'the position, velocity and table states.')
_equivalent(_AXIS, 'continuous_plant', [
    ('friction[table_v] = rg * friction[omega]', 'friction[table_v] = rg / friction[omega]')],
    'on the rigid axis the kernel sets the table state from the motor state after every '
    'step (`table_x = rg theta`, `table_v = rg omega`) and its implicit friction solve reads '
    'the motor row only: the table row of the friction input is never used.')
_equivalent('ipso_tuner/tuning_run.py', '_after_generation', [
    ('time.monotonic() - self._last_checkpoint >= self.policy.checkpoint_interval_s',
     'time.monotonic() - self._last_checkpoint > self.policy.checkpoint_interval_s')],
    'differs only where the time since the last checkpoint equals the interval to the '
    'nanosecond of `time.monotonic`: with an interval of 0 two readings a generation apart '
    'are never equal.')
_equivalent('xy_tune/offline_run.py', 'tune', [
    ('leaves_gains=False).run()).result', 'leaves_gains=None).run()).result')],
    'the driver tests `leaves_gains` for truth only: None is False.')
_SCREEN = 'ipso_tuner/margin_screen.py'
_equivalent(_SCREEN, 'predict', [
    ('rows = np.atleast_2d(np.asarray(candidates, dtype=np.float64))',
     'rows = np.atleast_2d(np.asarray(candidates, dtype=None))'),
    ('rows = np.atleast_2d(np.asarray(candidates, dtype=np.float64))',
     'rows = np.atleast_2d(np.asarray(candidates, ))')], _FLOAT_INPUT)
_equivalent(_SCREEN, 'start_refusal', [
    ('reason = self.screen(np.asarray(gains, dtype=np.float64)[None]).reasons[0]',
     'reason = self.screen(np.asarray(gains, )[None]).reasons[0]')], _FLOAT_INPUT)
_equivalent(_SCREEN, 'screen', [
    ("return ScreenResult(safe=np.array([not v for v in violations], dtype=bool),",
     "return ScreenResult(safe=np.array([not v for v in violations], dtype=None),")],
    'a list of Python bools gives a bool array without the dtype too.')
_equivalent(_SCREEN, 'chosen', [
    ('reason = check_value(name, specs[name][1], value, 0.0)',
     'reason = check_value(name, specs[name][1], value, None)')],
    '`check_value` looks at its `expected` argument only to pick the checks of a bool, a '
    'string or an array parameter; with 0.0 or None both limits get the numeric range check.')
_MEASURE = 'servo_model/measurement.py'
_equivalent(_MEASURE, 'estimate_plant_response', [
    ('r = np.asarray(excitation, dtype=np.float64)', 'r = np.asarray(excitation, )')],
    _FLOAT_INPUT)
_equivalent(_MEASURE, 'estimate_plant_response', [
    ('else np.asarray(kept_periods, dtype=np.int64)', 'else np.asarray(kept_periods, )')],
    _INT64_DEFAULT)
_SWARM = 'ipso_tuner/swarm.py'
_SWARM_STATE = 'ipso_tuner/swarm_state.py'
_equivalent(_SWARM_STATE, '_array_to_json', [
    ('return _nested_finite_or_none(np.asarray(values, dtype=float).tolist())',
     'return _nested_finite_or_none(np.asarray(values, dtype=None).tolist())'),
    ('return _nested_finite_or_none(np.asarray(values, dtype=float).tolist())',
     'return _nested_finite_or_none(np.asarray(values, ).tolist())')], _TO_JSON)
_equivalent(_SWARM, 'minimize', [
    ('fitness = np.asarray(fun(candidates), dtype=float)',
     'fitness = np.asarray(fun(candidates), dtype=None)'),
    ('fitness = np.asarray(fun(candidates), dtype=float)',
     'fitness = np.asarray(fun(candidates), )'),
    ('fitness = np.array([fun(x) for x in candidates], dtype=float)',
     'fitness = np.array([fun(x) for x in candidates], dtype=None)'),
    ('fitness = np.array([fun(x) for x in candidates], dtype=float)',
     'fitness = np.array([fun(x) for x in candidates], )')], _FITNESS_TELL)
_equivalent(_SWARM, '_to_real', [
    ('return np.clip(low + u * (high - low), low, high)',
     'return np.clip(low + u * (high - low), None, high)')], _UNIT_LOW)
_equivalent(_SWARM, 'from_state', [
    ("bit_generator = getattr(np.random, state.rng_state['bit_generator'])(0)",
     "bit_generator = getattr(np.random, state.rng_state['bit_generator'])(None)"),
    ("bit_generator = getattr(np.random, state.rng_state['bit_generator'])(0)",
     "bit_generator = getattr(np.random, state.rng_state['bit_generator'])(1)")],
    _SEED_OVERWRITTEN)
_FLOAT_STATE = ('`SwarmState` holds float arrays (`state()` copies the solver\'s, '
                '`solver_from_json` converts the JSON with dtype=float), so the conversion in '
                '`from_state` gives the same float64 array with or without the dtype.')
_equivalent(_SWARM, 'from_state', [
    (f"solver.{name} = np.array(state.{field}, dtype=float)",
     f"solver.{name} = np.array(state.{field}, {mutated}")
    for name, field in (('_pbest_u', 'personal_best_positions'),
                        ('_pbest_f', 'personal_best_fitness'),
                        ('_gbest_u', 'global_best_position'))
    for mutated in ('dtype=None)', ')')], _FLOAT_STATE)
_equivalent(_SWARM_STATE, 'solver_from_json', [
    ("particles=data['particles'], bounds=np.array(data['bounds'], dtype=float),",
     f"particles=data['particles'], bounds=np.array(data['bounds'], {mutated}")
    for mutated in ('dtype=None),', '),')],
    '`_configure` converts the bounds with `check_bounds` (dtype=float) itself.')
_POSITIONS_READ = (
    'the positions and velocities are only read (the first move replaces both with float '
    'arrays, `_to_real` and `solver_to_json` give the same numbers for ints); the personal best '
    'positions, which are written into, are checked (test_swarm_mutants.py).')
_equivalent(_SWARM_STATE, 'solver_from_json', [
    (f"{field}=np.array(data['{field}'], dtype=float),",
     f"{field}=np.array(data['{field}'], {mutated}")
    for field in ('positions', 'velocities') for mutated in ('dtype=None),', '),')],
    _POSITIONS_READ)
_equivalent(_SWARM_STATE, 'solver_from_json', [
    ("personal_best_positions=np.array(data['personal_best_positions'], dtype=float),",
     f"personal_best_positions=np.array(data['personal_best_positions'], {mutated}")
    for mutated in ('dtype=None),', '),')],
    '`SwarmOptimizer.from_state` converts the personal best positions with dtype=float '
    'again (it takes any SwarmState), so ints from the JSON become floats there.')
_equivalent(_SWARM, 'from_state', [
    ("solver._u = np.array(state.positions, dtype=float)",
     "solver._u = np.array(state.positions, dtype=None)"),
    ("solver._u = np.array(state.positions, dtype=float)",
     "solver._u = np.array(state.positions, )"),
    ("solver._v = np.array(state.velocities, dtype=float)",
     "solver._v = np.array(state.velocities, dtype=None)"),
    ("solver._v = np.array(state.velocities, dtype=float)",
     "solver._v = np.array(state.velocities, )")], _POSITIONS_READ)
_equivalent(_SWARM_STATE, '_array_from_json', [
    ('return np.array(_nested_none_to(values, missing), dtype=float)',
     'return np.array(_nested_none_to(values, missing), dtype=None)'),
    ('return np.array(_nested_none_to(values, missing), dtype=float)',
     'return np.array(_nested_none_to(values, missing), )')],
    '`_nested_none_to` already turns every leaf into `float(value)` or `missing`.')

_equivalent('ipso_tuner/session.py', 'tell', [
    ('record = self.solver.tell([e.fitness_mm if e.ok else math.nan for e in evaluations])',
     'record = self.solver.tell([e.fitness_mm if e.ok else None for e in evaluations])')],
    _FITNESS_TELL)

_RUN_LOG = 'ipso_tuner/run_log.py'
_CASE = 'codec names are case-insensitive: `UTF-8` is `utf-8`.'
_ASCII = ('the text written is `json.dumps` output with its default `ensure_ascii=True`, '
          'pure ASCII, which every locale encoding writes the same.')
_NO_NAN = ('no non-finite number reaches `json.dumps` here: `_json_number`, '
           '`Evaluation.to_dict` and `_flat` turn them into None or their repr first, and the '
           'gains are candidates inside the finite search box.')
_equivalent(_RUN_LOG, '_write_atomically', [
    ("with open(tmp, 'w', encoding='utf-8') as stream:",
     "with open(tmp, 'w', encoding='UTF-8') as stream:")], _CASE)
_equivalent(_RUN_LOG, 'read_checkpoint', [
    ("document = json.loads(path.read_text(encoding='utf-8'))",
     "document = json.loads(path.read_text(encoding='UTF-8'))")], _CASE)
_equivalent(_RUN_LOG, 'restore', [
    ("log._jsonl = open(path, 'a', encoding='utf-8')",
     "log._jsonl = open(path, 'a', encoding='UTF-8')")], _CASE)
_equivalent(_RUN_LOG, '_write_atomically', [
    ("with open(tmp, 'w', encoding='utf-8') as stream:",
     "with open(tmp, 'w', encoding=None) as stream:")], _ASCII)
_equivalent(_RUN_LOG, 'read_checkpoint', [
    ("document = json.loads(path.read_text(encoding='utf-8'))",
     "document = json.loads(path.read_text(encoding=None))")], _ASCII)
_NAN_FALSY = ('`json.dumps` tests `allow_nan` for truth: `None` refuses a non-finite number as '
              '`False` does.')
_equivalent(_RUN_LOG, 'write_checkpoint', [
    ('_write_atomically(path, json.dumps(document, allow_nan=False))',
     '_write_atomically(path, json.dumps(document, allow_nan=None))')], _NAN_FALSY)
_equivalent(_RUN_LOG, 'write_result', [
    ("_write_atomically(path, json.dumps(document, indent=2, allow_nan=False) + '\\n')",
     "_write_atomically(path, json.dumps(document, indent=2, allow_nan=None) + '\\n')")],
    _NAN_FALSY)
_equivalent(_RUN_LOG, 'read_result', [
    ("launch = json.loads(launch_path.read_text(encoding='utf-8'))",
     "launch = json.loads(launch_path.read_text(encoding='UTF-8'))")], _CASE)
_equivalent(_RUN_LOG, 'read_result', [
    ("launch = json.loads(launch_path.read_text(encoding='utf-8'))",
     "launch = json.loads(launch_path.read_text(encoding=None))")], _ASCII)
_equivalent(_RUN_LOG, '_write_atomically', [
    ("with open(tmp, 'w', encoding='utf-8') as stream:",
     "with open(tmp, 'w', ) as stream:")], _ASCII)
_equivalent(_RUN_LOG, 'write_json', [
    ("_write_atomically(path, json.dumps(_strict(data), indent=2, allow_nan=False) + '\\n')",
     "_write_atomically(path, json.dumps(_strict(data), indent=2, allow_nan=True) + '\\n')"),
    ("_write_atomically(path, json.dumps(_strict(data), indent=2, allow_nan=False) + '\\n')",
     "_write_atomically(path, json.dumps(_strict(data), indent=2, allow_nan=None) + '\\n')")],
    '`_strict` has turned every NaN and inf into None before `json.dumps`: no non-finite '
    'number is left for `allow_nan` to refuse.')
_equivalent(_RUN_LOG, 'write_params_file', [
    ("comment = ''.join(f'# {line}\\n' for line in textwrap.wrap(header, 96)) if header else ''",
     "comment = ''.join(f'# {line}\\n' for line in textwrap.wrap(header, 96)) if (header) or "
     "True else ''")],
    'an empty header wraps to no line at all: the comment is empty either way.')
_equivalent(_RUN_LOG, '_json_margin', [
    ("return 'inf' if value > 0 else '-inf'", "return 'inf' if value >= 0 else '-inf'"),
    ("return 'inf' if value > 0 else '-inf'", "return 'inf' if value > 1 else '-inf'")],
    'only an infinite value reaches this line (the `isinf` above): +inf is above 0 and 1, '
    '-inf below both.')
_equivalent(_RUN_LOG, 'restore', [
    ("log._jsonl = open(path, 'a', encoding='utf-8')",
     "log._jsonl = open(path, 'a', encoding=None)")], _ASCII)
_equivalent(_RUN_LOG, '__init__', [
    ("self._jsonl = open(self._output_dir / 'evaluations.jsonl', 'x', encoding='utf-8')",
     "self._jsonl = open(self._output_dir / 'evaluations.jsonl', 'x', encoding=None)"),
    ("self._jsonl = open(self._output_dir / 'evaluations.jsonl', 'x', encoding='utf-8')",
     "self._jsonl = open(self._output_dir / 'evaluations.jsonl', 'x', )")], _ASCII)
_equivalent(_RUN_LOG, '_write_atomically', [
    ("tmp = path.with_name(path.name + '.tmp')", "tmp = path.with_name(path.name + '.TMP')")],
    'only the name of the temporary file, which `os.replace` renames to the target at once.')
_equivalent(_RUN_LOG, 'gains_to_dict', [
    ('values = np.asarray(vector, dtype=float).reshape(len(AXES), len(GAIN_NAMES))',
     'values = np.asarray(vector, ).reshape(len(AXES), len(GAIN_NAMES))')],
    'every value is converted by `float(values[a, g])` on the next line.')
_equivalent(_RUN_LOG, 'add', [
    ("self._jsonl.write(json.dumps(evaluation.to_dict(), allow_nan=False) + '\\n')",
     "self._jsonl.write(json.dumps(evaluation.to_dict(), ) + '\\n')")], _NO_NAN)
_equivalent(_RUN_LOG, 'write_result', [
    ('_write_atomically(path, json.dumps(self.result(**kwargs), indent=2, allow_nan=False)',
     '_write_atomically(path, json.dumps(self.result(**kwargs), indent=2, allow_nan=None)'),
    ('_write_atomically(path, json.dumps(self.result(**kwargs), indent=2, allow_nan=False)',
     '_write_atomically(path, json.dumps(self.result(**kwargs), indent=2, allow_nan=True)'),
    ('_write_atomically(path, json.dumps(self.result(**kwargs), indent=2, allow_nan=False)',
     '_write_atomically(path, json.dumps(self.result(**kwargs), indent=2, )')],
    _NO_NAN)
_equivalent(_RUN_LOG, 'restore', [
    ("_write_atomically(path, ''.join(json.dumps(e.to_dict(), allow_nan=False) + '\\n'",
     "_write_atomically(path, ''.join(json.dumps(e.to_dict(), ) + '\\n'"),
    ("_write_atomically(path, ''.join(json.dumps(e.to_dict(), allow_nan=False) + '\\n'",
     "_write_atomically(path, ''.join(json.dumps(e.to_dict(), allow_nan=True) + '\\n'")],
    _NO_NAN)
_equivalent('xy_tune/offline_run.py', 'objective_fingerprint', [
    ("text = json.dumps(settings, sort_keys=True, separators=(',', ':'), allow_nan=False)",
     "text = json.dumps(settings, sort_keys=True, separators=(',', ':'), allow_nan=None)"),
    ("text = json.dumps(settings, sort_keys=True, separators=(',', ':'), allow_nan=False)",
     "text = json.dumps(settings, sort_keys=True, separators=(',', ':'), )"),
    ("text = json.dumps(settings, sort_keys=True, separators=(',', ':'), allow_nan=False)",
     "text = json.dumps(settings, sort_keys=True, separators=(',', ':'), allow_nan=True)")],
    _NO_NAN)
_equivalent('xy_tune/offline_run.py', 'objective_fingerprint', [
    ("return {'sha256': hashlib.sha256(text.encode('utf-8')).hexdigest(), 'settings': settings}",
     "return {'sha256': hashlib.sha256(text.encode('UTF-8')).hexdigest(), 'settings': settings}")],
    _CASE)
_equivalent('xy_tune/offline_run.py', 'objective_fingerprint', [
    ("settings = {**_flat('', dataclasses.asdict(table)),",
     "settings = {**_flat(None, dataclasses.asdict(table)),")],
    '`_flat` only tests the prefix for truth at the top, where `dataclasses.asdict` gives a '
    'mapping: None and \'\' are both false, so the names are the same.')

_equivalent('servo_axis_sim/axis_model.py', 'paper_transfer_function', [
    ("numerator = np.trim_zeros([kaf, kvf * kvp, kvi * kvf + kvp * kpp, kpp * kvi], 'f')",
     "numerator = np.trim_zeros([kaf, kvf * kvp, kvi * kvf + kvp * kpp, kpp * kvi], 'F')")],
    '`numpy.trim_zeros` reads its `trim` argument case-insensitively.')

_METRICS = 'contour_eval/metrics.py'
_equivalent(_METRICS, 'evaluate_contour', [
    ('worst_angle = np.arctan2(np.take_along_axis(y_fb, worst, axis=-1) - center[1],',
     'worst_angle = np.arctan2(np.take_along_axis(y_fb, worst, ) - center[1],'),
    ('np.take_along_axis(x_fb, worst, axis=-1) - center[0])[..., 0]',
     'np.take_along_axis(x_fb, worst, ) - center[0])[..., 0]')], _TAKE_AXIS)

_ASSEMBLER = 'contour_eval/window_assembler.py'
for _function, _line in (
        ('_evaluate', 'dtype=np.int64)'),
        ('request_progress', 'dtype=np.int64)'),
        ('_place', 'seqs = np.arange(start, limit + 1, dtype=np.int64)'),
        ('_try_finish', 'seqs = np.arange(window.first_seq, last_seq + 1, dtype=np.int64)'),
        ('write', 'seqs = np.arange(first_seq + skip, first_seq + count, dtype=np.int64)'),
        ('__init__', 'self.seq = np.full(capacity, -1, dtype=np.int64)')):
    _equivalent(_ASSEMBLER, _function, [(_line, _line.replace('dtype=np.int64', 'dtype=None')),
                                        (_line, _line.replace('dtype=np.int64', ''))],
                _INT64_DEFAULT)
_equivalent(_ASSEMBLER, '_evaluate', [
    ("+ [ring.take('revision', held).astype(float)])",
     "+ [ring.take('revision', held).astype(None)])")], _REVISION)
_equivalent(_ASSEMBLER, '_place', [
    ('if limit < start:', 'if limit <= start:'),
    ('seqs = np.arange(start, limit + 1, dtype=np.int64)',
     'seqs = np.arange(start, limit - 1, dtype=np.int64)'),
    ('seqs = np.arange(start, limit + 1, dtype=np.int64)',
     'seqs = np.arange(start, limit + 2, dtype=np.int64)')],
    'the search range only shrinks or grows at its newest end (limit + 1 is never present '
    'on both axes, so it is never a match): a match in the last samples is found at the '
    'next block instead, at the same sample, before any of the window\'s samples can be '
    'evaluated (the window needs samples_per_period more samples).')


_equivalent(_ASSEMBLER, '__init__', [
    ('self._periodic_reported = False  # in this run',
     'self._periodic_reported = None  # in this run'),
    ('self._periodic_reported = False  # in this run',
     'self._periodic_reported = True  # in this run')],
    '`_start_run`, which every first setpoint block goes through, sets it to False before '
    'anything reads it (`sample_demand` returns before it while there is no geometry).')
_equivalent(_ASSEMBLER, '_place', [
    ('assert window.requested_gains is not None and self._geometry is not None',
     'assert window.requested_gains is not None or self._geometry is not None'),
    ('start = max(window.search_from, oldest_held, self._geometry.period_start(1))',
     'start = max(window.search_from, self._geometry.period_start(1))')],
    'an assertion that holds either way (only requested windows are placed, with a geometry); '
    'and the samples below `oldest_held` have left the rings: `present` is false on both axes '
    'and they lie more than `lateness_samples` below the newest, so they are neither a match '
    'nor undecided, and searching them too finds nothing.')
_equivalent(_ASSEMBLER, 'sample_demand', [
    ('PERIODIC_WINDOW_ID, self._geometry.period_start(self._next_period)))',
     'None, self._geometry.period_start(self._next_period)))')],
    'the stand-in window is only read for its `first_seq` (the loop over the windows reads no '
    '`window_id`).')
_equivalent(_ASSEMBLER, '__init__', [
    ('self._newest_seen = -1', 'self._newest_seen = -2')],
    'a request made before any sample has `requested_after` below the run\'s first sample - 1 '
    'either way, and `_start_run` sets it to that first sample - 1 before anything reads it.')
_equivalent(_ASSEMBLER, '_start_run', [
    ('if window.requested_after < first_seq - 1:', 'if window.requested_after <= first_seq - 1:')],
    'at equality the assignment writes the values the window already holds (`search_from` is '
    '`requested_after + 1`).')
_equivalent(_ASSEMBLER, '_block_arrays', [
    ('converted = tuple(np.asarray(a, dtype=float) for a in arrays)',
     'converted = tuple(np.asarray(a, dtype=None) for a in arrays)'),
    ('converted = tuple(np.asarray(a, dtype=float) for a in arrays)',
     'converted = tuple(np.asarray(a, ) for a in arrays)')],
    'every block array is only written into a float column of a ring (`x`, `y`, `position`, '
    '`table`), which converts ints and bools to the same floats; a string that is no number '
    'is refused by that write as by `dtype=float`.')
_equivalent(_ASSEMBLER, '__init__', [
    ('self._next_period = 0', 'self._next_period = None'),
    ('self._next_period = 0', 'self._next_period = 1')],
    '`_start_run`, which every first setpoint block goes through before `_advance` (the only '
    'reader) can run, sets `_next_period` from the run\'s first sample.')
_equivalent(_ASSEMBLER, '__init__', [
    ('self._rings: dict[str, _SampleRing] = {}', 'self._rings: dict[str, _SampleRing] = None')],
    'before `_start_run` replaces it, the rings are only read by `capacity` as a truth value '
    '(None and {} are both false); feedback blocks before the geometry go to the early '
    'blocks, and `_restarts` and `_advance` run only with a geometry.')
_equivalent(_ASSEMBLER, '_evaluate', [
    ('assert geometry is not None and window.first_seq is not None',
     'assert geometry is not None or window.first_seq is not None')],
    'an assertion that holds either way: a window is only evaluated with a geometry and once '
    'placed (`_try_finish`, `_evaluate_before_overwrite` check `first_seq is not None`).')
_equivalent(_ASSEMBLER, '_try_finish', [
    ('assert window.first_seq is not None and self._geometry is not None',
     'assert window.first_seq is not None or self._geometry is not None')],
    'an assertion that holds either way: the window was placed just before and `_advance` '
    'runs only with a geometry.')
_equivalent(_ASSEMBLER, '_start_run', [
    ('self._newest_seen = -1  # a new run may count its samples from 0 again',
     'self._newest_seen = -2  # a new run may count its samples from 0 again')],
    'the block that starts the run is noted right after (`_note_seen`, first_seq >= 0 and '
    'count >= 1), so `_newest_seen` is max(-1 or -2, its last index) = its last index before '
    'anything reads it.')
_equivalent(_ASSEMBLER, 'add_setpoint', [
    ('results += self._start_run(geometry, first_seq, GEOMETRY_CHANGED)',
     'results = self._start_run(geometry, first_seq, GEOMETRY_CHANGED)'),
    ('results += self._start_run(geometry, first_seq, RESTARTED)',
     'results = self._start_run(geometry, first_seq, RESTARTED)')],
    '`results` is still the empty list there; `_start_run` returns a new list of its own.')
_equivalent(_ASSEMBLER, 'add_feedback', [
    ('results += self._start_run(self._geometry, first_seq, RESTARTED)',
     'results = self._start_run(self._geometry, first_seq, RESTARTED)')],
    '`results` is still the empty list there; `_start_run` returns a new list of its own.')
_equivalent(_ASSEMBLER, 'add_feedback', [
    ('table_position = np.full(position.shape, np.nan)', 'table_position = None'),
    ('table_position = np.full(position.shape, np.nan)',
     'table_position = np.full(position.shape, None)')],
    'the block\'s table position is only written into the float column `table` of the ring, '
    'where numpy stores None (a scalar or an object array of None) as NaN, the same as '
    '`np.full(..., np.nan)`.')
_equivalent(_ASSEMBLER, '__init__', [
    ('self.seq = np.full(capacity, -1, dtype=np.int64)',
     'self.seq = np.full(capacity, -2, dtype=np.int64)'),
    ('self.newest = -1', 'self.newest = -2')],
    'a slot never written, and a ring never written, only have to be below every sample '
    'index (>= 0: `_note_seen` refuses first_seq < 0): `present`, `write` and `_place` '
    'compare them with indices >= 0, `_restarts` with `count - 1 + lateness_samples` >= 0, '
    'and `_advance` and `_try_finish` take them after a block was written.')

_AXIS = 'servo_axis_sim/axis_model.py'
_equivalent(_AXIS, '_step_kernel', [
    ('targets = np.empty((n_axes, 3))', 'targets = np.empty((n_axes, 4))')],
    'the kernel writes and reads only columns 0-2 of the per-axis targets; a fourth column '
    'is never touched.')
_equivalent(_AXIS, '_step_kernel', [
    ('if limit > 0.0 and abs(unsaturated) > limit:',
     'if limit > 0.0 and abs(unsaturated) >= limit:')],
    'the two differ only for an unsaturated output exactly equal to the limit in float64 (a '
    'tie a computed output meets only by chance): both then output the limit; `>=` also '
    'holds the integral and counts one sub-step of saturation.')
_equivalent(_AXIS, '__init__', [
    ('self._no_records = [np.zeros((1, 1))] * 4', 'self._no_records = [np.zeros((2, 1))] * 4'),
    ('self._no_records = [np.zeros((1, 1))] * 4', 'self._no_records = [np.zeros((1, 2))] * 4')],
    'the placeholders for the records are passed only with the record flag off, when the '
    'kernel never touches them; any shape does.')
_equivalent(_AXIS, 'run', [
    ('flags = self._flags if excitation is None and not record else self._flags.copy()',
     'flags = self._flags if (excitation is None and not record) and False else '
     'self._flags.copy()')],
    'a plain run then steps with a copy of the flags instead of the flags themselves: the '
    'kernel only reads them.')
_equivalent(_AXIS, 'run', [
    ('flags[_F_EXCITE] = 1', 'flags[_F_EXCITE] = 2'),
    ('flags[_F_RECORD] = 1', 'flags[_F_RECORD] = 2')],
    'the kernel reads its flags as `!= 0`.')
_equivalent(_AXIS, 'run', [
    ('excite = np.ascontiguousarray(np.atleast_2d(np.asarray(excitation, np.float64)))',
     'excite = np.ascontiguousarray(np.atleast_2d(np.asarray(excitation, None)))'),
    ('excite = np.ascontiguousarray(np.atleast_2d(np.asarray(excitation, np.float64)))',
     'excite = np.ascontiguousarray(np.atleast_2d(np.asarray(excitation, )))')],
    'an excitation of floats stays float64 without the dtype; one of integers becomes an '
    'int64 array that the kernel adds to a float64 output: the same values.')
_equivalent(_AXIS, '__init__', [
    ('dtype=np.int64)', 'dtype=None)'), ('dtype=np.int64)', ')')], _INT64_DEFAULT)
_equivalent(_AXIS, '__init__', [
    ('self._feedforward = np.array(params.feedforward_gains(), dtype=np.float64)',
     'self._feedforward = np.array(params.feedforward_gains(), dtype=None)'),
    ('self._feedforward = np.array(params.feedforward_gains(), dtype=np.float64)',
     'self._feedforward = np.array(params.feedforward_gains(), )')],
    '`feedforward_gains` returns floats in every mode (`AxisParameters` converts an int given '
    'for kvf or kaf to float when it is made), so the array is float64 anyway.')
_NO_NOISE = 'self._no_noise = np.full((1, 1, 1), np.nan)'
_equivalent(_AXIS, '__init__', [
    (_NO_NOISE, _NO_NOISE.replace('(1, 1, 1)', shape))
    for shape in ('(2, 1, 1)', '(1, 2, 1)', '(1, 1, 2)')],
    'the placeholder is passed only without measurement noise or excitation, when the kernel '
    'never reads it (only under `flags[_F_NOISE]` or `flags[_F_EXCITE]`); any 3-D float array '
    'compiles the same.')
_equivalent(_AXIS, 'set_gains', [
    ('reason = check_value(name, param, float(rows[row, column]), 0.0)',
     'reason = check_value(name, param, float(rows[row, column]), None)'),
    ('reason = check_value(name, param, float(rows[row, column]), 0.0)',
     'reason = check_value(name, param, float(rows[row, column]), 1.0)')],
    '`check_value` reads only the type of its `expected` argument (bool, str, list or an '
    'int for an integer check); 0.0, 1.0 and None all give the float check of the value.')
_equivalent(_AXIS, 'set_gains', [
    ('values = np.asarray(gains, dtype=np.float64)', 'values = np.asarray(gains, dtype=None)'),
    ('values = np.asarray(gains, dtype=np.float64)', 'values = np.asarray(gains, )')],
    'for numbers (ints, bools, floats: the documented array_like of gains) the checks compare '
    'the same values and `self._gains[:] = values` stores them as float64; only strings of '
    'numbers, which no caller passes, would be refused (TypeError) instead of parsed.')
_equivalent(_AXIS, 'set_gains', [
    ('rows = values.reshape(-1, 3)', 'rows = values.reshape(-2, 3)')],
    'numpy takes any negative size in `reshape` as the one to infer, like -1.')
_equivalent(_AXIS, 'reset', [
    ('where = np.broadcast_to(np.asarray(position, dtype=np.float64), (self.batch_size,))',
     'where = np.broadcast_to(np.asarray(position, dtype=None), (self.batch_size,))'),
    ('where = np.broadcast_to(np.asarray(position, dtype=np.float64), (self.batch_size,))',
     'where = np.broadcast_to(np.asarray(position, ), (self.batch_size,))')],
    'an int position only goes into float arithmetic (`* 1e-3`, `_quantize_array`) and into '
    'the float64 state array, which stores the same values.')
_equivalent(_AXIS, 'reset', [
    ("if self.params.position_feedback == 'linear_scale':",
     "if self.params.position_feedback != 'linear_scale':"),
    ("if self.params.position_feedback == 'linear_scale':",
     "if self.params.position_feedback == 'XXlinear_scaleXX':"),
    ("if self.params.position_feedback == 'linear_scale':",
     "if self.params.position_feedback == 'LINEAR_SCALE':"),
    ('state[:, _FEEDBACK] = _quantize_array(where, const[_C_SCALE_Q])',
     'state[:, _FEEDBACK] = None'),
    ('state[:, _FEEDBACK] = encoder', 'state[:, _FEEDBACK] = None')],
    'the reading kept in the state after a reset is never read: the kernel writes '
    '`s[_FEEDBACK]` at the first drive sub-step of the next sample, before it compares or '
    'reports it (trips are cleared by the reset), and nothing else reads that state entry.')
_equivalent(_AXIS, 'run', [
    ('chunk = CHUNK_SAMPLES if noisy else max(n_samples, 1)',
     'chunk = CHUNK_SAMPLES if (noisy) or True else max(n_samples, 1)'),
    ('chunk = CHUNK_SAMPLES if noisy else max(n_samples, 1)',
     'chunk = CHUNK_SAMPLES if noisy else max(n_samples, 2)')],
    'without noise the kernel carries everything from sample to sample in the state array, '
    'so stepping the samples in pieces of CHUNK_SAMPLES gives the same trace; `max(n, 2)` '
    'differs from `max(n, 1)` only for n = 0, where the range of chunks is empty either way.')
_equivalent(_AXIS, 'run', [
    ('shape = commands[0].shape', 'shape = commands[1].shape')],
    'the next line refuses any command whose shape differs from `shape`, so all three have '
    'the same shape whichever is taken; the message lists all three.')


_APPLY = 'xy_tune/apply_run.py'
_equivalent(_APPLY, '_wait', [
    ('spin_for(executor, 0.05, future)', 'spin_for(executor, 1.05, future)')],
    'the spin ends as soon as a callback ran (a SingleThreadedExecutor\'s spin_once), so the '
    'wait ends at the answer either way; only a wait that gets no answer may run up to one '
    'more second past its 10 s deadline, a time no test measures (tests assert no timings).')
_equivalent(_APPLY, '_wait', [
    ('while not future.done() and time.monotonic() < deadline:',
     'while not future.done() and time.monotonic() <= deadline:')],
    'differs only when the monotonic clock reads the deadline to the last bit.')
_equivalent(_APPLY, 'apply', [
    ("node = Node('xy_tune_apply', namespace=namespace, context=context)",
     "node = Node('XXxy_tune_applyXX', namespace=namespace, context=context)")],
    'the name of apply\'s own short-lived client node, which nothing addresses: its clients '
    'call the axis nodes by their names, and the one-node-per-name refusal is the node '
    'executables\' (node_runner), not this client\'s.')

_PARAMS = 'xy_tune_common/params_file.py'
_equivalent(_PARAMS, '_match_tokens', [
    ('return any(_match_tokens(rest, name[skip:]) for skip in range(len(name) + 1))',
     'return any(_match_tokens(rest, name[skip:]) for skip in range(len(name) + 2))')],
    'the extra skip, len(name) + 1, slices past the end: name[skip:] is the same empty tail '
    'as for skip = len(name), tried once more with the same answer.')
_equivalent(_PARAMS, 'rcl_scalar', [
    ("return int(text, 16 if 'x' in text.lower() else 8 if text.lstrip('+-')[:1] == '0'",
     "return int(text, 16 if 'x' in text.lower() else 8 if text.lstrip('XX+-XX')[:1] == '0'")],
    '_STRTOL admits nothing but a sign before the digits: no text it admits starts with X, so '
    'stripping X as well strips nothing more.')
_equivalent(_PARAMS, 'construct_mapping', [
    ('value = self.construct_object(value_node, deep=True)',
     'value = self.construct_object(value_node, )')],
    'mappings are built by this method at once either way; a list constructed without deep is '
    'filled by PyYAML before the document is returned (construct_document runs the pending '
    'generators), the same list object, so read_params_file sees the same values.')
_equivalent(_PARAMS, 'rcl_scalar', [
    ("and len(text.lstrip('+-')) > 1 else 10)", "and len(text.lstrip('+-')) > 2 else 10)")],
    'differs only for two digits after the sign that start with 0: _STRTOL admits 00 to 07 '
    'there, whose octal and decimal values are the same.')


# --- the copy ------------------------------------------------------------------------------

def _ignore(directory: str, names: list[str]) -> list[str]:
    return [n for n in names if n in ('__pycache__', '.pytest_cache') or n.endswith('.pyc')]


def _export_packages(dest: Path, source: str) -> str:
    """Put each package at ``dest/src/<package>``; return what was copied (commit or tree)."""
    src = dest / 'src'
    src.mkdir(parents=True)
    if source == 'worktree':
        for package in PACKAGES:
            shutil.copytree(ROOT / 'src' / package / package, src / package, ignore=_ignore)
        return 'working tree'
    commit = subprocess.run(['git', 'rev-parse', REV[0]], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout.strip()
    paths = [f'src/{p}/{p}' for p in PACKAGES]
    archive = subprocess.run(['git', 'archive', '--format=tar', commit, *paths], cwd=ROOT,
                             check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(dest / 'git', filter='data')
    for package in PACKAGES:
        shutil.move(dest / 'git' / 'src' / package / package, src / package)
    shutil.rmtree(dest / 'git')
    return f'git HEAD {commit[:12]}'


def _existing(tests: Sequence[str], base: Path = ROOT) -> list[str]:
    return [t for t in tests if (base / t).is_file()]


def _pytest_selection(core: Core) -> list[str]:
    args = _existing(core.tests)
    for item in core.deselect:
        args += ['--deselect', item]
    if core.keyword:
        args += ['-k', core.keyword]
    return args


def _environment(core_dir: Path, numba_cache: Path, *paths: Path) -> dict[str, str]:
    """
    Return the environment of a test run on the copy, with ``paths`` first on the path.

    The colcon build and install entries of the three packages are dropped from PYTHONPATH:
    they are symlinks into this repository's ``src/``, which the tests must never import.
    (mutmut inserts ``mutants/src`` itself; a PYTHONPATH entry that does not exist yet when
    Python starts would be cached as absent and never searched.)
    """
    env = dict(os.environ)
    keep = [entry for entry in env.get('PYTHONPATH', '').split(os.pathsep) if entry and not any(
        f'/build/{p}' in entry or f'/install/{p}/' in entry for p in PACKAGES)]
    env['PYTHONPATH'] = os.pathsep.join([*map(str, paths), *keep])
    env['NUMBA_CACHE_DIR'] = str(numba_cache)
    env.pop('MUTANT_UNDER_TEST', None)
    env['PYTHONDONTWRITEBYTECODE'] = '1'
    return env


def prepare(core: Core, core_dir: Path, source: str) -> str:
    """Lay out the copy for one core and write mutmut's configuration; return the source."""
    if core_dir.exists():
        shutil.rmtree(core_dir)
    core_dir.mkdir(parents=True)
    copied = _export_packages(core_dir, source)
    if source == 'worktree':
        shutil.copytree(ROOT / 'test', core_dir / 'test', ignore=_ignore)
    else:
        # The tests of the same commit as the sources, and this task's own test files as they
        # are in the working tree (other test files may be half-edited there).
        archive = subprocess.run(['git', 'archive', '--format=tar', REV[0], 'test'], cwd=ROOT,
                                 check=True, capture_output=True).stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(core_dir, filter='data')
        for path in [*OWN_TESTS, *sorted((ROOT / 'test').glob('test_*_mutants.py'))]:
            if (ROOT / path).is_file():
                shutil.copy2(ROOT / path, core_dir / 'test' / Path(path).name)
        copied += (', test/ too, with the working tree\'s test_*_mutants.py and the test '
                   'files this work extends')
    shutil.copytree(ROOT / 'config', core_dir / 'config')
    shutil.copy2(ROOT / 'pytest.ini', core_dir / 'pytest.ini')
    only = '\n'.join(f'    {core.path(name)}' for name in core.files)
    selection = '\n'.join(f'    {arg}' for arg in _pytest_selection(core))
    (core_dir / 'setup.cfg').write_text(
        '[mutmut]\n'
        'source_paths =\n' + '\n'.join(f'    src/{p}' for p in PACKAGES) + '\n'
        f'only_mutate =\n{only}\n'
        'also_copy =\n    config\n    pytest.ini\n'
        f'pytest_add_cli_args_test_selection =\n{selection}\n'
        'pytest_add_cli_args =\n    -p\n    no:cacheprovider\n'
        # The thread method: a test blocked in rclpy's C++ wait never returns to Python for
        # the signal method's exception; the thread dumps the stacks and exits the process.
        + (f'    --timeout\n    {core.test_timeout}\n    --timeout-method\n    thread\n'
           if core.test_timeout else '')
        + ('timeout_multiplier = 2.0\n' if core.fresh_process_verdicts else '') +
        'use_git_change_detection = false\n')
    return copied


def check_imports(core: Core, core_dir: Path) -> None:
    """Fail unless the tests would import the core from the copy."""
    module = f'{core.package}.{Path(core.files[0]).stem}'
    env = _environment(core_dir, core_dir / 'numba-check', core_dir / 'src')
    found = subprocess.run([sys.executable, '-c', f'import {module} as m; print(m.__file__)'],
                           cwd=core_dir, env=env, check=True, capture_output=True,
                           text=True).stdout.strip()
    if not Path(found).resolve().is_relative_to(core_dir.resolve()):
        raise SystemExit(f'{module} is imported from {found}, not from the copy {core_dir}')
    print(f'  {module} imports from the copy: {found}', flush=True)


# --- mutmut --------------------------------------------------------------------------------

def mutant_names(core: Core, core_dir: Path) -> list[str]:
    """Return the names mutmut gives the core's mutants (those the patterns select)."""
    from mutmut.mutation.file_mutation import mutate_file_contents
    from mutmut.utils.format_utils import get_mutant_name

    names = []
    for name in core.files:
        path = Path(core.path(name))
        mutated = mutate_file_contents(str(path), (core_dir / path).read_text())
        names += [get_mutant_name(path, m) for m in mutated.mutant_names]
    return [n for n in names
            if not core.patterns or any(fnmatch.fnmatch(n, p) for p in core.patterns)]


def run_mutmut(core: Core, core_dir: Path, max_children: int, log: Path,
               names: Sequence[str]) -> float:
    """Run ``mutmut run`` in the copy (on ``names`` only, if given); return its wall time."""
    env = _environment(core_dir, core_dir / 'numba-cache')
    command = [sys.executable, '-m', 'mutmut', 'run', '--max-children', str(max_children),
               *(names or core.patterns)]
    start = time.monotonic()
    with open(log, 'w') as stream:
        code = subprocess.run(command, cwd=core_dir, env=env, stdout=stream,
                              stderr=subprocess.STDOUT).returncode
    elapsed = time.monotonic() - start
    if code != 0:
        raise SystemExit(f'mutmut failed ({code}) for {core_dir}; see {log}')
    return elapsed


@contextlib.contextmanager
def _cwd(path: Path) -> Iterator[None]:
    old = Path.cwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def _function_of(name: str) -> str:
    from mutmut.utils.format_utils import orig_function_and_class_names_from_key

    function, class_name = orig_function_and_class_names_from_key(name)
    return f'{class_name}.{function}' if class_name else function


def _describe(core_dir: Path, path: str, name: str, modules: dict[str, Any]) -> dict[str, Any]:
    """Return file:line, function and the changed lines of one mutmut mutant."""
    import libcst as cst
    from mutmut.mutation.diff_apply import (read_functions_from_index, read_mutant_function,
                                            read_mutants_module)
    from mutmut.utils.format_utils import orig_function_and_class_names_from_key

    if path not in modules:
        modules[path] = cst.parse_module(Path(path).read_text())
    original = modules[path]
    function_name, class_name = orig_function_and_class_names_from_key(name)
    node = _find_function(original, function_name, class_name)
    pair = read_functions_from_index(name, path)
    mutant = pair[1] if pair else read_mutant_function(read_mutants_module(path), name)
    mutant = mutant.with_changes(name=cst.Name(function_name), decorators=node.decorators,
                                 leading_lines=node.leading_lines)
    return _changed_lines(path, original.code, original.deep_replace(node, mutant).code,
                          _function_of(name))


def _find_function(module: Any, name: str, class_name: str | None) -> Any:
    import libcst as cst

    body = module.body
    if class_name:
        body = next(n.body.body for n in module.body
                    if isinstance(n, cst.ClassDef) and n.name.value == class_name)
    return next(n for n in body if isinstance(n, cst.FunctionDef) and n.name.value == name)


def _changed_lines(path: str, before: str, after: str, function: str) -> dict[str, Any]:
    old, new = before.splitlines(), after.splitlines()
    matcher = difflib.SequenceMatcher(None, old, new, autojunk=False)
    for tag, i1, i2, j1, j2 in matcher.get_opcodes():
        if tag != 'equal':
            return {'file': path.removeprefix('src/'), 'line': i1 + 1, 'function': function,
                    'before': ' '.join(s.strip() for s in old[i1:i2]),
                    'after': ' '.join(s.strip() for s in new[j1:j2])}
    return {'file': path.removeprefix('src/'), 'line': 0, 'function': function,
            'before': '', 'after': ''}


def crash_status(code: int | None, status: str) -> str:
    """
    Return ``'segfault'`` for a test process that crashed, else mutmut's ``status``.

    mutmut calls a test run that ended on a signal it does not list "suspicious": an abort
    (-6, or 134 through a shell) or a segfault reported as 139 (128 + 11). The crash is the
    mutant detected, as the script's own kernel runs count it (a numba kernel that writes past
    an array aborts or segfaults the process).
    """
    if status == 'suspicious' and code is not None and (code < 0 or 128 < code < 160):
        return 'segfault'
    return status


def collect(core: Core, core_dir: Path,
            names: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Return every counted mutant of the core with its status (survivors described)."""
    from mutmut.stats import status_by_exit_code

    mutants, modules = [], {}
    with _cwd(core_dir):
        for name in core.files:
            path = core.path(name)
            meta = json.loads(Path(f'mutants/{path}.meta').read_text())
            for key, code in sorted(meta['exit_code_by_key'].items()):
                if core.patterns and not any(fnmatch.fnmatch(key, p) for p in core.patterns):
                    continue
                if names and key not in names:
                    continue
                status = crash_status(code, status_by_exit_code[code])
                mutant = {'name': key, 'status': status, 'function': _function_of(key)}
                if core.fresh_process_verdicts and status in ('timeout', 'segfault'):
                    mutant['verdict_from'] = f'a fresh process (mutmut: {status})'
                    status = mutant['status'] = fresh_verdict(core, core_dir, key)
                if status not in STATUS_KILLED:
                    mutant.update(_describe(core_dir, path, key, modules))
                mutants.append(mutant)
    return mutants


FRESH_TIMEOUT_S = 600
"""Wall-clock limit of one mutant's test run in a fresh process [s]."""


def fresh_verdict(core: Core, core_dir: Path, name: str) -> str:
    """
    Return the status of mutant ``name`` from its core's tests in a fresh process.

    ``'killed'`` when a test fails (pytest-timeout's per-test limit included), ``'survived'``
    when all pass, ``'segfault'`` when the process dies on a signal, ``'timeout'`` past
    :data:`FRESH_TIMEOUT_S`.
    """
    try:
        code, _ = _run_fresh(core, core_dir, name)
    except subprocess.TimeoutExpired:
        return 'timeout'
    if code == 0:
        return 'survived'
    return 'segfault' if code < 0 else 'killed'


def killing_test(core: Core, core_dir: Path, name: str) -> str:
    """Return the first test of the core's subset that fails with mutant ``name`` active."""
    code, output = _run_fresh(core, core_dir, name)
    return _first_failure(output) or f'(pytest exit code {code})'


def _run_fresh(core: Core, core_dir: Path, name: str) -> tuple[int, str]:
    """Run the core's tests with mutant ``name`` active in a new process; (exit code, output)."""
    env = _environment(core_dir, core_dir / 'numba-cache', core_dir / 'mutants' / 'src')
    env['MUTANT_UNDER_TEST'] = name
    # The test files written to kill survivors first: most newly killed mutants fail there,
    # and -x then stops before the slow physics and tuning tests.
    selection = _pytest_selection(core)
    files = [arg for arg in selection if arg.startswith('test/') and '::' not in arg]
    first = sorted(files, key=lambda path: not path.endswith('_mutants.py'))
    selection = first + [arg for arg in selection if arg not in files]
    result = subprocess.run(
        [sys.executable, '-m', 'pytest', '-x', '-q', '--tb=no', '-rf', '-p', 'no:cacheprovider',
         '--rootdir=.', *(['--timeout', str(core.test_timeout), '--timeout-method', 'thread']
                          if core.test_timeout else []), *selection],
        cwd=core_dir / 'mutants', env=env,
        capture_output=True, text=True, timeout=FRESH_TIMEOUT_S)
    return result.returncode, result.stdout


def _first_failure(output: str) -> str:
    match = re.search(r'^(?:FAILED|ERROR) (\S+)', output, re.MULTILINE)
    return match.group(1) if match else ''


# --- the numba kernels (sampled) -----------------------------------------------------------

def kernel_mutants(source: str) -> list[dict[str, Any]]:
    """Return every mutant mutmut's operators make of the numba kernels in ``source``."""
    import libcst as cst
    from mutmut.mutation.file_mutation import create_mutations

    module = cst.parse_module(source)
    found = []
    for node in module.body:
        if not (isinstance(node, cst.FunctionDef) and node.name.value in KERNELS):
            continue
        bare = node.with_changes(decorators=[], leading_lines=[])
        plain, mutations, _, _ = create_mutations('kernel.py', cst.Module([bare]).code)
        function = plain.body[0]
        for mutation in mutations:
            mutated = function.deep_replace(mutation.original_node, mutation.mutated_node)
            mutated = mutated.with_changes(decorators=node.decorators,
                                           leading_lines=node.leading_lines)
            code = module.deep_replace(node, mutated).code
            found.append({**_changed_lines('src/servo_axis_sim/axis_model.py', source, code,
                                           node.name.value), 'code': code})
    return found


def run_kernel_sample(core_dir: Path, work: Path, sample: int, seed: int,
                      max_children: int, timeout: float) -> tuple[list[dict[str, Any]], int]:
    """Test a seeded sample of the kernel mutants, each in a fresh process and numba cache."""
    source = (core_dir / 'src' / 'servo_axis_sim' / 'axis_model.py').read_text()
    every = kernel_mutants(source)
    chosen = sorted(random.Random(seed).sample(range(len(every)), min(sample, len(every))))
    selection = [*_existing(AXIS_TESTS, core_dir),
                 *sum((['--deselect', d] for d in AXIS_DESELECT), [])]
    queue, running, done = list(chosen), [], []
    while queue or running:
        while queue and len(running) < max_children:
            index = queue.pop(0)
            mutant_dir = work / f'kernel-{index}'
            if mutant_dir.exists():
                shutil.rmtree(mutant_dir)
            shutil.copytree(core_dir / 'src' / 'servo_axis_sim',
                            mutant_dir / 'src' / 'servo_axis_sim', ignore=_ignore)
            (mutant_dir / 'src' / 'servo_axis_sim' / 'axis_model.py').write_text(
                every[index]['code'])
            env = _environment(core_dir, mutant_dir / 'numba-cache', mutant_dir / 'src',
                               core_dir / 'src')
            stream = open(mutant_dir / 'pytest.log', 'w')
            process = subprocess.Popen(
                [sys.executable, '-m', 'pytest', '-x', '-q', '--tb=line', '-rf',
                 '-p', 'no:cacheprovider', *selection], cwd=core_dir, env=env, stdout=stream,
                stderr=subprocess.STDOUT)
            running.append((index, process, stream, time.monotonic(), mutant_dir))
        time.sleep(0.2)
        for item in list(running):
            index, process, stream, started, mutant_dir = item
            code = process.poll()
            if code is None and time.monotonic() - started < timeout:
                continue
            if code is None:
                process.kill()
                process.wait()
            stream.close()
            running.remove(item)
            output = (mutant_dir / 'pytest.log').read_text()
            # A mutant that crashes the test process (numba does not check bounds: a write
            # past an array aborts or segfaults it) is detected, as mutmut counts -11 and -9.
            status = ('timeout' if code is None else 'survived' if code == 0
                      else 'killed' if code in (1, 2, 3) else 'segfault' if code < 0
                      else 'suspicious')
            mutant = {key: value for key, value in every[index].items() if key != 'code'}
            mutant.update(name=f'kernel-{index}', status=status,
                          killed_by=_first_failure(output) if status == 'killed' else '')
            done.append(mutant)
            shutil.rmtree(mutant_dir)
            print(f'  kernel mutant {index}: {status}', flush=True)
    return sorted(done, key=lambda m: int(m['name'].split('-')[1])), len(every)


# --- the report ----------------------------------------------------------------------------

def equivalence(mutant: dict[str, Any]) -> str:
    """Return the documented reason why a surviving mutant is equivalent, or ''."""
    key = (mutant.get('file', ''), mutant['function'].split('.')[-1], mutant.get('before', ''),
           mutant.get('after', ''))
    return EQUIVALENT.get(key, '')


def summarize(mutants: list[dict[str, Any]]) -> dict[str, Any]:
    """Count the mutants of one core by status; the kill rates with and without equivalents."""
    counts: dict[str, int] = {}
    for mutant in mutants:
        counts[mutant['status']] = counts.get(mutant['status'], 0) + 1
    total = len(mutants)
    killed = sum(counts.get(s, 0) for s in STATUS_KILLED)
    equivalent = sum(1 for m in mutants if m['status'] not in STATUS_KILLED and equivalence(m))
    return {'total': total, 'counts': counts, 'killed': killed, 'equivalent': equivalent,
            'rate': killed / total if total else float('nan'),
            'rate_non_equivalent': (killed / (total - equivalent) if total > equivalent
                                    else float('nan'))}


def _pct(value: float | None) -> str:
    return '—' if value is None or value != value else f'{100 * value:.1f} %'


def _reused(results: dict[str, Any]) -> list[dict[str, Any]]:
    reused = results.get('reused') or []
    return [reused] if isinstance(reused, dict) else reused


def merge(paths: Sequence[Path]) -> dict[str, Any]:
    """
    Return the results of the runs ``paths`` as one: the first run's, completed by the others.

    A core comes from the first run that has it; every summary is counted again with
    :data:`EQUIVALENT` as it is now (``--report-from``: equivalence reasons written after a
    run are counted without running it again).
    """
    runs = [json.loads(Path(path).read_text()) for path in paths]
    results = runs[0]
    for core in results['cores'].values():
        core['run_date'] = results['date']
    for earlier in runs[1:]:
        reused = [name for name in earlier['cores'] if name not in results['cores']]
        for name in reused:
            results['cores'][name] = {**earlier['cores'][name], 'run_date': earlier['date']}
        if reused:
            results['wall_time_s'] += sum(earlier['cores'][n]['wall_time_s'] for n in reused)
            results['reused'] = [*_reused(results), {
                'cores': reused, 'date': earlier['date'], 'command': earlier['command']}]
    order = [*CORES, 'axis_kernel']
    results['cores'] = dict(sorted(results['cores'].items(),
                                   key=lambda item: order.index(item[0])))
    for core in results['cores'].values():
        core['summary'] = summarize(core['mutants'])
    return results


def report(results: dict[str, Any], baseline: dict[str, Any] | None) -> str:
    """Return ``docs/mutation.md``."""
    lines = [
        '# Mutation testing of the pure cores',
        '',
        f'Written by `{results["command"]}` on {results["date"]} ({results["machine"]}); '
        f'mutmut {results["mutmut"]}, {results["max_children"]} worker process(es), sources '
        f'from {results["source"]}. Run time: {results["wall_time_s"]:.0f} s wall time in all '
        f'(the per-core mutmut times are in the table). '
        'Not part of `make test` or CI.',
        '',
        *[line for earlier in _reused(results) for line in (
            f'The rows {", ".join(earlier["cores"])} are from the run of {earlier["date"]} '
            f'(`{earlier["command"]}`), which this run completed; the run time is the sum of '
            'both.', '')],
        'How: `scripts/mutation.py` copies the workspace\'s Python packages (flattened to '
        '`src/<package>/`) with `test/`, `config/` and `pytest.ini` to a work directory, checks '
        'that the tests import the copy, and runs `mutmut run` there per core, with the core\'s '
        'test subset (mutmut then runs, for each mutant, only the tests of that subset that '
        'call the mutated function). mutmut never mutates decorated functions, so the numba '
        'kernels of the axis model are mutated by the script itself with mutmut\'s operators '
        'and a seeded random sample of them is tested, each mutant in a fresh process with a '
        'fresh numba cache (row `axis_kernel`).',
        '',
        'Kill rate = (killed + timeout) / all mutants; the last column leaves out the '
        'survivors documented as equivalent below.',
        '',
        '| core | file(s) | mutants | killed | timeout | survived | no tests | equivalent '
        '| kill rate | before | target | without equivalents | run time |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for name, core in results['cores'].items():
        summary = core['summary']
        counts = summary['counts']
        before = baseline['cores'].get(name, {}).get('summary', {}).get('rate') \
            if baseline else None
        lines.append(
            f'| {name} | {core["files"]} | {summary["total"]} | {counts.get("killed", 0)} | '
            f'{counts.get("timeout", 0)} | {counts.get("survived", 0)} | '
            f'{counts.get("no tests", 0)} | {summary["equivalent"]} | {_pct(summary["rate"])} '
            f'| {_pct(before)} | {_pct(TARGETS[name])} | '
            f'{_pct(summary["rate_non_equivalent"])} | {core["wall_time_s"]:.0f} s |')
    for name, core in results['cores'].items():
        if name != 'axis_kernel' and core.get('sampled'):
            lines += ['', f'`{name}`: a seeded random sample (seed {core["seed"]}) of '
                      f'{core["sampled"]} of its {core["generated"]} mutants.']
    for name, core in results['cores'].items():
        again = collections.Counter(m['verdict_from'].split(': ')[1].rstrip(')')
                                    for m in core['mutants'] if m.get('verdict_from'))
        if again:
            verdicts = collections.Counter(m['status'] for m in core['mutants']
                                           if m.get('verdict_from'))
            lines += ['', f'`{name}`: the verdicts of {sum(again.values())} mutants ('
                      + ', '.join(f'{n} mutmut called {s}' for s, n in sorted(again.items()))
                      + ') are those of a run of the core\'s tests in a fresh process each ('
                      + ', '.join(f'{n} {s}' for s, n in sorted(verdicts.items()))
                      + '): mutmut forks its mutants from a process whose middleware has run, '
                      'and there a live-node test hangs or aborts whatever the mutant does.']
    kernel = results['cores'].get('axis_kernel')
    if kernel:
        lines += ['', f'`axis_kernel`: a sample of {kernel["sampled"]} of the '
                  f'{kernel["generated"]} mutants of `_step_kernel`, `_friction` and '
                  f'`_quantize` (seed {kernel["seed"]}); a mutant numba refuses to compile '
                  'fails every test and counts as killed.']
    lines += ['', '## Test subsets', '']
    for name, core in results['cores'].items():
        lines.append(f'- `{name}`: `{" ".join(core["selection"])}`'
                     + (f' (sources: {core["source"]})' if core.get('source') else ''))
    lines += ['', '## Surviving mutants', '',
              'Every mutant that is not killed, with why it is equivalent (it cannot change a '
              'result the cores promise).', '']
    for name, core in results['cores'].items():
        survivors = [m for m in core['mutants'] if m['status'] not in STATUS_KILLED]
        lines += [f'### {name}: {len(survivors)}', '']
        for mutant in survivors:
            reason = equivalence(mutant) or '**not yet explained**'
            lines.append(f'- `{mutant["file"]}:{mutant["line"]}` `{mutant["function"]}` '
                         f'({mutant["status"]}): `{mutant["before"]}` → `{mutant["after"]}`. '
                         f'{reason}')
        lines.append('')
    if baseline:
        lines += ['## Survivors of the earlier run now killed', '',
                  f'Earlier run (`--baseline`): {baseline["date"]}, '
                  f'{baseline["wall_time_s"]:.0f} s. Each of its survivors that the new tests '
                  'kill, with the first test that fails on it.', '']
        for name, core in results['cores'].items():
            killed = core.get('newly_killed', [])
            if not killed:
                continue
            lines += [f'### {name}: {len(killed)}', '']
            for mutant in killed:
                lines.append(f'- `{mutant["file"]}:{mutant["line"]}` `{mutant["function"]}`: '
                             f'`{mutant["before"]}` → `{mutant["after"]}`; '
                             + (f'killed by `{mutant["killed_by"]}`' if mutant['killed_by']
                                else f'{mutant["status"]} (no test reported)'))
            lines.append('')
    return '\n'.join(lines).rstrip() + '\n'


def _identity(mutant: dict[str, Any]) -> tuple[str, ...]:
    return (mutant.get('file', ''), mutant['function'], mutant.get('before', ''),
            mutant.get('after', ''))


def _publish_report(results: dict, baseline: dict | None, doc: str | None) -> int:
    """Print the report of ``results`` and write it to ``doc`` if given; return exit code 0."""
    text = report(results, baseline)
    print(text)
    if doc:
        Path(doc).write_text(text)
        print(f'wrote {doc}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the mutation tests; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--cores', default=','.join([*CORES, 'axis_kernel']),
                        help='comma-separated subset of ' + ', '.join([*CORES, 'axis_kernel']))
    parser.add_argument('--max-children', type=int, default=1)
    parser.add_argument('--kernel-sample', type=int, default=30)
    parser.add_argument('--seed', type=int, default=0, help='of the samples')
    parser.add_argument('--full', action='store_true',
                        help="every mutant of every core, not the session's sample")
    parser.add_argument('--workdir', type=Path, default=Path('/tmp/xy-mutation'))
    parser.add_argument('--src', choices=('head', 'worktree'), default='head')
    parser.add_argument('--rev', default='HEAD',
                        help='the commit to take the sources and tests from (--src head)')
    parser.add_argument('--baseline', type=Path)
    parser.add_argument('--reuse', type=Path,
                        help='results.json of an earlier run: its cores that this run does '
                             'not run go into the report as they are')
    parser.add_argument('--doc', default=str(ROOT / 'docs' / 'mutation.md'),
                        help="the report's path; '' writes none")
    parser.add_argument('--collect-only', action='store_true',
                        help='do not run mutmut: report the mutants of the work directory')
    parser.add_argument('--report-from', type=Path, nargs='+', metavar='RESULTS',
                        help='run nothing: write the report of these results.json files (a '
                             'core from the first that has it), with the equivalence reasons '
                             'as they are now')
    args = parser.parse_args(argv)
    if args.report_from:
        results = merge(args.report_from)
        baseline = json.loads(args.baseline.read_text()) if args.baseline else None
        for core in results['cores'].values():
            if baseline is None or core['run_date'] <= baseline['date']:
                # Not run against this baseline: its newly killed are another run's.
                core.pop('newly_killed', None)
        return _publish_report(results, baseline, args.doc)
    import mutmut

    REV[0] = args.rev
    PACKAGES[:] = _find_packages(args.src)

    chosen = args.cores.split(',')
    unknown = set(chosen) - {*CORES, 'axis_kernel'}
    if unknown:
        parser.error(f'unknown cores: {sorted(unknown)}')
    baseline = json.loads(args.baseline.read_text()) if args.baseline else None
    args.workdir.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    results: dict[str, Any] = {
        'date': datetime.datetime.now().isoformat(timespec='seconds'),
        'command': 'python scripts/mutation.py ' + ' '.join(
            argv if argv is not None else sys.argv[1:]),
        'machine': f'{os.cpu_count()} cores, shared', 'mutmut': mutmut.__version__,
        'max_children': args.max_children, 'cores': {}}
    for name in chosen:
        if name == 'axis_kernel':
            continue
        core = CORES[name]
        core_dir = args.workdir / name
        if args.collect_only:
            results['source'] = (core_dir / 'source.txt').read_text()
        else:
            print(f'{name}: preparing {core_dir}', flush=True)
            results['source'] = prepare(core, core_dir, args.src)
            (core_dir / 'source.txt').write_text(results['source'])
            check_imports(core, core_dir)
        names: list[str] = []
        every = 0
        if core.sample and not args.full:
            with _cwd(core_dir):
                every_name = mutant_names(core, core_dir)
            every = len(every_name)
            names = sorted(random.Random(args.seed).sample(every_name,
                                                           min(core.sample, every)))
        if args.collect_only:
            wall = float((core_dir / 'wall_time_s.txt').read_text())
        else:
            wall = run_mutmut(core, core_dir, args.max_children,
                              args.workdir / f'{name}.log', names)
            (core_dir / 'wall_time_s.txt').write_text(repr(wall))
        mutants = collect(core, core_dir, set(names))
        entry = {'files': ', '.join(f'`{core.path(f)[len("src/"):]}`' for f in core.files),
                 'selection': _pytest_selection(core), 'wall_time_s': wall, 'mutants': mutants,
                 'source': results['source']}
        if names:
            entry.update(sampled=len(names), generated=every, seed=args.seed)
        if baseline and name in baseline['cores']:
            before = {_identity(m) for m in baseline['cores'][name]['mutants']
                      if m['status'] not in STATUS_KILLED}
            entry['newly_killed'], modules = [], {}
            with _cwd(core_dir):
                for mutant in mutants:
                    if mutant['status'] in STATUS_KILLED:
                        described = _describe(core_dir, 'src/{}/{}.py'.format(
                            *mutant['name'].split('.')[:2]), mutant['name'], modules)
                        if _identity({**mutant, **described}) in before:
                            entry['newly_killed'].append(
                                {**mutant, **described,
                                 'killed_by': killing_test(core, core_dir, mutant['name'])})
        entry['summary'] = summarize(mutants)
        results['cores'][name] = entry
        print(f'{name}: {entry["summary"]} in {wall:.0f} s', flush=True)
        (args.workdir / 'results.partial.json').write_text(json.dumps(results, indent=1))
    if 'axis_kernel' in chosen:
        core_dir = args.workdir / 'axis_model'
        if not (core_dir / 'src').is_dir():
            results['source'] = prepare(CORES['axis_model'], core_dir, args.src)
        results.setdefault('source', 'git HEAD' if args.src == 'head' else 'working tree')
        kernel_start = time.monotonic()
        mutants, generated = run_kernel_sample(core_dir, args.workdir, args.kernel_sample,
                                               args.seed, args.max_children, timeout=300.0)
        entry = {'files': '`servo_axis_sim/axis_model.py` (numba kernels)',
                 'source': results['source'],
                 'selection': [*_existing(AXIS_TESTS),
                               *sum((['--deselect', d] for d in AXIS_DESELECT), [])],
                 'wall_time_s': time.monotonic() - kernel_start, 'mutants': mutants,
                 'sampled': len(mutants), 'generated': generated, 'seed': args.seed}
        if baseline and 'axis_kernel' in baseline['cores']:
            before = {_identity(m) for m in baseline['cores']['axis_kernel']['mutants']
                      if m['status'] not in STATUS_KILLED}
            entry['newly_killed'] = [m for m in mutants if m['status'] in STATUS_KILLED
                                     and _identity(m) in before]
        entry['summary'] = summarize(mutants)
        results['cores']['axis_kernel'] = entry
    results['wall_time_s'] = time.monotonic() - start
    if args.reuse:
        earlier = json.loads(args.reuse.read_text())
        reused = [name for name in earlier['cores'] if name not in results['cores']]
        for name in reused:
            results['cores'][name] = earlier['cores'][name]
        if reused:
            results['wall_time_s'] += sum(earlier['cores'][n]['wall_time_s'] for n in reused)
            results['reused'] = [{'cores': reused, 'date': earlier['date'],
                                  'command': earlier['command']}]
        order = [*CORES, 'axis_kernel']
        results['cores'] = dict(sorted(results['cores'].items(),
                                       key=lambda item: order.index(item[0])))
    (args.workdir / 'results.json').write_text(json.dumps(results, indent=1))
    print(f'wrote {args.workdir / "results.json"}')
    return _publish_report(results, baseline, args.doc)


if __name__ == '__main__':
    sys.exit(main())
