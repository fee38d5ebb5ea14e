"""
``xy_tune``: the main job — tune the X-Y table online in the node graph or on the twin.

Subcommands:

``online``
    Bring up the graph (trajectory, axis_sim x/y, contour_evaluator, ipso_tuner) in one process
    or as processes, run one tuning through the ``Tune`` action, write the run directory.
``offline``
    The same tuning on the digital twin (same cores, no ROS), a whole generation per call.
``evaluate``
    One circle with fixed gains: ``metrics.json`` and ``samples.csv``.
``apply``
    Set a finished run's final gains on the running axis nodes of its table (refused when
    their plant is not the run's).
``report``
    The paper's figures from a finished run directory or a recorded bag.
``frf``
    Measure one axis's plant frequency response through its axis node (the drive's
    measurement at standstill): ``frf.json`` and a Bode plot beside the linearized model.
"""

from __future__ import annotations

import argparse
import math
import re
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from xy_tune.outputs import EVALUATION_FEED_MM_MIN, EVALUATION_RADIUS_MM


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be a positive integer, got {text}')
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2 ** 31:
        raise argparse.ArgumentTypeError(f'must be an integer from 0 to 2**31-1, got {text}')
    return value


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'must be a finite number, got {text}')
    return value


def _nonnegative_float(text: str) -> float:
    value = _finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'must be >= 0, got {text}')
    return value


_NAMESPACE_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


def _namespace(text: str) -> str:
    tokens = [token for token in text.split('/') if token]
    if not all(_NAMESPACE_TOKEN.fullmatch(token) for token in tokens) or '//' in text.strip('/'):
        raise argparse.ArgumentTypeError(
            f'--namespace: {text!r} is not a ROS namespace (tokens of letters, digits and _, '
            f'not starting with a digit, separated by /)')
    return '/' + '/'.join(tokens)


def _add_tuning_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--algorithm', choices=('ipso', 'pso'), default=None,
                        help='optimizer variant (default: the params file, else ipso)')
    parser.add_argument('--compare', action='store_true',
                        help='also run the other variant with the same seed and draw both '
                             'convergence curves on one figure')
    parser.add_argument('--generations', type=_positive_int, default=None,
                        help='generations N (default: params file, else 50, Table 1)')
    parser.add_argument('--particles', type=_positive_int, default=None,
                        help='particles L (default: params file, else 6, Table 1)')
    parser.add_argument('--seed', type=_nonnegative_int, default=None,
                        help='random seed, 0 .. 2**31-1 (default: params file, else 0)')
    parser.add_argument('--params-file', type=Path, default=None,
                        help='ROS 2 parameters YAML (default: the installed config/table.yaml)')
    parser.add_argument('--namespace', type=_namespace, default='/', metavar='NS',
                        help='the table\'s namespace: its graph runs there (online) and the '
                             'params file\'s entries apply to its nodes there (default: /)')
    parser.add_argument('--out', type=Path, default=None,
                        help='run directory (default: runs/<timestamp>)')
    parser.add_argument('--no-figures', action='store_true',
                        help='skip the before/after evaluation circles and the figures')
    parser.add_argument('--min-gain-margin', type=_nonnegative_float, default=None,
                        metavar='DB',
                        help='least gain margin of every loop [dB], predicted from both axes\' '
                             'frequency responses (measured first) before a candidate runs; a '
                             'candidate below is unsafe and never set (default: the tuner\'s '
                             'min_gain_margin_db, 0 = off)')
    parser.add_argument('--min-phase-margin', type=_nonnegative_float, default=None,
                        metavar='DEG',
                        help='least phase margin of every loop [deg], as --min-gain-margin '
                             '(default: the tuner\'s min_phase_margin_deg, 0 = off)')
    parser.add_argument('--stop-when-stalled', type=_nonnegative_int, default=None,
                        metavar='G',
                        help='stop once the best fitness improved by less than '
                             '--stall-tolerance over the last G generations (the run is then '
                             'the first generations of the full one; docs/benchmarks.md: the '
                             'machine time it saves and the fitness it gives up) (default: '
                             'the tuner\'s stop_when_stalled, 0 = off, the fixed budget)')
    parser.add_argument('--stall-tolerance', type=_nonnegative_float, default=None,
                        metavar='FRACTION',
                        help='least relative improvement over G generations that goes on, '
                             'e.g. 0.001 = 0.1 %% (default: the tuner\'s stall_tolerance)')
    parser.add_argument('--resume', type=Path, default=None, metavar='RUN_DIR',
                        help='continue the killed or interrupted run in RUN_DIR from its '
                             'checkpoint.json (algorithm, seed, N and L are the run\'s own)')


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``xy_tune``."""
    parser = argparse.ArgumentParser(
        prog='xy_tune', description='Auto-tune the servo gains of the simulated X-Y feed table '
        'with IPSO (Huang et al., Procedia CIRP 41, 2016) and measure contour error.')
    sub = parser.add_subparsers(dest='command', required=True)

    online = sub.add_parser('online', help='tune in the running ROS 2 node graph')
    _add_tuning_options(online)
    speed = online.add_mutually_exclusive_group()
    speed.add_argument('--real-time-factor', type=_nonnegative_float, default=None,
                       help='simulated time / wall time; 0 = as fast as possible '
                            '(default: --fast)')
    speed.add_argument('--fast', action='store_true',
                       help='real_time_factor 0 with flow control (the default)')
    online.add_argument('--verbose', action='store_true',
                        help='show every node\'s info messages (in one process they are '
                             'quiet but for the tuner\'s; with --processes they go to '
                             'OUT/node_logs/)')
    online.add_argument('--processes', action='store_true',
                        help='start each node as its own OS process (what a launch file does)')
    online.add_argument('--record', type=Path, default=None, metavar='BAG_DIR',
                        help='record the graph topics to a rosbag2 (MCAP) bag')
    online.add_argument('--timeout', type=_nonnegative_float, default=0.0,
                        help='abort the tuning after this many wall seconds (0 = no limit)')

    offline = sub.add_parser('offline', help='tune on the digital twin (no ROS)')
    _add_tuning_options(offline)

    evaluate = sub.add_parser('evaluate', help='run one circle with fixed gains')
    evaluate.add_argument('--gains', type=_finite_float, nargs=6, required=True,
                          metavar=('KXPP', 'KXVP', 'KXVI', 'KYPP', 'KYVP', 'KYVI'),
                          help='the six gains: X then Y, each kpp [1/s], kvp [V*s/mm], '
                               'kvi [V/mm]')
    evaluate.add_argument('--radius', type=_finite_float, default=EVALUATION_RADIUS_MM,
                          help='circle radius [mm] (default 25)')
    evaluate.add_argument('--feed', type=_finite_float, default=EVALUATION_FEED_MM_MIN,
                          help='feed [mm/min] (default 600)')
    evaluate.add_argument('--plant', default='default',
                          help='default | ideal | path to a params YAML')
    evaluate.add_argument('--feedforward', choices=('paper', 'off'), default='paper',
                          help='paper: eq. 4 (kvf = 1, kaf = E), off: none (default: paper)')
    evaluate.add_argument('--out', type=Path, default=None,
                          help='a new or empty directory for metrics.json and samples.csv '
                               '(default: a new runs/<timestamp>)')

    apply = sub.add_parser('apply', help='set a run\'s final gains on the running axis nodes')
    apply.add_argument('run_dir', type=Path, metavar='RUN_DIR',
                       help='a finished run directory (result.json, tuned_params.yaml)')
    apply.add_argument('--namespace', type=_namespace, default='/', metavar='NS',
                       help='the namespace of the table whose axis nodes get the gains '
                            '(default: /)')

    frf = sub.add_parser('frf', help='measure an axis\'s plant frequency response through '
                                     'its axis node')
    frf.add_argument('--axis', choices=('x', 'y'), required=True, help='the axis to measure')
    frf.add_argument('--params-file', type=Path, default=None,
                     help='ROS 2 parameters YAML (default: the installed config/table.yaml)')
    frf.add_argument('--namespace', type=_namespace, default='/', metavar='NS',
                     help='the table\'s namespace (default: /)')
    frf.add_argument('--amplitude', type=_finite_float, default=1.0,
                     help='peak test signal at the drive output [V] (default 1.0)')
    frf.add_argument('--velocity-offset', type=_nonnegative_float, default=0.0, metavar='MM_S',
                     help='measure in passes forth and back at this table speed [mm/s], so '
                          'that the friction slides one way (margin-constrained tuning uses '
                          '20); default 0: at standstill')
    frf.add_argument('--periods', type=_positive_int, default=64,
                     help='multisine periods averaged, 0.512 s each (default 64)')
    frf.add_argument('--seed', type=_nonnegative_int, default=0,
                     help='seed of the test signal\'s phases (default 0)')
    frf.add_argument('--out', type=Path, default=None,
                     help='a new or empty directory for frf.json and frf_bode.png '
                          '(default: a new runs/<timestamp>)')

    report = sub.add_parser('report', help='draw the figures of a run directory or a bag')
    report.add_argument('source', type=Path, help='run directory or rosbag2 bag directory')
    report.add_argument('--out', type=Path, default=None,
                        help='where to write the figures (default: the source directory)')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``xy_tune``; return the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, 'resume', None) is not None:
        if args.compare:
            parser.error('--resume cannot be combined with --compare')
        if args.out is not None and args.out.resolve() != args.resume.resolve():
            parser.error('--resume RUN_DIR continues in RUN_DIR; leave out --out')
        if getattr(args, 'min_gain_margin', None) is not None \
                or getattr(args, 'min_phase_margin', None) is not None:
            parser.error('--resume keeps the run\'s margin limits; leave out --min-gain-margin '
                         'and --min-phase-margin')
        if getattr(args, 'stop_when_stalled', None) is not None \
                or getattr(args, 'stall_tolerance', None) is not None:
            parser.error('--resume keeps the run\'s stall rule; leave out --stop-when-stalled '
                         'and --stall-tolerance')
    try:
        if args.command == 'online':
            from xy_tune import online_run
            return online_run.run(args)
        from xy_tune import offline_run
        if args.command == 'offline':
            return offline_run.run(args)
        if args.command == 'evaluate':
            return offline_run.evaluate(args)
        if args.command == 'apply':
            from xy_tune import apply_run
            return apply_run.apply(args.run_dir, args.namespace)
        if args.command == 'frf':
            from xy_tune import frf_run
            return frf_run.run(args)
        from xy_tune import outputs
        return outputs.report_command(args.source, args.out)
    except (ValueError, OSError, yaml.YAMLError) as error:
        # A bad argument or input file (also one that is no file, or not YAML): one line.
        print(f'xy_tune {args.command}: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt as interruption:
        # 128 + the signal's number, as a shell reports it: 130 for SIGINT, 143 for SIGTERM.
        number = getattr(interruption, 'signal_number', signal.SIGINT)
        print(f'xy_tune {args.command}: interrupted ({signal.Signals(number).name})',
              file=sys.stderr)
        return 128 + number


if __name__ == '__main__':
    sys.exit(main())
