#!/usr/bin/env python3
"""Benchmark the feed-axis core: CPU cost per simulated 1 ms sample (issue 3 target < 50 us).

Prints, for the default X axis of ``config/table.yaml`` on a circle:

* the single path as the ``axis_sim`` node uses it: one ``AxisSimulator.run`` call per 1 ms
  command sample, B = 1 (CPU microseconds per sample, Python call overhead included);
* one axis stepped through a long block in one call (B = 1);
* batched throughput in axis-samples per second at B = 1, 6, 60, 600.

CPU time is ``time.process_time`` (all threads of this process); the kernel is single-threaded.
"""

from __future__ import annotations

import time

import numpy as np

from servo_axis_sim.axis_model import AxisSimulator
from servo_axis_sim.table_config import load_table_config
from servo_axis_sim.trajectory import CircleTrajectory


def main() -> None:
    """Run the benchmark and print the numbers."""
    params = load_table_config().x
    circle = CircleTrajectory(radius=10.0, feed=600.0)
    block = circle.samples(0, 4000)
    warm = AxisSimulator(params)
    warm.reset(block.x[0])
    warm.run(block.x[:10], block.vx[:10], block.ax[:10])  # load the compiled kernel

    sim = AxisSimulator(params)
    sim.reset(block.x[0])
    start = time.process_time()
    for k in range(len(block.x)):
        sim.run(block.x[k:k + 1], block.vx[k:k + 1], block.ax[k:k + 1])
    per_call = (time.process_time() - start) / len(block.x)
    print(f'single path, one run() per 1 ms sample (node use): {per_call * 1e6:.1f} us CPU '
          f'per sample ({per_call / 1e-3 * 100:.1f} % of a core at 1 kHz)')

    sim.reset(block.x[0])
    start = time.process_time()
    sim.run(block.x, block.vx, block.ax)
    per_sample = (time.process_time() - start) / len(block.x)
    print(f'single axis, one run() over {len(block.x)} samples: {per_sample * 1e6:.2f} us CPU '
          f'per sample')

    for batch in (1, 6, 60, 600):
        samples = max(400, 240000 // batch)
        sim = AxisSimulator(params, batch_size=batch)
        gains = np.column_stack([np.linspace(300.0, 500.0, batch),
                                 np.linspace(0.03, 0.05, batch), np.full(batch, 0.6)])
        sim.set_gains(gains)
        sim.reset(block.x[0])
        x, v, a = block.x[:samples], block.vx[:samples], block.ax[:samples]
        if samples > len(block.x):
            longer = circle.samples(0, samples)
            x, v, a = longer.x, longer.vx, longer.ax
        start = time.process_time()
        sim.run(x, v, a)
        elapsed = time.process_time() - start
        print(f'batched B = {batch:4d}: {batch * samples / elapsed:,.0f} axis-samples/s '
              f'({elapsed / (batch * samples) * 1e6:.2f} us CPU per axis-sample, '
              f'{params.loop_rate_multiple} drive sub-steps each)')


if __name__ == '__main__':
    main()
