r"""
The plant's frequency response measured as a drive's built-in measurement function does it.

Plain numpy + scipy, no ROS. At standstill, with the position and velocity loops closed, a
broadband test signal is added to the drive output (the torque command) of every drive
sub-step, and the drive output applied, the motor-encoder velocity, the position feedback and
the table position are recorded at the drive rate (:class:`servo_axis_sim.axis_model.
DriveRateRecord`). From these records :func:`estimate_plant_response` estimates the plant as
:class:`servo_axis_sim.loop_margins.PlantResponse` defines it (from the applied drive output),
so :func:`servo_axis_sim.loop_margins.loop_margins` gives the margins of any gains on the
measured plant with the same code as on the modelled one.

Test signal (:func:`multisine`): random-phase multisines of one period of ``period_samples``
drive sub-steps each, flat amplitude on every DFT bin from ``f_min`` to ``f_max``, a new
random phase realization per period. Periodic excitation analysed with a rectangular window of
exactly one period has no leakage; new phases every period turn the response to the nonlinear
parts of the plant (Coulomb and Stribeck friction, quantization) into noise that averages out,
so the estimate converges to the best linear approximation of the plant.

Estimator: the loops are closed, so the drive output ``u`` contains the controller's answer to
the response ``y`` and to its disturbances; the plain H1 estimate ``S_uy / S_uu`` would be
biased by them. The excitation ``r`` is uncorrelated with the disturbances, so the ratio of
cross-spectra ``G = S_ry / S_ru`` (Welch averages, :func:`scipy.signal.csd`) is not (the
indirect, or joint input-output, closed-loop estimate). The coherence of ``u`` and ``y``
(:func:`scipy.signal.coherence`) says where the estimate can be trusted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_axis_sim.axis_model import AxisParameters, AxisSimulator, DriveRateRecord
from servo_axis_sim.loop_margins import LOWEST_FREQUENCY_HZ, PlantResponse

FloatArray = NDArray[np.float64]

DEFAULT_PERIOD_SAMPLES = 4096
"""Drive sub-steps per multisine period: 0.512 s, 1.95 Hz resolution at 8 kHz."""


def measured_periods(periods: int, pass_periods: int,
                     moving: bool) -> tuple[int, list[int], int]:
    """
    Return how a measurement's periods run: how many, which are averaged, periods per pass.

    The periods run in passes; the first period of every pass (the transient from rest, or
    the reversal of a velocity offset) is left out, until ``periods`` are kept. At standstill
    the whole measurement is one pass; in motion the passes have ``pass_periods`` periods and
    their number is even (forth and back end where they began), with one more pass, not
    averaged, when needed.

    Parameters
    ----------
    periods, pass_periods : int
        Periods to keep, and periods per pass in motion.
    moving : bool
        Whether the measurement has a velocity offset.

    Returns
    -------
    (int, list of int, int)
        Periods run, the indices of the kept ones, and periods per pass.

    """
    if not moving:
        return periods + 1, list(range(1, periods + 1)), periods + 1
    passes = math.ceil(periods / (pass_periods - 1))
    passes += passes % 2
    total = passes * pass_periods
    return total, [k for k in range(total) if k % pass_periods][:periods], pass_periods


@dataclass(frozen=True)
class MeasurementSettings:
    """
    How a measurement for margin-constrained tuning is run (docs/plant.md §7a).

    Attributes
    ----------
    output_fraction : float
        Peak test signal as a fraction of the drive's output limit ``torque_limit /
        torque_constant`` [-]: 0.7 = 1.0 V = 5 N*m on the default table (limit 1.44 V), so
        the drive is not driven into its limit by the test signal itself.
    periods : int
        Periods averaged (0.512 s each).
    velocity_offset : float
        Table speed of the passes [mm/s]: above the test signal's own peak speed (11 mm/s
        at 1 V on the default table), so the friction slides one way in every kept period.
    pass_periods : int
        Periods per pass; the first, with the reversal, is left out.

    """

    output_fraction: float = 0.7
    periods: int = 32
    velocity_offset: float = 20.0
    pass_periods: int = 2

    def samples(self, loop_rate_multiple: int,
                period_samples: int = DEFAULT_PERIOD_SAMPLES) -> int:
        """Return how long the measurement runs [command samples], left-out periods included."""
        total = measured_periods(self.periods, self.pass_periods, self.velocity_offset > 0.0)[0]
        return total * period_samples // loop_rate_multiple

    def amplitude(self, torque_limit: float, torque_constant: float) -> float:
        """Return the peak test signal of a drive [V] from its limit [N*m] and scale [N*m/V]."""
        return self.output_fraction * torque_limit / torque_constant

    def as_kwargs(self, params: AxisParameters) -> dict[str, float | int]:
        """Return the settings for ``params`` as :func:`simulate_measurement`'s arguments."""
        return {'amplitude': self.amplitude(params.torque_limit, params.torque_constant),
                'periods': self.periods,
                'velocity_offset': self.velocity_offset, 'pass_periods': self.pass_periods}


TUNING_MEASUREMENT = MeasurementSettings()
"""The measurement margin-constrained tuning runs on each axis: 64 periods, 33 s, 20 mm
passes."""

MARGIN_COHERENCE = 0.9
"""Least coherence of a frequency whose measured response margins are read from [-]."""


@dataclass(frozen=True)
class FrequencyResponseMeasurement:
    """
    A measured plant response with what the measurement saw.

    Attributes
    ----------
    plant : PlantResponse
        The estimate on the excited DFT bins (``f_min`` .. ``f_max``).
    coherence : dict of str to ndarray, shape (F,)
        Coherence of the applied drive output and each output (``motor_velocity``,
        ``position_feedback``, ``table_position``), 0 .. 1.
    peak_motion : float
        Largest excursion of the position feedback from the held position [mm].
    peak_output : float
        Largest absolute applied drive output [V].
    record : DriveRateRecord
        The drive-rate records of every period, the left-out first one included.

    """

    plant: PlantResponse
    coherence: dict[str, FloatArray]
    peak_motion: float
    peak_output: float
    record: DriveRateRecord

    def coherent_plant(self, threshold: float = MARGIN_COHERENCE) -> PlantResponse:
        """Return :func:`coherent_band` of this measurement."""
        return coherent_band(self.plant, self.coherence, threshold)


RIGID_FIT_BINS = 12
"""Lowest coherent bins the rigid-body asymptote below the band is fitted to."""
EXTENSION_POINTS = 60
"""Log-spaced frequencies of the rigid-body asymptote from LOWEST_FREQUENCY_HZ to the band."""


def coherent_band(plant: PlantResponse, coherence: dict[str, FloatArray],
                  threshold: float = MARGIN_COHERENCE) -> PlantResponse:
    """
    Return the plant where it was measured coherently, and its rigid body below that.

    Where the motion the test signal leaves is close to the feedback resolution (at low
    frequencies, under the loops' high gain) the estimate is quantization noise, whose
    scatter around the loop's -180 deg would read as phase crossovers: only the bins whose
    motor-velocity coherence is ``threshold`` or more are kept. Below the lowest of them the
    mechanics is a rigid body, ``G_v = exp(-j w dt) / (E j w)`` (inertia ``E``
    [V*s^2/mm], fitted by least squares to ``1 / G_v`` on the :data:`RIGID_FIT_BINS` lowest
    coherent bins, and the sampling's one sub-step ``dt`` of delay). The viscous damping is
    left out: a band where ``E w`` is far above it cannot read it, and without it the
    asymptote has more phase lag than the plant, the side a margin may err on. The position
    feedback is the velocity's backward-difference integral
    ``P_x = G_v dt / (1 - exp(-j w dt))``. So a loop whose crossover lies below the measured
    band (a very low ``kvp``, a low ``kpp``) is still found, on the measured inertia.
    ``table_position`` is None there.

    Raises
    ------
    ValueError
        When fewer than :data:`RIGID_FIT_BINS` bins are that coherent, or the fit gives no
        positive inertia.

    """
    keep = coherence['motor_velocity'] >= threshold
    if np.count_nonzero(keep) < RIGID_FIT_BINS:
        raise ValueError(f'fewer than {RIGID_FIT_BINS} frequencies with a coherence of '
                         f'{threshold} or more: raise the amplitude or the periods')
    frequency, velocity = plant.frequency_hz[keep], plant.motor_velocity[keep]
    dt = plant.drive_period
    omega = 2.0 * math.pi * frequency[:RIGID_FIT_BINS]
    # The held drive output and the backward-difference velocity delay the sampled response
    # by one sub-step on average: taken out before the fit, put back in the asymptote.
    inverse = np.exp(-1j * omega * dt) / velocity[:RIGID_FIT_BINS]
    inertia = float(np.sum(omega * inverse.imag) / np.sum(omega ** 2))
    if not inertia > 0.0:
        raise ValueError(f'the lowest coherent bins give no positive inertia ({inertia:g})')
    below = np.geomspace(LOWEST_FREQUENCY_HZ, frequency[0], EXTENSION_POINTS + 1)[:-1]
    w = 2.0 * math.pi * below
    rigid = np.exp(-1j * w * dt) / (1j * w * inertia)
    return PlantResponse(
        frequency_hz=np.concatenate([below, frequency]),
        motor_velocity=np.concatenate([rigid, velocity]),
        position_feedback=np.concatenate([rigid * dt / (1.0 - np.exp(-1j * w * dt)),
                                          plant.position_feedback[keep]]),
        table_position=None, drive_period=dt)


def excited_bins(period_samples: int, drive_period: float, f_min: float,
                 f_max: float) -> NDArray[np.int64]:
    """Return the DFT bins of one period that lie in ``[f_min, f_max]`` (never bin 0)."""
    resolution = 1.0 / (period_samples * drive_period)
    low = max(1, math.ceil(f_min / resolution - 1e-9))
    high = min(period_samples // 2 - 1, math.floor(f_max / resolution + 1e-9))
    if high < low:
        raise ValueError(f'no DFT bin of {resolution:.3g} Hz between {f_min} and {f_max} Hz')
    return np.arange(low, high + 1)


def multisine(periods: int, period_samples: int, drive_period: float, f_min: float,
              f_max: float, amplitude: float, rng: np.random.Generator) -> FloatArray:
    """
    Return ``periods`` random-phase multisine periods, one new phase realization each.

    Parameters
    ----------
    periods : int
        Periods (realizations).
    period_samples : int
        Drive sub-steps per period.
    drive_period : float
        Drive sub-step [s].
    f_min, f_max : float
        Band of the excited bins [Hz].
    amplitude : float
        Peak value of every period [V].
    rng : numpy.random.Generator
        Source of the phases.

    Returns
    -------
    ndarray, shape (periods * period_samples,)
        The test signal [V].

    """
    bins = excited_bins(period_samples, drive_period, f_min, f_max)
    spectrum = np.zeros((periods, period_samples // 2 + 1), dtype=np.complex128)
    spectrum[:, bins] = np.exp(2j * math.pi * rng.random((periods, bins.size)))
    waves = np.fft.irfft(spectrum, n=period_samples, axis=1)
    waves *= amplitude / np.max(np.abs(waves), axis=1, keepdims=True)
    return waves.reshape(-1)


def estimate_plant_response(record: DriveRateRecord, excitation: FloatArray,
                            period_samples: int, f_min: float, f_max: float,
                            skip_periods: int = 1, kept_periods: Sequence[int] | None = None
                            ) -> tuple[PlantResponse, dict[str, FloatArray]]:
    """
    Estimate the plant from drive-rate records of a multisine measurement of one axis.

    Parameters
    ----------
    record : DriveRateRecord
        Records of shape (1, n) (one axis).
    excitation : ndarray, shape (n,)
        The test signal added to the drive output [V].
    period_samples : int
        Multisine period [sub-steps]; the Welch segments are exactly one period, unwindowed,
        each with its straight-line trend removed (the ramp of a velocity offset, the
        constant friction torque of a moving axis).
    f_min, f_max : float
        The excited band [Hz].
    skip_periods : int
        Leading periods left out (the transient from standstill); used when
        ``kept_periods`` is None.
    kept_periods : sequence of int, optional
        The periods the estimate averages (e.g. those after each reversal of a velocity
        offset's pass); default: every period after ``skip_periods``.

    Returns
    -------
    (PlantResponse, dict of str to ndarray)
        The estimate on the excited bins and the coherence of each output with the input.

    """
    # Imported here: scipy.signal costs a node process about 1 s of CPU at start-up, and
    # only a finished measurement needs it.
    from scipy import signal

    fs = 1.0 / record.drive_period
    r = np.asarray(excitation, dtype=np.float64)
    if r.size < period_samples or r.size % period_samples \
            or record.applied_output.shape[1] != r.size:
        raise ValueError('the records and the excitation must hold the same whole periods')
    periods = r.size // period_samples
    kept = np.arange(skip_periods, periods) if kept_periods is None \
        else np.asarray(kept_periods, dtype=np.int64)
    if kept.size == 0 or kept.min() < 0 or kept.max() >= periods:
        raise ValueError(f'no period to average, or a kept period outside 0..{periods - 1}')

    def periods_of(values: FloatArray) -> FloatArray:
        return values.reshape(periods, period_samples)[kept].reshape(-1)
    r = periods_of(r)
    u = periods_of(record.applied_output[0])
    outputs = {'motor_velocity': periods_of(record.velocity_feedback[0]),
               'position_feedback': periods_of(record.position_feedback[0]),
               'table_position': periods_of(record.table_position[0])}
    welch = {'fs': fs, 'window': 'boxcar', 'nperseg': period_samples, 'noverlap': 0,
             'detrend': 'linear'}
    bins = excited_bins(period_samples, record.drive_period, f_min, f_max)
    frequency, s_ru = signal.csd(r, u, **welch)
    responses, coherence = {}, {}
    for name, y in outputs.items():
        _, s_ry = signal.csd(r, y, **welch)
        responses[name] = (s_ry / s_ru)[bins]
        coherence[name] = signal.coherence(u, y, **welch)[1][bins]
    plant = PlantResponse(frequency_hz=frequency[bins], motor_velocity=responses['motor_velocity'],
                          position_feedback=responses['position_feedback'],
                          table_position=responses['table_position'],
                          drive_period=record.drive_period)
    return plant, coherence


class DriveMeasurement:
    """
    A measurement on an axis simulator, stepped one multisine period at a time.

    At standstill (``velocity_offset`` 0) the axis holds ``hold_position``; the first period is
    left out (the transient). With a velocity offset the axis moves at ``velocity_offset``
    in passes of ``pass_periods`` periods, forth and back from ``hold_position`` (an even
    number of passes: it ends where it began), and the first period of every pass (the
    reversal) is left out: a drive's measurement with an
    offset, which keeps the friction sliding in one direction so that the estimate is the
    plant of the moving table rather than of one sticking in its friction (docs/plant.md
    §7a). The axis node steps it from a timer (its executor is never blocked for the whole
    measurement); :func:`simulate_measurement` runs it to the end at once.

    Parameters
    ----------
    simulator : AxisSimulator
        One axis (B = 1) at rest, with its gains; it is stepped in place.
    hold_position : float
        The position it holds, or starts its passes from [mm].
    amplitude : float
        Peak test signal [V].
    periods : int
        Periods averaged.
    period_samples : int
        Drive sub-steps per period; a multiple of the simulator's ``loop_rate_multiple``.
    f_min, f_max : float or None
        Excited band [Hz]; ``f_max`` None = 0.9 times the drive's Nyquist frequency.
    velocity_offset : float
        Table speed of the passes [mm/s]; 0 = standstill.
    pass_periods : int
        Periods per pass (at least 2) with a velocity offset.
    rng : numpy.random.Generator
        Phases of the test signal.

    Attributes
    ----------
    kept_periods : list of int
        The periods the estimate averages.
    travel : float
        Length of one pass [mm] (0 at standstill).

    """

    def __init__(self, simulator: AxisSimulator, hold_position: float, *, amplitude: float,
                 periods: int = 16, period_samples: int = DEFAULT_PERIOD_SAMPLES,
                 f_min: float = 10.0, f_max: float | None = None,
                 velocity_offset: float = 0.0, pass_periods: int = 2,
                 rng: np.random.Generator) -> None:
        substeps = simulator.params.loop_rate_multiple
        if simulator.batch_size != 1:
            raise ValueError('a measurement takes one axis (batch_size 1)')
        if period_samples % substeps:
            raise ValueError(f'period_samples must be a multiple of loop_rate_multiple '
                             f'{substeps}')
        if not (math.isfinite(amplitude) and amplitude > 0.0) or periods < 1:
            raise ValueError('amplitude must be positive and periods at least 1')
        if not (math.isfinite(velocity_offset) and velocity_offset >= 0.0) or pass_periods < 2:
            raise ValueError('velocity_offset must be at least 0 and pass_periods at least 2')
        self.drive_period = simulator.sample_period / substeps
        self.f_min = f_min
        self.f_max = 0.45 / self.drive_period if f_max is None else f_max
        self.period_samples = period_samples
        self.periods_total, self.kept_periods, pass_periods = measured_periods(
            periods, pass_periods, velocity_offset > 0.0)
        self.excitation = multisine(self.periods_total, period_samples, self.drive_period,
                                    self.f_min, self.f_max, amplitude, rng)
        samples = period_samples // substeps
        self.velocity_offset = float(velocity_offset)
        self.travel = self.velocity_offset * pass_periods * samples * simulator.sample_period
        self._pass_periods = pass_periods
        self._ramp = np.arange(1, samples + 1) * (self.velocity_offset
                                                  * simulator.sample_period)
        self._start = self._position = float(hold_position)
        self._still = np.zeros(samples)
        self._simulator = simulator
        self._records: list[DriveRateRecord] = []
        self._commanded: list[FloatArray] = []
        self.tripped = False

    @property
    def periods_done(self) -> int:
        """Periods run so far."""
        return len(self._records)

    @property
    def command_samples(self) -> int:
        """Command samples run so far (the machine time of the measurement)."""
        return self.periods_done * self._ramp.size

    @property
    def done(self) -> bool:
        """Whether every period has run, or the drive tripped."""
        return self.tripped or self.periods_done == self.periods_total

    def step(self) -> None:
        """Run the next period."""
        if self.done:
            raise RuntimeError('the measurement is over')
        period = self.periods_done
        direction = 1.0 if (period // self._pass_periods) % 2 == 0 else -1.0
        positions = self._position + direction * self._ramp
        self._position = float(positions[-1])
        start = period * self.period_samples
        trace = self._simulator.run(positions, self._still + direction * self.velocity_offset,
                                    self._still, record=True,
                                    excitation=self.excitation[start:start
                                                               + self.period_samples])
        assert trace.drive_rate is not None
        self._records.append(trace.drive_rate)
        self._commanded.append(positions)
        self.tripped = bool(trace.tripped[0])

    def return_to_start(self, settle_samples: int = 100) -> None:
        """
        Bring an interrupted measurement's axis back where it began, without test signal.

        A ramp at the velocity offset back to the start position, then ``settle_samples``
        at rest there: a path that continues from the start position then finds the axis on
        it. Nothing is recorded.
        """
        distance = self._start - self._position
        if distance == 0.0:
            return
        step = self.velocity_offset * self._simulator.sample_period
        count = max(math.ceil(abs(distance) / step), 1)
        ramp = self._position + distance * np.arange(1, count + 1) / count
        speed = np.full(count, math.copysign(abs(distance) / (count * self._simulator
                                                              .sample_period), distance))
        positions = np.concatenate([ramp, np.full(settle_samples, self._start)])
        velocities = np.concatenate([speed, np.zeros(settle_samples)])
        self._simulator.run(positions, velocities, np.zeros(positions.size))
        self._position = self._start

    def record(self) -> DriveRateRecord:
        """Return the records of the periods run so far, one array each."""
        return DriveRateRecord(*(np.concatenate([getattr(r, name) for r in self._records],
                                                axis=1)
                                 for name in ('applied_output', 'velocity_feedback',
                                              'position_feedback', 'table_position')),
                               drive_period=self.drive_period)

    def result(self) -> FrequencyResponseMeasurement:
        """Return the estimate; call once :attr:`done` (and not tripped)."""
        if not self.done or self.tripped:
            raise RuntimeError('the measurement did not run to its end')
        record = self.record()
        plant, coherence = estimate_plant_response(record, self.excitation,
                                                   self.period_samples, self.f_min,
                                                   self.f_max, kept_periods=self.kept_periods)
        # The excursion from the commanded path: the test signal's motion.
        path = np.repeat(np.concatenate(self._commanded),
                         self._simulator.params.loop_rate_multiple)
        return FrequencyResponseMeasurement(
            plant=plant, coherence=coherence,
            peak_motion=float(np.max(np.abs(record.position_feedback[0] - path))),
            peak_output=float(np.max(np.abs(record.applied_output))), record=record)


def simulate_measurement(params: AxisParameters, *, amplitude: float, periods: int = 16,
                         period_samples: int = DEFAULT_PERIOD_SAMPLES, f_min: float = 10.0,
                         f_max: float | None = None, sample_period: float = 1e-3,
                         velocity_offset: float = 0.0, pass_periods: int = 2,
                         rng: np.random.Generator) -> FrequencyResponseMeasurement:
    """
    Measure the frequency response of a simulated axis, loops closed.

    The axis starts at rest at position 0 with its configured gains (``params.kpp``,
    ``kvp``, ``kvi``) and holds it, or moves in passes with a velocity offset; see
    :class:`DriveMeasurement` for the arguments. ``rng`` gives the test signal's phases, as
    the axis node's ``numpy.random.default_rng(goal.seed)`` does (so the same seed measures with
    the same signal offline and online), and a generator spawned from it the simulator's
    measurement noise.

    Returns
    -------
    FrequencyResponseMeasurement

    Raises
    ------
    RuntimeError
        When the drive trips during the measurement.

    """
    (noise,) = rng.spawn(1)
    simulator = AxisSimulator(params, 1, sample_period=sample_period, rng=noise)
    simulator.reset(0.0)
    measurement = DriveMeasurement(simulator, 0.0, amplitude=amplitude, periods=periods,
                                   period_samples=period_samples, f_min=f_min, f_max=f_max,
                                   velocity_offset=velocity_offset, pass_periods=pass_periods,
                                   rng=rng)
    while not measurement.done:
        measurement.step()
    if measurement.tripped:
        raise RuntimeError(f'the drive tripped during the measurement '
                           f'({simulator.trip_reasons[0]}): lower the amplitude')
    return measurement.result()
