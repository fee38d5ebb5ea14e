"""
Print how the simulated drive measurement of the plant compares with the linearized model.

For both axes of both tables, with the friction of the table file and without Coulomb and
Stribeck friction (the linear plant the model describes): the axial mode of the model and of
the measurement, and the largest magnitude and phase difference of the drive output -> motor
velocity response from 60 Hz to 0.8 times the mode, and from 300 Hz to 1 kHz. Standstill,
loops closed, multisine of 1 V peak, 64 periods of 0.512 s. Then, with the friction on, the
largest difference of the velocity-loop margins of six gain sets between the measured plant
(on its coherent band) and the model, measured as margin-constrained tuning does
(``TUNING_MEASUREMENT``: 0.7 of the drive's output limit, 20 mm/s velocity offset) and the
same at standstill. Run: ``source env.sh && python
scripts/frequency_response_check.py``.
"""

from pathlib import Path

import numpy as np

from servo_axis_sim.frequency_response import TUNING_MEASUREMENT, simulate_measurement
from servo_axis_sim.loop_margins import (loop_margins_batch, model_plant_response,
                                         without_nonlinear_friction)
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]


def _worst(measured, model, band):
    ratio = measured.motor_velocity[band] / model.motor_velocity[band]
    return (float(np.max(np.abs(20.0 * np.log10(np.abs(ratio))))),
            float(np.max(np.abs(np.degrees(np.angle(ratio))))))


GAIN_SETS = np.array([[460.0, 0.03, 0.6], [460.0, 0.06, 0.6], [50.0, 0.02, 0.0],
                      [500.0, 0.1, 1.0], [300.0, 0.045, 0.3], [500.0, 0.02, 1.0]])
"""kpp 1/s, kvp V*s/mm, kvi V/mm: the default gains, stiff and soft velocity loops."""


def _margin_errors(params, measured):
    plant = measured.coherent_plant()
    model = model_plant_response(params, plant.frequency_hz)
    pairs = zip(loop_margins_batch(plant, GAIN_SETS, computation_delay=params.computation_delay),
                loop_margins_batch(model, GAIN_SETS, computation_delay=params.computation_delay))
    errors = np.array([(a.velocity_loop.gain_margin_db - b.velocity_loop.gain_margin_db,
                        a.velocity_loop.phase_margin_deg - b.velocity_loop.phase_margin_deg)
                       for a, b in pairs])
    return np.max(np.abs(errors), axis=0), plant.frequency_hz[0]


def _print_margins() -> None:
    print('\ntable        axis  measured at     band from [Hz]  velocity-loop margins, largest '
          '|measured - model| [dB, deg]')
    for table_file in ('table.yaml', 'table_heavy.yaml'):
        table = load_table_config(ROOT / 'config' / table_file)
        for axis in 'xy':
            params = getattr(table, axis)
            tuning = TUNING_MEASUREMENT.as_kwargs(params)
            for where, settings in (('standstill', {**tuning, 'velocity_offset': 0.0}),
                                    ('20 mm/s', tuning)):
                measured = simulate_measurement(params, **settings,
                                                rng=np.random.default_rng(3))
                (gain, phase), band = _margin_errors(params, measured)
                print(f'{table_file:16s} {axis}  {where:10s}      {band:5.1f}          '
                      f'{gain:5.2f}, {phase:5.1f}')


def main() -> None:
    """Print one line per table, axis and friction setting."""
    print('table        axis friction  mode model/meas [Hz]  60 Hz..0.8 mode [dB, deg]  '
          '300 Hz..1 kHz [dB, deg]  peak motion [um]')
    for table_file in ('table.yaml', 'table_heavy.yaml'):
        table = load_table_config(ROOT / 'config' / table_file)
        for axis in 'xy':
            params = getattr(table, axis)
            for friction in ('on', 'off'):
                axis_params = params if friction == 'on' \
                    else without_nonlinear_friction(params)
                measured = simulate_measurement(axis_params, amplitude=1.0, periods=64,
                                                rng=np.random.default_rng(3))
                frequency = measured.plant.frequency_hz
                model = model_plant_response(axis_params, frequency)
                below = frequency <= 1000.0
                modes = [frequency[below][np.argmax(np.abs(
                    p.table_position / p.position_feedback)[below])]
                    for p in (model, measured.plant)]
                low = _worst(measured.plant, model,
                             (frequency >= 60.0) & (frequency <= 0.8 * modes[0]))
                high = _worst(measured.plant, model, (frequency >= 300.0) & below)
                print(f'{table_file:16s} {axis}  {friction:3s}      {modes[0]:6.1f} / '
                      f'{modes[1]:6.1f}        {low[0]:5.2f}, {low[1]:5.1f}              '
                      f'{high[0]:5.2f}, {high[1]:5.1f}           '
                      f'{measured.peak_motion * 1e3:5.1f}')
    _print_margins()


if __name__ == '__main__':
    main()
