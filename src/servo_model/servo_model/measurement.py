r"""
The measurement protocol of a plant's frequency response, as a drive's built-in function runs it.

Plain numpy + scipy, no ROS, no simulator: a shared core of the axis node that measures (the
simulated drive, :class:`servo_axis_sim.frequency_response.DriveMeasurement`) and the tuner
that reads the records it returns. At standstill, with the position and velocity loops closed, a
broadband test signal is added to the drive output (the torque command) of every drive
sub-step, and the drive output applied, the motor-encoder velocity, the position feedback and
the table position are recorded at the drive rate (:class:`DriveRateRecord`). From these
records :func:`estimate_plant_response` estimates the plant as
:class:`servo_model.loop_margins.PlantResponse` defines it (from the applied drive output),
so :func:`servo_model.loop_margins.loop_margins` gives the margins of any gains on the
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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from servo_model.loop_margins import LOWEST_FREQUENCY_HZ, PlantResponse

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DriveRateRecord:
    """
    What the drive saw at every drive sub-step while it measured.

    E.g. :meth:`servo_axis_sim.axis_model.AxisSimulator.run` with ``record=True``.

    Sub-step ``i = k * M + j`` is the ``j``-th of the ``M = loop_rate_multiple`` sub-steps of
    command sample ``k``. These are the signals a drive's built-in measurement function
    records: the input and outputs of the plant as
    :class:`servo_model.loop_margins.PlantResponse` defines them. NaN from the sub-step after
    an axis tripped on (it takes no more sub-steps).

    Attributes
    ----------
    applied_output : ndarray, shape (B, N * M)
        Drive output held from the end of the sub-step on (the one the mechanics get during
        the next sub-step, after the computation delay when it is on), the excitation
        included [V].
    velocity_feedback : ndarray, shape (B, N * M)
        Motor-encoder velocity feedback at the end of the sub-step, as table speed [mm/s].
    position_feedback : ndarray, shape (B, N * M)
        Position-loop feedback at the end of the sub-step [mm].
    table_position : ndarray, shape (B, N * M)
        True table position at the end of the sub-step [mm].
    drive_period : float
        Sub-step ``dt = Ts / M`` [s].

    """

    applied_output: FloatArray
    velocity_feedback: FloatArray
    position_feedback: FloatArray
    table_position: FloatArray
    drive_period: float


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

    def as_kwargs(self, params: Any) -> dict[str, float | int]:
        """
        Return the settings for a drive as a simulated measurement's arguments.

        ``params`` has the drive's ``torque_limit`` [N*m] and ``torque_constant`` [N*m/V]
        (:class:`servo_axis_sim.axis_model.AxisParameters`;
        :func:`servo_axis_sim.frequency_response.simulate_measurement` takes the result).
        """
        return {'amplitude': self.amplitude(params.torque_limit, params.torque_constant),
                'periods': self.periods,
                'velocity_offset': self.velocity_offset, 'pass_periods': self.pass_periods}


TUNING_MEASUREMENT = MeasurementSettings()
"""The measurement margin-constrained tuning runs on each axis: 64 periods, 33 s, 20 mm
passes."""


MARGIN_COHERENCE = 0.9
"""Least coherence of a frequency whose measured response margins are read from [-]."""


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
