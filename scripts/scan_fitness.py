#!/usr/bin/env python3
"""Scan eq. 11 fitness and max contour error over the paper's bounds (issue 3, targets 4-5).

Runs the default table (``config/table.yaml``, or ``--params-file``) with the batched simulator:

1. a grid over (kpp, kvp, kvi), the same gains on X and Y, on the R = 10 mm, 600 mm/min tuning
   circle: eq. 11 fitness (RMS tracking error), plotted to ``docs/fitness_scan.png``;
2. the same grid on the R = 25 mm evaluation circle: max contour error at the feedback and at
   the table (the linear-scale reading of the table position, the ground truth);
3. ``scipy.optimize.differential_evolution`` over all six gains, minimizing the max contour
   error on the R = 25 mm circle (vectorized: one batched simulation per generation).

Prints the numbers quoted in ``docs/plant.md``. Takes a few minutes on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time
from pathlib import Path

import matplotlib
import numpy as np
from scipy.optimize import differential_evolution

from contour_eval.metrics import evaluate_contour
from servo_axis_sim.table_config import TableConfig, load_table_config
from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.xy_table import simulate_circle

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)

BOUNDS = [(50.0, 500.0), (0.02, 0.06), (0.0, 1.0)] * 2
"""The paper's Table 1 box for kxpp, kxvp, kxvi, kypp, kyvp, kyvi."""
BEFORE = np.array([460.0, 0.03, 0.6, 460.0, 0.04, 0.56])
CORNER = np.array([high for _, high in BOUNDS])
KPP = np.array([50.0, 100.0, 200.0, 300.0, 400.0, 460.0, 500.0])
KVP = np.linspace(0.02, 0.06, 9)
KVI = np.array([0.0, 0.5, 1.0])
EVALUATION_CIRCLE = CircleTrajectory(radius=25.0, feed=600.0)


def metrics_of(table, gains, circle):
    """
    Return fitness, max contour error at the feedback and at the table (NaN where tripped).

    Each is an array of shape (B,) [mm] for a batch of six-gain sets on a circle.
    """
    run = simulate_circle(table, gains, circle)
    metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                               run.center, run.radius)
    at_table = evaluate_contour(run.x_ref, run.y_ref, run.x_table, run.y_table,
                                run.center, run.radius)
    return tuple(np.where(run.tripped, np.nan, values) for values in (
        metrics.fitness, metrics.contour_error_max, at_table.contour_error_max))


def um(value_mm: float, decimals: int) -> str:
    """Format a metric in um, or 'tripped' for the NaN of a tripped candidate."""
    return f'{value_mm * 1e3:.{decimals}f} um' if np.isfinite(value_mm) else 'tripped'


def main() -> None:
    """Run the scan, save the plot, print the numbers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', type=Path,
                        default=Path(__file__).resolve().parents[1] / 'docs' / 'fitness_scan.png')
    parser.add_argument('--de-iterations', type=int, default=12)
    parser.add_argument('--seed', type=int, default=3)
    parser.add_argument('--transport-delay', action='store_true',
                        help='switch the one-cycle command delay on on both axes '
                             '(docs/plant.md §4, "Why the default has no transport delay")')
    parser.add_argument('--params-file', type=Path, default=None,
                        help='the table to scan (default: config/table.yaml)')
    args = parser.parse_args()
    table = load_table_config(args.params_file)
    if args.transport_delay:
        table = TableConfig(x=dataclasses.replace(table.x, transport_delay=True),
                            y=dataclasses.replace(table.y, transport_delay=True),
                            trajectory=table.trajectory)
    print(f'transport_delay: {table.x.transport_delay}')
    start = time.perf_counter()

    grid = np.array(list(itertools.product(KPP, KVP, KVI)))
    equal_gains = np.concatenate([grid, grid], axis=1)
    reference = np.vstack([BEFORE, CORNER])
    fitness, _, _ = metrics_of(table, np.vstack([reference, equal_gains]), table.trajectory)
    fit_before, fit_corner, fit_grid = fitness[0], fitness[1], fitness[2:]
    best = int(np.nanargmin(fit_grid))
    # A tripped corner (NaN) is worse than every feasible grid point.
    rank = int(np.sum(fit_grid < fit_corner)) if np.isfinite(fit_corner) \
        else int(np.isfinite(fit_grid).sum())
    print(f'[tuning circle R = {table.trajectory.radius} mm, {table.trajectory.feed} mm/min] '
          f'{len(grid)} grid points (same gains on X and Y), '
          f'{int(np.isnan(fit_grid).sum())} tripped')
    print(f'  fitness before gains {fit_before * 1e3:.5f} um, corner {um(fit_corner, 5)} '
          f'({rank} grid points are better), grid best {fit_grid[best] * 1e3:.5f} um at '
          f'kpp={grid[best, 0]:g} kvp={grid[best, 1]:g} kvi={grid[best, 2]:g}')

    _, contour, table_contour = metrics_of(table, np.vstack([reference, equal_gains]),
                                           EVALUATION_CIRCLE)
    cont_before, cont_corner, cont_grid = contour[0], contour[1], contour[2:]
    best_c = int(np.nanargmin(cont_grid))
    table_grid = table_contour[2:]
    best_t = int(np.nanargmin(table_grid))
    print(f'[evaluation circle R = {EVALUATION_CIRCLE.radius} mm] max contour error at the '
          f'table: before {table_contour[0] * 1e3:.4f} um, corner {um(table_contour[1], 4)}, '
          f'grid best {table_grid[best_t] * 1e3:.4f} um at kpp={grid[best_t, 0]:g} '
          f'kvp={grid[best_t, 1]:g} kvi={grid[best_t, 2]:g}; at the grid fitness optimum '
          f'{table_grid[best] * 1e3:.4f} um '
          f'({100 * (1 - table_grid[best] / table_contour[0]):.0f} % below before)')
    print(f'[evaluation circle R = {EVALUATION_CIRCLE.radius} mm] max contour error: before '
          f'{cont_before * 1e3:.4f} um, corner {um(cont_corner, 4)}, grid best '
          f'{cont_grid[best_c] * 1e3:.4f} um at kpp={grid[best_c, 0]:g} '
          f'kvp={grid[best_c, 1]:g} kvi={grid[best_c, 2]:g} '
          f'({100 * (1 - cont_grid[best_c] / cont_before):.0f} % below before); '
          f'at the grid fitness optimum {cont_grid[best] * 1e3:.4f} um '
          f'({100 * (1 - cont_grid[best] / cont_before):.0f} % below before)')

    def objective(population: np.ndarray) -> np.ndarray:
        _, values, _ = metrics_of(table, population.T, EVALUATION_CIRCLE)
        return np.where(np.isnan(values), 1.0, values)

    population = 8 * len(BOUNDS)
    result = differential_evolution(objective, BOUNDS, maxiter=args.de_iterations, popsize=8,
                                    seed=args.seed, vectorized=True, updating='deferred',
                                    polish=False, tol=0.0)
    print(f'  differential evolution ({result.nit} generations of {population}): '
          f'max contour error '
          f'{result.fun * 1e3:.4f} um ({100 * (1 - result.fun / cont_before):.0f} % below '
          f'before) at {np.array2string(result.x, precision=4)}')

    figure, axes = plt.subplots(1, len(KVI), figsize=(4.2 * len(KVI), 3.8), sharey=True,
                                constrained_layout=True)
    surface = fit_grid.reshape(len(KPP), len(KVP), len(KVI)) * 1e3
    low, high = np.nanmin(surface), np.nanpercentile(surface, 95)
    for index, (axis, kvi) in enumerate(zip(axes, KVI)):
        image = axis.pcolormesh(KVP, KPP, surface[:, :, index], shading='nearest',
                                vmin=low, vmax=high, cmap='viridis')
        axis.set_title(f'kvi = {kvi:g} V/mm (X and Y)')
        axis.set_xlabel('kvp [V*s/mm]')
        axis.plot(CORNER[1], CORNER[0], 'rx', markersize=10, label='corner')
        if kvi == KVI[-1]:
            axis.plot(grid[best, 1], grid[best, 0], 'w*', markersize=12, label='grid best')
        axis.legend(loc='lower left', fontsize=8)
    axes[0].set_ylabel('kpp [1/s]')
    figure.colorbar(image, ax=axes, label='eq. 11 fitness (RMS tracking error) [um]')
    name = args.params_file.stem if args.params_file else 'Default table'
    figure.suptitle(f'{name}, R = {table.trajectory.radius:g} mm at '
                    f'{table.trajectory.feed:g} mm/min (colour clipped at the 95th percentile)')
    args.output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.output, dpi=110)
    print(f'saved {args.output}; {time.perf_counter() - start:.0f} s')


if __name__ == '__main__':
    main()
