r"""
The simulated drive's built-in measurement of its plant's frequency response.

Plain numpy + scipy, no ROS. :class:`DriveMeasurement` runs the measurement protocol of
:mod:`servo_model.measurement` (test signal, drive-rate records, estimator) on an
:class:`servo_axis_sim.axis_model.AxisSimulator` at standstill, the axis node's
``~/measure_frequency_response`` action step by step; :func:`simulate_measurement` runs it at
once on the twin and returns a :class:`FrequencyResponseMeasurement`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servo_axis_sim.axis_model import AxisParameters, AxisSimulator
from servo_model.loop_margins import PlantResponse
from servo_model.measurement import (DEFAULT_PERIOD_SAMPLES, MARGIN_COHERENCE, DriveRateRecord,
                                     FloatArray, coherent_band, estimate_plant_response,
                                     measured_periods, multisine)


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
