"""
Print what the margin limits buy: tunings over the axis nodes' whole gain ranges, with and
without ``--min-gain-margin 6 --min-phase-margin 30``.

Offline: the full paper tuning (50 x 6) on the default table. Online (in one process, fast
mode): a small one (5 x 4) on the small test circle (R = 2 mm, 2400 mm/min). For each: the
candidates that tripped and that were screened unsafe, the machine time (simulated motion,
measurements included), the final gains' model margins (both loops, both axes: the smallest),
and the contour error of the final gains at the feedback and at the table on the paper's
evaluation circle (R = 25 mm, 600 mm/min). Run: ``source env.sh && ROS_DOMAIN_ID=<id>
python scripts/safe_tuning_comparison.py`` (about a minute); it prints a markdown table.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

from xy_tune import cli
from xy_tune.tuned_params import with_entry_values
from ipso_tuner.run_log import read_result
from ipso_tuner.tuner_config import hard_limit_bounds_section
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]
LIMITS = ['--min-gain-margin', '6', '--min-phase-margin', '30']
LOOPS = ('velocity_loop', 'position_loop')


def _params_files(directory: Path) -> dict[str, Path]:
    text = (ROOT / 'config' / 'table.yaml').read_text()
    small = with_entry_values(text, '/**/trajectory', {'radius': 2.0, 'feed': 2400.0})
    files = {'offline': directory / 'hard_box.yaml', 'online': directory / 'small_hard.yaml'}
    table = load_table_config(ROOT / 'config' / 'table.yaml')
    hard_limits = hard_limit_bounds_section({'x': table.x, 'y': table.y})
    files['offline'].write_text(text + hard_limits)
    files['online'].write_text(small + hard_limits)
    return files


def _row(mode: str, limits: bool, out: Path) -> str:
    # The run's record: an online run's model margins are in its launch.json.
    result = read_result(out)
    after = json.loads((out / 'evaluation.json').read_text())['after']
    records = [json.loads(line) for line in (out / 'evaluations.jsonl').read_text().splitlines()]
    tripped = sum(1 for r in records if r['status'] == 'infeasible')
    unsafe = sum(1 for r in records if r['status'] == 'unsafe')
    margins = result['best']['margins']
    gain = min(margins[a][loop]['gain_margin_db'] for a in 'xy' for loop in LOOPS)
    phase = min(margins[a][loop]['phase_margin_deg'] for a in 'xy' for loop in LOOPS)
    gains = result['best']['gains']
    shown = ' / '.join(f'{a.upper()} {g["kpp"]:.0f}, {g["kvp"]:.3f}, {g["kvi"]:.2f}'
                       for a, g in gains.items())
    return (f'| {mode} | {"6 dB / 30 deg" if limits else "none"} | {result["evaluations"]} | '
            f'{tripped} | {unsafe} | {result["simulated_time_s"]:.0f} | {shown} | '
            f'{gain:.1f} dB / {phase:.0f} deg | '
            f'{after["contour_error_max_mm"] * 1e3:.2f} | '
            f'{after["table"]["contour_error_max_mm"] * 1e3:.2f} |')


def main() -> int:
    """Run the four tunings and print the table."""
    rows = []
    with tempfile.TemporaryDirectory() as name:
        directory = Path(name)
        files = _params_files(directory)
        for mode, sizes in (('offline', []),
                            ('online', ['--fast', '--generations', '5', '--particles', '4'])):
            for limits in (False, True):
                out = directory / f'{mode}_{"safe" if limits else "free"}'
                with contextlib.redirect_stdout(io.StringIO()):  # the runs' own summaries
                    code = cli.main([mode, *sizes, '--seed', '0', '--params-file',
                                     str(files[mode]), '--out', str(out),
                                     *(LIMITS if limits else [])])
                if code != 0:
                    print(f'{mode} tuning failed with exit code {code}', file=sys.stderr)
                    return code
                rows.append(_row(mode, limits, out))
    print('| run | limits | evaluations | tripped | unsafe (never run) | machine time [s] | '
          'final gains (kpp 1/s, kvp V*s/mm, kvi V/mm) | smallest model margins | '
          'max contour error, feedback [um] | at the table [um] |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    print('\n'.join(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
