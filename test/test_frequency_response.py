"""The simulated drive measurement of the plant's frequency response, against the model."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from servo_axis_sim.axis_model import AxisSimulator
from servo_axis_sim.frequency_response import DriveMeasurement, simulate_measurement
from servo_model.measurement import (RIGID_FIT_BINS, TUNING_MEASUREMENT, coherent_band,
                                     estimate_plant_response, excited_bins, multisine)
from servo_axis_sim.model_margins import model_plant_response, without_nonlinear_friction
from servo_model.loop_margins import PlantResponse, loop_margins_batch
from servo_axis_sim.table_config import load_table_config

ROOT = Path(__file__).resolve().parents[1]
TABLES = ('table.yaml', 'table_heavy.yaml')
LIGHT = load_table_config(ROOT / 'config' / 'table.yaml')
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


# --- pinned against hand-built plants and records (mutation testing, issue 27) -------------

def _rigid_measurement(inertia=2.5e-5, bins=60, dt=1.25e-4):
    """A measured plant that is exactly a rigid body with the sampling's one-step delay."""
    frequency = np.geomspace(40.0, 3000.0, bins)
    w = 2.0 * np.pi * frequency
    velocity = np.exp(-1j * w * dt) / (1j * w * inertia)
    plant = PlantResponse(frequency_hz=frequency, motor_velocity=velocity,
                          position_feedback=velocity * dt / (1.0 - np.exp(-1j * w * dt)),
                          drive_period=dt)
    return plant, frequency


def test_below_the_coherent_band_the_rigid_body_is_extended_exactly():
    inertia, dt = 2.5e-5, 1.25e-4
    plant, frequency = _rigid_measurement(inertia, dt=dt)
    band = coherent_band(plant, {'motor_velocity': np.ones(frequency.size)})
    below = band.frequency_hz < frequency[0]
    extension = band.frequency_hz[below]
    np.testing.assert_allclose(extension, np.geomspace(1.0, frequency[0], extension.size + 1)[:-1])
    w = 2.0 * np.pi * extension
    np.testing.assert_allclose(band.motor_velocity[below],
                               np.exp(-1j * w * dt) / (1j * w * inertia), rtol=1e-9)
    np.testing.assert_array_equal(band.frequency_hz[~below], frequency)


def test_the_rigid_fit_needs_its_bins_of_coherent_data_and_says_so():
    plant, frequency = _rigid_measurement()
    coherence = np.zeros(frequency.size)
    coherence[:RIGID_FIT_BINS] = 0.95          # exactly as many as the fit takes: enough
    assert coherent_band(plant, {'motor_velocity': coherence}).frequency_hz[-1] == \
        frequency[RIGID_FIT_BINS - 1]
    coherence[RIGID_FIT_BINS - 1] = 0.5
    with pytest.raises(ValueError, match=f'fewer than {RIGID_FIT_BINS} frequencies with a '
                                         'coherence of 0.9 or more'):
        coherent_band(plant, {'motor_velocity': coherence})


def test_the_estimate_leaves_out_the_first_period_by_default_and_may_keep_it():
    params = without_nonlinear_friction(LIGHT.x)
    measurement = DriveMeasurement(AxisSimulator(params), 0.0, amplitude=1.0, periods=3,
                                   rng=np.random.default_rng(1))
    assert measurement.tripped is False
    while not measurement.done:
        measurement.step()
    assert measurement.tripped is False
    record, r = measurement.record(), measurement.excitation
    args = (record, r, measurement.period_samples, measurement.f_min, measurement.f_max)
    default, _ = estimate_plant_response(*args)
    later, _ = estimate_plant_response(*args, kept_periods=[1, 2, 3])
    every, _ = estimate_plant_response(*args, kept_periods=[0, 1, 2, 3])
    np.testing.assert_array_equal(default.motor_velocity, later.motor_velocity)
    assert not np.allclose(every.motor_velocity, later.motor_velocity, rtol=1e-9)


def test_a_measurement_refuses_no_periods_and_a_zero_amplitude():
    for amplitude, periods in ((1.0, 0), (0.0, 4)):
        with pytest.raises(ValueError, match='amplitude must be positive and periods'):
            DriveMeasurement(AxisSimulator(LIGHT.x), 0.0, amplitude=amplitude,
                             periods=periods, rng=np.random.default_rng(0))


def test_the_simulated_measurement_takes_its_defaults_period_and_noise():
    params = without_nonlinear_friction(LIGHT.x)
    measured = simulate_measurement(params, amplitude=1.0, rng=np.random.default_rng(2))
    # 16 periods kept by default, and one more run first (the transient from rest).
    assert measured.record.applied_output.shape[1] == 17 * 4096
    slow = simulate_measurement(params, amplitude=1.0, periods=2, sample_period=2e-3,
                                rng=np.random.default_rng(2))
    assert slow.plant.drive_period == 2e-3 / params.loop_rate_multiple
    noisy = dataclasses.replace(params, measurement_noise=1e-6)
    assert simulate_measurement(noisy, amplitude=1.0, periods=2,
                                rng=np.random.default_rng(2)).plant.frequency_hz.size


def test_passes_in_motion_go_forth_by_one_travel_and_back():
    params = without_nonlinear_friction(LIGHT.x)
    simulator = AxisSimulator(params)
    measurement = DriveMeasurement(simulator, 0.0, amplitude=0.5, periods=2,
                                   velocity_offset=20.0, pass_periods=2,
                                   rng=np.random.default_rng(4))
    measurement.step()
    measurement.step()    # the end of the first pass: one travel forth
    assert measurement.travel == pytest.approx(20.0 * 2 * 0.512)
    assert simulator.table_position[0] == pytest.approx(measurement.travel, abs=0.05)
    measurement.step()    # into the second pass: back again
    assert simulator.table_position[0] < measurement.travel - 5.0
    # Ended mid-pass: brought back to where it began, at rest.
    measurement.return_to_start()
    assert simulator.table_position[0] == pytest.approx(0.0, abs=0.01)
    trace = simulator.run(np.zeros(50), np.zeros(50), np.zeros(50))
    # At rest: the encoder's velocity moves by at most one count per drive cycle.
    assert np.abs(trace.velocity).max() <= 1.01 * params.screw_lead \
        / params.motor_encoder_counts / (1e-3 / params.loop_rate_multiple)


def test_the_excited_bins_include_a_band_edge_on_a_bin_and_stop_below_nyquist():
    # 100 sub-steps of 1 ms: 10 Hz bins, Nyquist at bin 50 (500 Hz), never excited.
    from servo_model.measurement import excited_bins

    np.testing.assert_array_equal(excited_bins(100, 1e-3, 20.0, 1e4), np.arange(2, 50))
    np.testing.assert_array_equal(excited_bins(100, 1e-3, 15.0, 40.0), [2, 3, 4])


def test_a_multisine_period_of_odd_length_excites_exactly_its_bins_at_the_peak_asked():
    from servo_model.measurement import multisine

    signal = multisine(3, 101, 1e-3, 20.0, 200.0, 0.7, np.random.default_rng(4))
    assert signal.shape == (303,)
    resolution = 1.0 / (101 * 1e-3)
    for period in signal.reshape(3, 101):
        assert np.max(np.abs(period)) == pytest.approx(0.7, rel=1e-12)
        spectrum = np.abs(np.fft.rfft(period))
        excited = np.flatnonzero(spectrum > 1e-9 * spectrum.max())
        expected = np.arange(int(np.ceil(20.0 / resolution)), int(200.0 / resolution) + 1)
        np.testing.assert_array_equal(excited, expected)
        # A flat amplitude on every excited bin.
        np.testing.assert_allclose(spectrum[excited], spectrum[excited][0], rtol=1e-9)


def test_records_of_a_period_and_a_half_are_refused():
    from servo_model.measurement import DriveRateRecord, estimate_plant_response

    record = DriveRateRecord(*(np.zeros((1, 150)) for _ in range(4)), drive_period=1e-3)
    with pytest.raises(ValueError, match='the records and the excitation must hold the same '
                                         'whole periods'):
        estimate_plant_response(record, np.ones(150), 100, 20.0, 200.0)
