"""The simulated drive measurement of the plant's frequency response, against the model."""

from pathlib import Path

import numpy as np
import pytest

from servo_axis_sim.axis_model import AxisSimulator
from servo_axis_sim.frequency_response import (TUNING_MEASUREMENT, DriveMeasurement,
                                               excited_bins, multisine, simulate_measurement)
from servo_axis_sim.loop_margins import (loop_margins_batch, model_plant_response,
                                         without_nonlinear_friction)
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]
TABLES = ('table.yaml', 'table_heavy.yaml')
AMPLITUDE = 1.0  # peak test signal [V]: 5 N*m on the default table, below its 7.2 N*m peak


def test_the_multisine_excites_exactly_its_band_with_the_given_peak():
    dt = 1e-3 / 8
    wave = multisine(3, 4096, dt, 10.0, 1000.0, 0.7, np.random.default_rng(0))
    periods = wave.reshape(3, 4096)
    np.testing.assert_allclose(np.max(np.abs(periods), axis=1), 0.7)
    spectrum = np.abs(np.fft.rfft(periods, axis=1))
    bins = excited_bins(4096, dt, 10.0, 1000.0)
    # 1 / (4096 * 125 us) = 1.953 Hz: bins 6 (11.7 Hz) to 512 (1000 Hz).
    assert (bins[0], bins[-1]) == (6, 512)
    others = np.setdiff1d(np.arange(spectrum.shape[1]), bins)
    assert np.max(spectrum[:, others]) < 1e-9 * np.max(spectrum)
    # Flat: every excited bin of a period has the same magnitude.
    np.testing.assert_allclose(spectrum[:, bins] / spectrum[:, bins[:1]], 1.0, rtol=1e-9)
    # A new phase realization every period.
    assert not np.allclose(periods[0], periods[1])


def test_the_excitation_is_added_to_the_drive_output_of_every_sub_step():
    params = load_table_config().x
    substeps = params.loop_rate_multiple
    excitation = np.zeros(50 * substeps)
    excitation[7] = 0.3  # one sub-step of sample 0
    runs = []
    for signal in (None, excitation):
        simulator = AxisSimulator(params, 1)
        simulator.reset(0.0)
        runs.append(simulator.run(np.zeros(50), np.zeros(50), np.zeros(50),
                                  excitation=signal, record=True).drive_rate)
    quiet, kicked = runs
    np.testing.assert_array_equal(quiet.applied_output, 0.0)
    # Held from the end of sub-step 7 on, after the computation delay: applied in sub-step 9.
    change = np.flatnonzero(kicked.applied_output[0] != 0.0)
    assert change[0] == 7 + int(params.computation_delay)
    assert kicked.applied_output[0, change[0]] == pytest.approx(0.3)
    assert kicked.drive_period == pytest.approx(1e-3 / substeps)
    assert kicked.applied_output.shape == (1, 50 * substeps)


@pytest.mark.parametrize('table_file', TABLES)
@pytest.mark.parametrize('axis', ['x', 'y'])
def test_the_measured_linear_plant_is_the_model_below_its_axial_mode(table_file, axis):
    table = load_table_config(ROOT / 'config' / table_file)
    params = without_nonlinear_friction(getattr(table, axis))
    measured = simulate_measurement(params, amplitude=AMPLITUDE, periods=64,
                                    rng=np.random.default_rng(3))
    # Within the "micrometres to tens of micrometres" window at standstill.
    assert measured.peak_motion < 0.03
    frequency = measured.plant.frequency_hz
    model = model_plant_response(params, frequency)

    def axial_mode(plant):
        # The table's resonance against the motor: the peak of table / motor position.
        below = frequency <= 1000.0
        ratio = np.abs(plant.table_position / plant.position_feedback)
        return frequency[below][np.argmax(ratio[below])]
    mode = axial_mode(model)
    assert 100.0 < mode < 250.0
    assert axial_mode(measured.plant) == pytest.approx(mode, rel=0.02)
    # Below the mode the loop's coherence is high; at and above it the closed loop's own
    # answer dominates the drive output and the estimate scatters more.
    band = (frequency >= 60.0) & (frequency <= 0.8 * mode)
    for name in ('motor_velocity', 'position_feedback', 'table_position'):
        ratio = getattr(measured.plant, name)[band] / getattr(model, name)[band]
        assert np.max(np.abs(20.0 * np.log10(np.abs(ratio)))) < 0.5, name
        assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 3.0, name
        assert np.min(measured.coherence[name][band]) > 0.9, name


# Candidates from the tuner's hard box: the default gains, stiff and soft velocity loops.
MARGIN_GAINS = np.array([[460.0, 0.03, 0.6], [460.0, 0.06, 0.6], [50.0, 0.02, 0.0],
                         [500.0, 0.1, 1.0], [300.0, 0.045, 0.3], [500.0, 0.02, 1.0]])


def _velocity_loop_margin_errors(measured, params):
    plant = measured.coherent_plant()
    model = model_plant_response(params, plant.frequency_hz)
    errors = []
    for on_measured, on_model in zip(
            loop_margins_batch(plant, MARGIN_GAINS, computation_delay=params.computation_delay),
            loop_margins_batch(model, MARGIN_GAINS, computation_delay=params.computation_delay)):
        errors.append((on_measured.velocity_loop.gain_margin_db
                       - on_model.velocity_loop.gain_margin_db,
                       on_measured.velocity_loop.phase_margin_deg
                       - on_model.velocity_loop.phase_margin_deg))
    return np.array(errors)


@pytest.mark.parametrize('table_file', TABLES)
@pytest.mark.parametrize('axis', ['x', 'y'])
def test_with_a_velocity_offset_the_friction_leaves_the_measured_margins_the_models(
        table_file, axis):
    # The tuning's measurement (TUNING_MEASUREMENT): with the friction of the table file, in
    # passes at 20 mm/s the friction slides one way and the plant is the linear model's.
    params = getattr(load_table_config(ROOT / 'config' / table_file), axis)
    measured = simulate_measurement(params, **TUNING_MEASUREMENT.as_kwargs(params),
                                    rng=np.random.default_rng(3))
    errors = _velocity_loop_margin_errors(measured, params)
    np.testing.assert_array_less(np.abs(errors[:, 0]), 0.5)   # dB
    np.testing.assert_array_less(np.abs(errors[:, 1]), 2.5)   # deg


@pytest.mark.parametrize('axis', ['x', 'y'])
def test_below_the_coherent_band_the_plant_is_the_rigid_body_fitted_to_its_lowest_bins(axis):
    # On the default table (first mode 139-205 Hz, band from 39-47 Hz) the inertia read from
    # the lowest coherent bins is the model's within 1 dB from 15 Hz up; the viscous damping
    # left out adds phase lag only, below a few Hz (docs/plant.md 7a).
    params = getattr(load_table_config(ROOT / 'config' / 'table.yaml'), axis)
    measured = simulate_measurement(params, **TUNING_MEASUREMENT.as_kwargs(params),
                                    rng=np.random.default_rng(3))
    plant = measured.coherent_plant()
    band_start = measured.plant.frequency_hz[measured.coherence['motor_velocity'] >= 0.9][0]
    below = plant.frequency_hz < band_start
    assert np.count_nonzero(below) == 60 and plant.frequency_hz[0] == 1.0
    assert plant.table_position is None
    checked = below & (plant.frequency_hz >= 15.0)
    model = model_plant_response(params, plant.frequency_hz[checked])
    for name in ('motor_velocity', 'position_feedback'):
        ratio = getattr(plant, name)[checked] / getattr(model, name)
        np.testing.assert_array_less(np.abs(20.0 * np.log10(np.abs(ratio))), 1.0)
        np.testing.assert_array_less(np.abs(np.degrees(np.angle(ratio))), 3.0)
    lag = np.degrees(np.angle(plant.motor_velocity[below] / model_plant_response(
        params, plant.frequency_hz[below]).motor_velocity))
    assert np.all(lag < 1.0)


@pytest.mark.parametrize('table_file', TABLES)
def test_a_velocity_loop_crossing_over_below_the_measured_band_is_found_unstable(table_file):
    # kvp 0.001 V*s/mm (the axis node's lowest) with kpp 460 and kvi 0.6: the velocity loop
    # crosses over below the coherent band, unstable on the model; a screen that read only
    # the band would find no crossover and call it safe.
    params = load_table_config(ROOT / 'config' / table_file).x
    measured = simulate_measurement(params, **TUNING_MEASUREMENT.as_kwargs(params),
                                    rng=np.random.default_rng(2))
    soft = [460.0, 0.001, 0.6]
    on_model = loop_margins_batch(model_plant_response(params), [soft],
                                  computation_delay=params.computation_delay)[0]
    on_measured = loop_margins_batch(measured.coherent_plant(), [soft],
                                     computation_delay=params.computation_delay)[0]
    assert on_model.velocity_loop.phase_margin_deg < 0.0
    assert on_measured.velocity_loop.phase_margin_deg == pytest.approx(
        on_model.velocity_loop.phase_margin_deg, abs=5.0)


def test_at_standstill_the_friction_makes_the_phase_margins_optimistic():
    # Why the tuning measures with an offset (docs/plant.md 7a): sticking friction adds
    # damping the moving table does not have, up to tens of degrees of phase margin.
    params = load_table_config(ROOT / 'config' / 'table.yaml').x
    measured = simulate_measurement(params, amplitude=1.0, periods=32,
                                    rng=np.random.default_rng(3))
    errors = _velocity_loop_margin_errors(measured, params)
    assert np.max(errors[:, 1]) > 10.0


def test_the_measurement_s_duration_counts_every_period_run():
    params = load_table_config(ROOT / 'config' / 'table.yaml').x
    simulator = AxisSimulator(params, 1)
    simulator.reset(0.0)
    measurement = DriveMeasurement(simulator, 0.0, **TUNING_MEASUREMENT.as_kwargs(params),
                                   rng=np.random.default_rng(0))
    # 32 kept periods, each after the reversal period of its 2-period pass: 64 periods.
    assert measurement.periods_total == 64
    assert measurement.kept_periods == list(range(1, 64, 2))
    assert TUNING_MEASUREMENT.samples(params.loop_rate_multiple) == 64 * 4096 // 8
    assert measurement.travel == pytest.approx(20.0 * 2 * 0.512)
