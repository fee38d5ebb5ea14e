#!/usr/bin/env python3
"""Reversal glitch of the default table against friction: simulation vs the stiffness estimate.

Why calibration target 3 of issue 3 (a 5-50 um peak following error with the paper's "before"
gains and eq. 4 feedforward) cannot hold on a believable plant (``docs/plant.md`` §4): with
``kvf = 1`` the steady following error on the slow circle is zero, and what is left is the
friction step at each reversal over the cascade's stiffness,
``AxisParameters.reversal_following_error``. The script scales both Coulomb frictions of the
default table (``config/table.yaml``, whose gains are the paper's "before" gains) and prints the
simulated peak following error per axis on the R = 25 mm, 600 mm/min circle beside that
estimate, then the largest peak any well-damped cascade at the paper's Kpp can have.
"""

from __future__ import annotations

import dataclasses

from contour_eval.metrics import evaluate_contour
from servo_axis_sim.axis_model import AxisParameters
from servo_axis_sim.table_config import load_table_config
from servo_axis_sim.trajectory import CircleTrajectory
from servo_axis_sim.xy_table import simulate_circle

FRICTION_SCALES = (1.0, 3.0, 10.0, 20.0)
"""Factors on motor and table Coulomb friction; 20 makes the friction step about the torque
limit."""
EVALUATION_CIRCLE = CircleTrajectory(radius=25.0, feed=600.0)
DAMPED_RATIO = 2.0
"""Velocity-loop bandwidth over Kpp below which the position loop's damping falls under ~0.7
(damping ~ 0.5 sqrt(bandwidth / Kpp), ``docs/plant.md`` §2)."""


def with_friction(params: AxisParameters, scale: float) -> AxisParameters:
    """Return an axis with both Coulomb frictions multiplied by ``scale``."""
    return dataclasses.replace(
        params, motor_coulomb_friction=scale * params.motor_coulomb_friction,
        table_coulomb_friction=scale * params.table_coulomb_friction)


def largest_damped_peak_per_torque(params: AxisParameters) -> float:
    """
    Return the largest reversal peak per N*m of friction step of a well-damped cascade [mm].

    The stiffness ``Kt kvp kpp`` is smallest at the lowest ``kvp`` that keeps the velocity
    loop ``DAMPED_RATIO`` times faster than ``kpp``: ``kvp Kt = DAMPED_RATIO kpp J / rg``,
    so the peak is at most ``rg / (DAMPED_RATIO kpp^2 J)`` per N*m, whatever the drive's
    torque scaling.
    """
    return 1e3 * params.transmission_ratio_m / (
        DAMPED_RATIO * params.kpp ** 2 * params.total_inertia)


def main() -> None:
    """Print the table of ``docs/plant.md`` §4, target 3."""
    table = load_table_config()
    print(f'{"friction x":>10} {"step X, Y [N*m]":>16} {"simulated peak X, Y [um]":>26} '
          f'{"estimate X, Y [um]":>20}')
    for scale in FRICTION_SCALES:
        axes = {name: with_friction(getattr(table, name), scale) for name in ('x', 'y')}
        scaled = dataclasses.replace(table, **axes)
        gains = [getattr(axes[name], gain) for name in ('x', 'y') for gain in
                 ('kpp', 'kvp', 'kvi')]
        run = simulate_circle(scaled, gains, EVALUATION_CIRCLE)
        metrics = evaluate_contour(run.x_ref, run.y_ref, run.x_feedback, run.y_feedback,
                                   run.center, run.radius)
        steps = [axes[name].reversal_torque_step() for name in ('x', 'y')]
        peaks = [1e3 * float(metrics.follow_error_max_x[0]),
                 1e3 * float(metrics.follow_error_max_y[0])]
        estimates = [1e3 * axes[name].reversal_following_error() for name in ('x', 'y')]
        print(f'{scale:>10.0f} {steps[0]:>7.2f}, {steps[1]:<7.2f} '
              f'{peaks[0]:>12.3f}, {peaks[1]:<12.3f} {estimates[0]:>9.3f}, '
              f'{estimates[1]:<9.3f}{"  (tripped)" if run.tripped[0] else ""}')
    for name in ('x', 'y'):
        params: AxisParameters = getattr(table, name)
        bound = largest_damped_peak_per_torque(params)
        print(f'{name}: a cascade at kpp = {params.kpp:g} 1/s with its velocity loop at least '
              f'{DAMPED_RATIO:g} x faster peaks at most {1e3 * bound:.2f} um per N*m of '
              f'friction step; 5 um needs a step of {5e-3 / bound:.1f} N*m '
              f'(torque limit {params.torque_limit:g} N*m)')


if __name__ == '__main__':
    main()
