r"""
The drive's cascade closed around a plant's frequency response, and its stability margins.

Plain numpy + scipy, no ROS, no simulator: a shared core of the tuner (the margin screen on a
measured plant) and the simulator (the margins of its modelled plant,
:mod:`servo_axis_sim.model_margins`). Everything is evaluated at the drive rate: the drive
output is held over each drive sub-step ``dt = Ts / loop_rate_multiple`` (125 us at the
defaults), so the plant the controller sees is a discrete-time system in ``z = exp(j w dt)``.

* Plant: a :class:`PlantResponse`, from the applied drive output to the motor-encoder
  velocity, the position feedback and the table, measured
  (:func:`servo_model.measurement.estimate_plant_response`) or modelled
  (:func:`servo_axis_sim.model_margins.model_plant_response`).
* Controller (:func:`loop_responses`), per drive sub-step as in the simulator's kernel:
  velocity feedback ``(1 - z^-1) / dt`` of the sampled motor encoder (already in
  :attr:`PlantResponse.motor_velocity`), computation delay ``z^-1`` (when on), parallel PI
  ``kvp + kvi dt / (1 - z^-1)`` (the integral includes the current error), position loop P
  ``kpp``. Feedforward does not enter the loops.
* Margins (:func:`loop_margins`): velocity loop broken at the drive output (with the position
  loop closed, so that its 0 dB gain margin is the stability limit of the whole cascade;
  ``velocity_loop_alone=True`` opens the position loop, the textbook velocity-loop margin),
  position loop broken at the position feedback with the velocity loop closed; gain margin,
  phase margin, the crossover that sets it, every gain crossover, the sensitivity peak and
  the closed-loop -3 dB bandwidth of each (:class:`LoopMargins`).
  :func:`velocity_loop_cliff` finds the ``kvp`` of a 0 dB gain margin.

Units at the controller: mm, mm/s, V (the drive output, ``torque_constant`` N*m per V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


ComplexArray = NDArray[np.complex128]


DEFAULT_POINTS = 4000
"""Points of the default log frequency grid, 1 Hz to the drive rate's Nyquist frequency."""


LOWEST_FREQUENCY_HZ = 1.0
"""Lowest frequency of the default grid [Hz]."""


_HALF_POWER = 1.0 / math.sqrt(2.0)


@dataclass(frozen=True)
class PlantResponse:
    """
    Frequency response of the plant seen by the drive, from the applied drive output.

    The input is the drive output applied (held) during a drive sub-step [V]; a one-cycle
    computation delay is not part of the plant (the loop functions add it). The outputs are
    sampled at the end of each sub-step, as the kernel measures them. Modelled by
    :func:`model_plant_response`, or measured (e.g. an H1 estimate from excitation records).

    Attributes
    ----------
    frequency_hz : ndarray, shape (F,)
        Frequencies, positive and increasing, at most the Nyquist frequency ``1 / (2 dt)``
        [Hz].
    motor_velocity : ndarray of complex, shape (F,)
        Drive output to the velocity feedback as the drive computes it: the backward difference
        of the sampled motor encoder over ``dt``, as table speed ``rg * omega`` [mm/s per V].
    position_feedback : ndarray of complex, shape (F,)
        Drive output to the position-loop feedback (motor encoder ``rg * theta`` or linear
        scale) [mm per V].
    table_position : ndarray of complex, shape (F,), optional
        Drive output to the true table position [mm per V] (not used by the loops).
    drive_period : float
        Drive sub-step ``dt`` the outputs are sampled at and the controller runs at [s].

    """

    frequency_hz: FloatArray
    motor_velocity: ComplexArray
    position_feedback: ComplexArray
    table_position: ComplexArray | None = None
    drive_period: float = 1e-3 / 8

    def __post_init__(self) -> None:
        """Check shapes and the frequency grid; store read-only arrays."""
        frequency = np.array(self.frequency_hz, dtype=np.float64)
        if frequency.ndim != 1 or frequency.size < 2:
            raise ValueError('frequency_hz must be 1-D with at least two points')
        if not (math.isfinite(self.drive_period) and self.drive_period > 0.0):
            raise ValueError(f'drive_period must be positive, got {self.drive_period}')
        nyquist = 0.5 / self.drive_period
        if not (np.all(np.isfinite(frequency)) and frequency[0] > 0.0
                and np.all(np.diff(frequency) > 0.0) and frequency[-1] <= nyquist * (1 + 1e-9)):
            raise ValueError('frequency_hz must be positive, increasing and at most the '
                             f'Nyquist frequency {nyquist:g} Hz')
        frequency.setflags(write=False)
        object.__setattr__(self, 'frequency_hz', frequency)
        for name in ('motor_velocity', 'position_feedback', 'table_position'):
            value = getattr(self, name)
            if value is None:
                continue
            response = np.array(value, dtype=np.complex128)
            if response.shape != frequency.shape:
                raise ValueError(f'{name} must have the shape of frequency_hz '
                                 f'{frequency.shape}, got {response.shape}')
            response.setflags(write=False)
            object.__setattr__(self, name, response)


@dataclass(frozen=True)
class LoopMargin:
    """
    Stability margins of one loop.

    Attributes
    ----------
    gain_margin_db : float
        ``-20 log10 |L|`` at the phase crossovers (phase of ``L`` falling through -180 deg
        mod 360, see :func:`open_loop_margin`), the smallest [dB]; ``inf`` without one on the
        grid; negative: unstable.
    phase_margin_deg : float
        ``180 deg + phase of L`` (wrapped to (-180, 180]) at the gain crossovers
        (``|L| = 1``), the one of smallest magnitude (the crossing nearest -1) [deg]; ``inf``
        without a gain crossover on the grid.
    crossover_hz : float
        The gain crossover that sets the phase margin (the one with the smallest phase margin,
        which on a loop with a resonance need be neither the first nor the last) [Hz]; ``nan``
        without one.
    bandwidth_hz : float
        Lowest frequency at which the closed loop ``|L / (1 + L)|`` falls below -3 dB [Hz];
        ``inf`` if it does not on the grid, ``nan`` if it is below it at the lowest frequency.
    phase_crossover_hz : float
        Phase crossover frequency at which the gain margin is taken [Hz]; ``nan`` without one.
    gain_crossovers_hz : tuple of float
        Every gain crossover on the grid, increasing [Hz]; a loop gain with a resonance crosses
        0 dB more than once.
    sensitivity_peak : float
        ``Ms = max |1 / (1 + L)|`` on the grid [-] (``1 / Ms`` is the least distance of the
        Nyquist curve from -1); ``inf`` where ``L = -1`` on the grid.

    """

    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float
    bandwidth_hz: float
    phase_crossover_hz: float = math.nan
    gain_crossovers_hz: tuple[float, ...] = ()
    sensitivity_peak: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """Return the margins as plain floats (non-finite values kept as ``inf`` / ``nan``)."""
        return {'gain_margin_db': float(self.gain_margin_db),
                'phase_margin_deg': float(self.phase_margin_deg),
                'crossover_hz': float(self.crossover_hz),
                'bandwidth_hz': float(self.bandwidth_hz),
                'phase_crossover_hz': float(self.phase_crossover_hz),
                'gain_crossovers_hz': [float(f) for f in self.gain_crossovers_hz],
                'sensitivity_peak': float(self.sensitivity_peak)}


@dataclass(frozen=True)
class LoopMargins:
    """
    Margins of both loops of one axis at one gain set.

    Attributes
    ----------
    velocity_loop : LoopMargin
        Loop broken at the drive output (with the position loop closed, unless computed with
        ``velocity_loop_alone``).
    position_loop : LoopMargin
        Loop broken at the position feedback with the velocity loop closed. Meaningful only
        while the velocity loop is stable.

    """

    velocity_loop: LoopMargin
    position_loop: LoopMargin

    def to_dict(self) -> dict[str, dict[str, float]]:
        """Return ``{'velocity_loop': {...}, 'position_loop': {...}}`` of plain floats."""
        return {'velocity_loop': self.velocity_loop.to_dict(),
                'position_loop': self.position_loop.to_dict()}


@dataclass(frozen=True)
class LoopResponses:
    """
    Open- and closed-loop frequency responses for one or several gain sets.

    Every response has shape ``(F,)`` for one gain set or ``(G, F)`` for ``G`` gain sets.

    Attributes
    ----------
    frequency_hz : ndarray, shape (F,)
        Frequencies [Hz].
    velocity_open : ndarray of complex
        Loop gain at the drive output: ``D C_v (G_v + kpp P_x)``, or ``D C_v G_v`` with the
        position loop open (``velocity_loop_alone``) [-].
    velocity_closed : ndarray of complex
        Velocity command to velocity feedback with the position loop open,
        ``D C_v G_v / (1 + D C_v G_v)`` [-].
    position_open : ndarray of complex
        Loop gain at the position feedback with the velocity loop closed,
        ``kpp D C_v P_x / (1 + D C_v G_v)`` [-].
    position_closed : ndarray of complex
        ``position_open / (1 + position_open)``, position command to feedback without
        feedforward [-].

    Notes
    -----
    ``G_v`` is :attr:`PlantResponse.motor_velocity`, ``P_x`` its ``position_feedback``,
    ``C_v = kvp + kvi dt / (1 - z^-1)`` and ``D = z^-1`` with the computation delay, else 1.

    """

    frequency_hz: FloatArray
    velocity_open: ComplexArray
    velocity_closed: ComplexArray
    position_open: ComplexArray
    position_closed: ComplexArray


def frequency_grid(drive_period: float = 1e-3 / 8, points: int = DEFAULT_POINTS,
                   lowest_hz: float = LOWEST_FREQUENCY_HZ) -> FloatArray:
    """
    Return a log-spaced grid from ``lowest_hz`` to the drive rate's Nyquist frequency.

    Parameters
    ----------
    drive_period : float
        Drive sub-step ``dt`` [s].
    points : int
        Number of points ``F``.
    lowest_hz : float
        First frequency [Hz].

    Returns
    -------
    ndarray, shape (F,)
        Frequencies [Hz]; the last one is exactly ``1 / (2 dt)``.

    """
    nyquist = 0.5 / drive_period
    grid = np.logspace(math.log10(lowest_hz), math.log10(nyquist), points)
    grid[-1] = nyquist
    return grid


def loop_responses(plant: PlantResponse, gains: ArrayLike, *, computation_delay: bool = True,
                   velocity_loop_alone: bool = False) -> LoopResponses:
    """
    Return the open and closed loops of the cascade on ``plant`` for one or more gain sets.

    Parameters
    ----------
    plant : PlantResponse
        Modelled or measured plant from the applied drive output.
    gains : array_like, shape (3,) or (G, 3)
        ``[kpp 1/s, kvp V*s/mm, kvi V/mm]``.
    computation_delay : bool
        Whether the drive applies its output one sub-step late (``z^-1``, as the kernel with
        ``computation_delay``); false if ``plant`` already contains that delay.
    velocity_loop_alone : bool
        Break the velocity loop with the position loop open (``D C_v G_v``) instead of the
        whole cascade at the drive output.

    Returns
    -------
    LoopResponses
        Responses of shape (F,) for gains (3,), (G, F) for gains (G, 3).

    """
    values = np.asarray(gains, dtype=np.float64)
    if values.shape[-1:] != (3,) or values.ndim > 2:
        raise ValueError(f'gains must have shape (3,) or (G, 3), got {values.shape}')
    kpp, kvp, kvi = (values[..., i, None] for i in range(3))
    dt = plant.drive_period
    z_inv = np.exp(-2j * math.pi * plant.frequency_hz * dt)
    controller = kvp + kvi * dt / (1.0 - z_inv)
    if computation_delay:
        controller = controller * z_inv
    velocity = controller * plant.motor_velocity
    position = controller * plant.position_feedback
    velocity_closed = velocity / (1.0 + velocity)
    position_open = kpp * position / (1.0 + velocity)
    drive_open = velocity if velocity_loop_alone else velocity + kpp * position
    return LoopResponses(frequency_hz=plant.frequency_hz, velocity_open=drive_open,
                         velocity_closed=velocity_closed, position_open=position_open,
                         position_closed=position_open / (1.0 + position_open))


def open_loop_margin(frequency_hz: FloatArray, open_loop: ComplexArray,
                     closed_loop: ComplexArray | None = None) -> LoopMargin:
    """
    Return gain and phase margins, crossover and bandwidth of one loop.

    Crossings are located between grid points by linear interpolation of ``log |L|`` and the
    unwrapped phase over ``log f``. The gain margin is the smallest among the phase
    crossovers where the phase falls through -180 deg (mod 360) with rising frequency: there
    the Nyquist curve crosses the negative real axis clockwise, and a larger gain that moves
    the crossing beyond -1 adds unstable closed-loop poles. Where the phase rises through
    -180 deg (e.g. out of the -270 deg low-frequency phase of the whole P-PI cascade broken at
    the drive output, ``|L| >> 1`` there) a crossover bounds a gain reduction instead and is
    left out. The last grid point counts as a phase crossover if ``L`` is real and negative
    there (the Nyquist frequency of a discrete loop) and the phase falls into it. The phase
    margin is the one of smallest magnitude among the gain crossovers, the crossing nearest
    -1 (a loop with a resonance can cross 0 dB several times; the worst crossing is neither
    always the first nor the last).

    Parameters
    ----------
    frequency_hz : ndarray, shape (F,)
        Increasing frequencies [Hz].
    open_loop : ndarray of complex, shape (F,)
        Loop gain ``L`` (negative feedback) [-].
    closed_loop : ndarray of complex, shape (F,), optional
        Closed loop for the bandwidth; default ``L / (1 + L)``.

    Returns
    -------
    LoopMargin

    """
    log_f = np.log(frequency_hz)
    magnitude = np.abs(open_loop)
    log_mag = np.log(np.maximum(magnitude, 1e-300))
    phase = np.unwrap(np.angle(open_loop))
    d_log_f = np.diff(log_f)
    # Gain crossovers: log|L| changes sign.
    above = log_mag > 0.0
    index = np.flatnonzero(above[:-1] != above[1:])
    phase_margin = math.inf
    crossover = math.nan
    crossovers: tuple[float, ...] = ()
    if index.size:
        t = log_mag[index] / (log_mag[index] - log_mag[index + 1])
        crossing_phase = phase[index] + t * (phase[index + 1] - phase[index])
        margins = 180.0 - (-np.degrees(crossing_phase)) % 360.0
        crossing_hz = np.exp(log_f[index] + t * d_log_f[index])
        # The worst crossing is the one nearest -1: a crossing at L ~ +1 (phase ~0 deg, the
        # wrapped margin ~ +-180 deg) is the farthest from instability, not the nearest.
        worst = int(np.argmin(np.abs(margins)))
        phase_margin = float(margins[worst])
        crossover = float(crossing_hz[worst])
        crossovers = tuple(float(f) for f in crossing_hz)
    # Phase crossovers: the phase falls through -180 deg + k 360 deg (a rising phase bounds a
    # gain reduction, not an increase).
    turns = (phase + math.pi) / (2.0 * math.pi)
    level = np.floor(turns)
    index = np.flatnonzero(level[1:] < level[:-1])
    candidates_db: list[float] = []
    candidates_hz: list[float] = []
    if index.size:
        target = np.maximum(level[index], level[index + 1])
        t = (target - turns[index]) / (turns[index + 1] - turns[index])
        crossing_mag = log_mag[index] + t * (log_mag[index + 1] - log_mag[index])
        candidates_db.extend(-20.0 / math.log(10.0) * crossing_mag)
        candidates_hz.extend(np.exp(log_f[index] + t * d_log_f[index]))
    last = open_loop[-1]
    if last.real < 0.0 and abs(last.imag) <= 1e-9 * abs(last) and open_loop[-2].imag < 0.0 \
            and not (index.size and index[-1] == open_loop.size - 2):
        candidates_db.append(-20.0 * math.log10(abs(last)))
        candidates_hz.append(float(frequency_hz[-1]))
    gain_margin = math.inf
    phase_crossover = math.nan
    if candidates_db:
        smallest = int(np.argmin(candidates_db))
        gain_margin = float(candidates_db[smallest])
        phase_crossover = float(candidates_hz[smallest])
    closed = open_loop / (1.0 + open_loop) if closed_loop is None else closed_loop
    with np.errstate(divide='ignore'):
        sensitivity_peak = float(np.max(1.0 / np.abs(1.0 + open_loop)))
    return LoopMargin(gain_margin_db=gain_margin, phase_margin_deg=phase_margin,
                      crossover_hz=crossover, bandwidth_hz=_bandwidth(frequency_hz, closed),
                      phase_crossover_hz=phase_crossover, gain_crossovers_hz=crossovers,
                      sensitivity_peak=sensitivity_peak)


def _bandwidth(frequency_hz: FloatArray, closed_loop: ComplexArray) -> float:
    """Return the lowest frequency at which ``|T|`` falls below -3 dB [Hz]."""
    below = np.abs(closed_loop) < _HALF_POWER
    if not below.any():
        return math.inf
    first = int(np.argmax(below))
    if first == 0:
        return math.nan
    log_mag = np.log(np.abs(closed_loop[first - 1:first + 1]) / _HALF_POWER)
    t = log_mag[0] / (log_mag[0] - log_mag[1])
    log_f = np.log(frequency_hz[first - 1:first + 1])
    return float(np.exp(log_f[0] + t * (log_f[1] - log_f[0])))


def loop_margins_batch(plant: PlantResponse, gains: ArrayLike, *,
                       computation_delay: bool = True,
                       velocity_loop_alone: bool = False) -> list[LoopMargins]:
    """
    Return the margins of both loops for ``G`` gain sets on one plant.

    Parameters
    ----------
    plant : PlantResponse
        Modelled or measured plant.
    gains : array_like, shape (G, 3)
        ``[kpp 1/s, kvp V*s/mm, kvi V/mm]`` per gain set.
    computation_delay, velocity_loop_alone : bool
        See :func:`loop_responses`.

    Returns
    -------
    list of LoopMargins
        Length ``G``.

    """
    rows = np.atleast_2d(np.asarray(gains, dtype=np.float64))
    loops = loop_responses(plant, rows, computation_delay=computation_delay,
                           velocity_loop_alone=velocity_loop_alone)
    frequency = plant.frequency_hz
    results = []
    for g in range(rows.shape[0]):
        velocity = open_loop_margin(frequency, loops.velocity_open[g], loops.velocity_closed[g])
        position = open_loop_margin(frequency, loops.position_open[g], loops.position_closed[g])
        results.append(LoopMargins(velocity_loop=velocity, position_loop=position))
    return results


def loop_margins(plant: PlantResponse, gains: ArrayLike, *, computation_delay: bool = True,
                 velocity_loop_alone: bool = False) -> LoopMargins:
    """
    Return the margins of both loops for one gain set on one plant.

    Parameters
    ----------
    plant : PlantResponse
        Modelled or measured plant.
    gains : array_like, shape (3,)
        ``[kpp 1/s, kvp V*s/mm, kvi V/mm]``.
    computation_delay, velocity_loop_alone : bool
        See :func:`loop_responses`.

    Returns
    -------
    LoopMargins

    """
    values = np.asarray(gains, dtype=np.float64)
    if values.shape != (3,):
        raise ValueError(f'gains must have shape (3,), got {values.shape}')
    return loop_margins_batch(plant, values[None], computation_delay=computation_delay,
                              velocity_loop_alone=velocity_loop_alone)[0]


def velocity_loop_cliff(plant: PlantResponse, kpp: float, kvi: float, *,
                        computation_delay: bool = True, velocity_loop_alone: bool = False,
                        bracket: tuple[float, float] = (1e-3, 1.0),
                        scan_points: int = 61, rtol: float = 1e-5) -> float:
    """
    Return the ``kvp`` at which the velocity-loop gain margin falls to 0 dB.

    Scans ``kvp`` log-spaced over ``bracket``; from the first scan point with positive gain
    and phase margins upwards, the first one whose gain margin is not positive brackets the
    cliff, which Brent's method then refines. (The P-PI cascade also has a lower ``kvp``
    limit, on a rigid plant ``kvp (kvi + kvp kpp) = E kpp kvi``; it is not the one sought.)

    Parameters
    ----------
    plant : PlantResponse
        Modelled or measured plant.
    kpp : float
        Position loop gain [1/s].
    kvi : float
        Velocity loop integral gain [V/mm].
    computation_delay, velocity_loop_alone : bool
        See :func:`loop_responses`.
    bracket : tuple of float
        Lowest and highest ``kvp`` searched [V*s/mm] (may exceed the hard gain limits).
    scan_points : int
        Points of the initial scan.
    rtol : float
        Relative tolerance of the result.

    Returns
    -------
    float
        The cliff ``kvp`` [V*s/mm]; ``inf`` if the margin stays positive up to the top of the
        bracket, ``nan`` if it is nowhere positive on the scan.

    """
    def margins(kvp: ArrayLike) -> FloatArray:
        """Gain [dB] and phase [deg] margins, shape (K, 2)."""
        values = np.atleast_1d(np.asarray(kvp, dtype=np.float64))
        rows = np.column_stack([np.full(values.shape, kpp), values, np.full(values.shape, kvi)])
        loops = loop_responses(plant, rows, computation_delay=computation_delay,
                               velocity_loop_alone=velocity_loop_alone)
        found = [open_loop_margin(plant.frequency_hz, row, row) for row in loops.velocity_open]
        return np.array([[m.gain_margin_db, m.phase_margin_deg] for m in found])

    scan = np.geomspace(bracket[0], bracket[1], scan_points)
    scanned = margins(scan)
    stable = np.flatnonzero((scanned[:, 0] > 0.0) & (scanned[:, 1] > 0.0))
    if not stable.size:
        return math.nan
    first = int(stable[0])
    negative = first + np.flatnonzero(~(scanned[first:, 0] > 0.0))
    if not negative.size:
        return math.inf
    high = int(negative[0])
    from scipy import optimize
    return float(optimize.brentq(lambda k: float(margins(k)[0, 0]), float(scan[high - 1]),
                                 float(scan[high]), rtol=rtol, xtol=1e-12))
