#!/usr/bin/env python3
"""Benchmark the loop-margin core: wall time of one uncached ``axis_margins`` evaluation.

What ``test_one_uncached_evaluation_is_fast`` of ``test/test_loop_margins.py`` used to assert
(< 50 ms), as a number to read instead of a timing threshold in the test suite: the X axis of
``config/table_heavy.yaml`` (or ``--params-file``), warmed up once, then evaluated for plants
not in the cache (the table mass changed by 1 kg each time); prints the best and the median of
``--repeat`` evaluations.

Usage: ``python scripts/bench_margins.py [--params-file YAML] [--repeat N]``
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

from servo_axis_sim import model_margins
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> None:
    """Time the uncached evaluations and print the numbers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--params-file', type=Path, default=ROOT / 'config' / 'table_heavy.yaml')
    parser.add_argument('--repeat', type=int, default=5, help='uncached evaluations (default 5)')
    args = parser.parse_args(argv)
    params = load_table_config(args.params_file).x
    model_margins.axis_margins(params)  # imports, first-call set-up, the cache of this plant
    times = []
    for index in range(max(args.repeat, 1)):
        uncached = dataclasses.replace(params, table_mass=params.table_mass + 1.0 + index)
        start = time.perf_counter()
        model_margins.axis_margins(uncached)
        times.append(time.perf_counter() - start)
    print(f'one uncached axis_margins evaluation ({args.params_file.name}, X axis): '
          f'best {min(times) * 1e3:.1f} ms, median {statistics.median(times) * 1e3:.1f} ms '
          f'over {len(times)}')


if __name__ == '__main__':
    main()
