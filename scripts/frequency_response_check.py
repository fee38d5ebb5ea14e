"""
Print how the simulated drive measurement of the plant compares with the linearized model.

For both axes of both tables, with the friction of the table file and without Coulomb and
Stribeck friction (the linear plant the model describes): the axial mode of the model and of
the measurement, and the largest magnitude and phase difference of the drive output -> motor
velocity response from 60 Hz to 0.8 times the mode, and from 300 Hz to 1 kHz. Standstill,
loops closed, multisine of 1 V peak, 64 periods of 0.512 s. Then, with the friction on, the
largest difference of the velocity-loop margins of six gain sets between the measured plant
(on its coherent band, with the rigid body below it) and the model, measured as
margin-constrained tuning does (``TUNING_MEASUREMENT``: 0.7 of the drive's output limit,
20 mm/s velocity offset) and the same at standstill. Last, how a 6 dB / 30 deg screen on the
measured plants agrees with one on the model over 400 random gain sets. Run:
``source env.sh && python scripts/frequency_response_check.py`` (about 10 s).
"""

from pathlib import Path

import numpy as np

from servo_axis_sim.frequency_response import simulate_measurement
from servo_model.measurement import MARGIN_COHERENCE, TUNING_MEASUREMENT
from servo_axis_sim.model_margins import model_plant_response, without_nonlinear_friction
from servo_model.loop_margins import loop_margins_batch
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]


def _worst(measured, model, band):
    ratio = measured.motor_velocity[band] / model.motor_velocity[band]
    return (float(np.max(np.abs(20.0 * np.log10(np.abs(ratio))))),
            float(np.max(np.abs(np.degrees(np.angle(ratio))))))


def _axes():
    """Yield (table file, axis, AxisParameters) of both axes of both tables."""
    for table_file in ('table.yaml', 'table_heavy.yaml'):
        table = load_table_config(ROOT / 'config' / table_file)
        for axis in 'xy':
            yield table_file, axis, getattr(table, axis)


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
    coherent = measured.coherence['motor_velocity'] >= MARGIN_COHERENCE
    coherent = measured.plant.frequency_hz[coherent]
    return np.max(np.abs(errors), axis=0), coherent[0]


def _print_margins() -> None:
    print('\ntable        axis  measured at     band from [Hz]  velocity-loop margins, largest '
          '|measured - model| [dB, deg]')
    for table_file, axis, params in _axes():
        tuning = TUNING_MEASUREMENT.as_kwargs(params)
        for where, settings in (('standstill', {**tuning, 'velocity_offset': 0.0}),
                                ('20 mm/s', tuning)):
            measured = simulate_measurement(params, **settings,
                                            rng=np.random.default_rng(3))
            (gain, phase), band = _margin_errors(params, measured)
            print(f'{table_file:16s} {axis}  {where:10s}      {band:5.1f}          '
                  f'{gain:5.2f}, {phase:5.1f}')


def _print_screen_agreement() -> None:
    from ipso_tuner.margin_screen import MarginLimits

    limits = MarginLimits(6.0, 30.0)
    rng = np.random.default_rng(0)
    # Log-uniform kvp: the box's low corner, where crossovers fall below the measured band.
    box = np.column_stack([rng.uniform(1.0, 1000.0, 400),
                           np.exp(rng.uniform(np.log(0.001), np.log(0.1), 400)),
                           rng.uniform(0.0, 5.0, 400)])
    print('\n6 dB / 30 deg on 400 random gain sets of the axis nodes\' whole ranges: safe on '
          'the measured plant (20 mm/s) / on the model, and where they disagree the model\'s '
          'worst margin')
    for table_file, axis, params in _axes():
        measured = simulate_measurement(params, **TUNING_MEASUREMENT.as_kwargs(params),
                                        rng=np.random.default_rng(2))
        on_measured, on_model = (
            [not limits.violations({axis: m}) for m in loop_margins_batch(
                plant, box, computation_delay=params.computation_delay)]
            for plant in (measured.coherent_plant(), model_plant_response(params)))
        wrong = [i for i, (a, b) in enumerate(zip(on_measured, on_model)) if a and not b]
        model_margins = loop_margins_batch(model_plant_response(params), box[wrong],
                                           computation_delay=params.computation_delay)
        worst = min((min(m.velocity_loop.phase_margin_deg, m.position_loop.phase_margin_deg)
                     for m in model_margins), default=float('nan'))
        print(f'{table_file:16s} {axis}  safe {sum(on_measured):3d} / {sum(on_model):3d}, '
              f'safe only on the measured plant: {len(wrong)} (model phase margin '
              f'down to {worst:.1f} deg), unsafe only on it: '
              f'{sum(b and not a for a, b in zip(on_measured, on_model))}')


def main() -> None:
    """Print one line per table, axis and friction setting."""
    print('table        axis friction  mode model/meas [Hz]  60 Hz..0.8 mode [dB, deg]  '
          '300 Hz..1 kHz [dB, deg]  peak motion [um]')
    for table_file, axis, params in _axes():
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
    _print_screen_agreement()


if __name__ == '__main__':
    main()
