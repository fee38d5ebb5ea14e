"""
Where the time of a tuning goes: a profile of the in-process online tuning and of the twin.

Runs ``xy_tune online --fast`` (the graph on one executor in this process) and ``xy_tune
offline`` with the same size under :mod:`cProfile`, sums each function's own time (not
counting the functions it calls) by where its code lives (rclpy and the rmw/rcl bindings, the
simulator kernel, the evaluator, the tuner, numpy, the rest), and the CPU a node process
spends importing its modules. Writes the section "Where the time goes" of
``docs/performance.md`` (between its markers; ``scripts/bench_graph.py`` keeps it) and prints
it. Run: ``source env.sh && ROS_DOMAIN_ID=<id> python scripts/profile_tuning.py`` (about a
minute).
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import json
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from xy_tune import cli

REPO = Path(__file__).resolve().parents[1]
SECTION_START = '<!-- where-the-time-goes:start -->'
SECTION_END = '<!-- where-the-time-goes:end -->'
GROUPS = (
    ('simulator kernel (numba, `_step_kernel`)', ('_step_kernel',)),
    ('waits for worker threads (offline: the kernel in the twin\'s X/Y threads)',
     ("'acquire' of '_thread.lock'",)),
    ('rclpy (executor, entities, message conversion)', ('/rclpy/', '<built-in method rclpy',
                                                        'rclpy._rclpy')),
    ('ROS message classes (interfaces_msgs, std_msgs, ...)',
     ('/interfaces_msgs/', '_msgs/', '/rosidl')),
    ('simulator, the rest (nodes, trajectory, batching)', ('/servo_axis_sim/',)),
    ('evaluator (contour_eval: assembler, metrics, node)', ('/contour_eval/',)),
    ('tuner (ipso_tuner: optimizer, session, node, outputs)', ('/ipso_tuner/',)),
    ('shared helpers (xy_tune_common)', ('/xy_tune_common/',)),
    ('numpy / numba', ('/numpy/', '/numba/', "of 'numpy", 'numpy.')),
    ('matplotlib (figures)', ('/matplotlib/', 'matplotlib.')),
)
REST = 'the rest (Python, scipy, yaml, ...)'
NODE_MODULES = ('servo_axis_sim.axis_sim_node', 'servo_axis_sim.trajectory_node',
                'contour_eval.contour_evaluator_node', 'ipso_tuner.ipso_tuner_node')


def _group(filename: str, name: str) -> str:
    where = f'{filename} {name}'
    for label, keys in GROUPS:
        if any(key in where for key in keys):
            return label
    return REST


def _profile(arguments: list[str]) -> tuple[dict[str, float], float, dict]:
    """Run ``xy_tune`` under cProfile; return own time per group [s], CPU [s], result.json."""
    # CPU time of the process (every thread), not wall time: waits cost nothing.
    profiler = cProfile.Profile(time.process_time)
    before = resource.getrusage(resource.RUSAGE_SELF)
    with contextlib.redirect_stdout(io.StringIO()):
        code = profiler.runcall(cli.main, arguments)
    after = resource.getrusage(resource.RUSAGE_SELF)
    if code != 0:
        raise SystemExit(f'xy_tune {" ".join(arguments)} failed with exit code {code}')
    groups: dict[str, float] = {}
    for (filename, _, name), (_, _, own, _, _) in pstats.Stats(profiler).stats.items():
        label = _group(filename, name)
        groups[label] = groups.get(label, 0.0) + own
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    out = Path(arguments[arguments.index('--out') + 1])
    return groups, cpu, json.loads((out / 'result.json').read_text())


def _import_cpu(module: str) -> float:
    """CPU a fresh interpreter spends importing ``module`` [s] (user + system)."""
    command = [sys.executable, '-c', f'import {module}']
    start = os.times()
    subprocess.run(command, check=True, env=dict(os.environ))
    end = os.times()
    user = end.children_user - start.children_user
    return user + end.children_system - start.children_system


def _section(runs: dict[str, tuple[dict[str, float], float, dict]],
             imports: dict[str, float], arguments: list[str]) -> str:
    lines = [SECTION_START, '## 5. Where the time goes', '',
             f'Written by `scripts/profile_tuning.py` ({time.strftime("%Y-%m-%d")}): '
             f'`xy_tune online --fast` in one process and `xy_tune offline`, '
             f'`{" ".join(arguments)}`, each under cProfile with the process\'s CPU time as '
             'its clock (the profiler slows Python code down, so the shares matter more than '
             "the seconds). Own time: CPU spent in a function's own code, not in those it "
             "calls; a C extension's (rclpy's bindings and executor, the numba kernel) counts "
             'where it is called from, and so does the CPU of threads Python does not see (the '
             'DDS threads; offline the twin\'s X/Y kernel threads, while the main thread waits '
             'for them). With `--no-figures` neither run loads matplotlib.', '']
    labels = [label for label, _ in GROUPS] + [REST]
    header = '| own time in | ' + ' | '.join(f'{mode} [s] | share' for mode in runs) + ' |'
    lines += [header, '|---|' + '---|---|' * len(runs)]
    for label in labels:
        cells = []
        for groups, _, _ in runs.values():
            own = groups.get(label, 0.0)
            cells.append(f'{own:.2f} | {100 * own / sum(groups.values()):.0f} %')
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    lines.append('')
    for mode, (groups, cpu, result) in runs.items():
        evaluations = result['evaluations']
        lines.append(f'- {mode}: {evaluations} evaluations, {cpu:.1f} s of CPU under the '
                     f'profiler, {1e3 * cpu / evaluations:.0f} ms per evaluation; '
                     f'{result["simulated_time_s"]:.0f} s simulated.')
    lines += ['', 'CPU of a fresh interpreter importing each node module (what every node '
              'process pays at start-up; before 2026-12-16 scipy.signal, linalg and optimize '
              'were imported at module level: 2.2-2.4 s for the axis and tuner nodes):', '',
              '| module | import CPU [s] |', '|---|---|']
    lines += [f'| `{module}` | {cpu:.2f} |' for module, cpu in imports.items()]
    online = runs['online'][0]
    ros = sum(online.get(label, 0.0) for label, _ in GROUPS[2:4])
    kernel = online.get(GROUPS[0][0], 0.0)
    lines += ['', f'Online in one process, rclpy and the message classes take '
              f'{100 * ros / sum(online.values()):.0f} % of the own time and the simulator '
              f'kernel {100 * kernel / sum(online.values()):.0f} %: a faster in-process graph '
              'needs fewer, larger messages or fewer callbacks more than a faster kernel.',
              SECTION_END]
    return '\n'.join(lines) + '\n'


def write_section(doc: Path, section: str) -> None:
    """Replace the marked section of ``doc`` (or append it), atomically."""
    text = doc.read_text() if doc.exists() else ''
    if SECTION_START in text and SECTION_END in text:
        head, rest = text.split(SECTION_START, 1)
        tail = rest.split(SECTION_END, 1)[1].lstrip('\n')
        text = head + section + tail
    else:
        text = text.rstrip('\n') + '\n\n' + section
    tmp = doc.with_name(doc.name + '.tmp')
    tmp.write_text(text)
    tmp.replace(doc)


def main() -> int:
    """Profile both runs, measure the imports, write and print the section."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--generations', type=int, default=10)
    parser.add_argument('--particles', type=int, default=6)
    parser.add_argument('--doc', type=Path, default=REPO / 'docs' / 'performance.md')
    args = parser.parse_args()
    size = ['--generations', str(args.generations), '--particles', str(args.particles),
            '--seed', '0', '--no-figures']
    runs = {}
    with tempfile.TemporaryDirectory() as directory:
        for mode, extra in (('online', ['--fast']), ('offline', [])):
            runs[mode] = _profile([mode, *extra, *size, '--out', f'{directory}/{mode}'])
    imports = {module: _import_cpu(module) for module in NODE_MODULES}
    section = _section(runs, imports, size)
    write_section(args.doc, section)
    print(section)
    return 0


if __name__ == '__main__':
    sys.exit(main())
