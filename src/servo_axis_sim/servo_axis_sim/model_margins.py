r"""
The margins of the modelled axis: its linear plant's response and the cascade closed on it.

Plain numpy + scipy, no ROS. Everything is evaluated at the drive rate: the drive output is
held over each drive sub-step ``dt = Ts / loop_rate_multiple`` (125 us at the defaults), so the
plant the controller sees is a discrete-time system in ``z = exp(j w dt)``.

* Plant (:func:`model_plant_response`): the linear part of the axis, the map the simulator
  steps with (:func:`servo_axis_sim.axis_model.discrete_plant`): torque-command filter,
  current-loop lag, two-mass (or rigid) mechanics with viscous friction, discretized exactly
  with the drive output held over each sub-step (Coulomb and Stribeck friction,
  quantization, saturation and the monitors are left out): the physical plant's, not an
  integrator's. The result is a :class:`servo_model.loop_margins.PlantResponse`, as a
  measurement's.
* Controller and margins: :mod:`servo_model.loop_margins`, the same code as on a measured
  plant; :func:`axis_margins` closes it on the modelled plant.
* Cross-checks for the modelled plant: :func:`closed_loop_state_space` steps like the
  simulator to rounding error, :func:`closed_loop_spectral_radius` gives its stability.

Units at the controller: mm, mm/s, V (the drive output, ``torque_constant`` N*m per V).
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from servo_axis_sim.axis_model import AxisParameters, PLANT_SIZE, PLANT_STATES, discrete_plant
from servo_model.loop_margins import (ComplexArray, FloatArray, LoopMargins, PlantResponse,
                                      frequency_grid, loop_margins, loop_margins_batch,
                                      velocity_loop_cliff)


def drive_period(params: AxisParameters, sample_period: float = 1e-3) -> float:
    """Return the drive sub-step ``dt = sample_period / loop_rate_multiple`` [s]."""
    return sample_period / params.loop_rate_multiple


def plant_state_space(params: AxisParameters,
                      sample_period: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Return the discrete-time linear plant of one drive sub-step.

    The exact zero-order-hold map of the continuous plant over the drive sub-step
    (:func:`servo_axis_sim.axis_model.discrete_plant`, the map the simulator steps with):
    ``s[n+1] = A s[n] + B u[n]`` with ``u`` the drive output applied (held) during the
    sub-step [V], ``y[n] = C s[n]`` sampled at its end; states as
    :data:`servo_axis_sim.axis_model.PLANT_STATES`.

    Parameters
    ----------
    params : AxisParameters
        The axis; Coulomb/Stribeck friction, quantization and saturation are ignored.
    sample_period : float
        Command sample period ``Ts`` [s].

    Returns
    -------
    A : ndarray, shape (6, 6)
    B : ndarray, shape (6,)
    C : ndarray, shape (2, 6)
        Rows: motor encoder ``rg * theta`` [mm] and table position [mm].

    """
    a, b, _ = discrete_plant(params, drive_period(params, sample_period))
    c = np.zeros((2, PLANT_SIZE))
    c[0, PLANT_STATES.index('theta')] = params.transmission_ratio_m * 1e3
    c[1, PLANT_STATES.index('table_x')] = 1e3
    return a, b, c


def _transfer(a: FloatArray, b: FloatArray, c: FloatArray, z: ComplexArray) -> ComplexArray:
    """Evaluate ``C (z I - A)^-1 B`` for every ``z`` (F,): shape (outputs, F)."""
    n = a.shape[0]
    matrices = z[:, None, None] * np.eye(n) - a
    states = np.linalg.solve(matrices, np.broadcast_to(b[:, None], (z.size, n, 1)))
    return (c @ states[..., 0].T).astype(np.complex128)


def without_nonlinear_friction(params: AxisParameters) -> AxisParameters:
    """
    Return the axis without the Coulomb and Stribeck friction the linearized plant leaves out.

    Its simulation is the linear system :func:`model_plant_response` describes, up to
    quantization and saturation (a measurement of it checks the measurement itself).
    """
    return replace(params, motor_coulomb_friction=0.0, table_coulomb_friction=0.0,
                   stribeck_ratio=1.0)


def model_plant_response(params: AxisParameters, frequency_hz: ArrayLike | None = None,
                         sample_period: float = 1e-3) -> PlantResponse:
    """
    Return the modelled plant response seen by the drive (:class:`PlantResponse`).

    Parameters
    ----------
    params : AxisParameters
        The axis (gains and feedforward are not used).
    frequency_hz : array_like, shape (F,), optional
        Frequencies [Hz], at most the drive's Nyquist frequency; default
        :func:`frequency_grid`.
    sample_period : float
        Command sample period ``Ts`` [s]; the drive runs at ``Ts / loop_rate_multiple``.

    Returns
    -------
    PlantResponse
        Drive output to velocity feedback (backward difference of the sampled encoder),
        position feedback and table position.

    """
    dt = drive_period(params, sample_period)
    frequency = frequency_grid(dt) if frequency_hz is None \
        else np.asarray(frequency_hz, dtype=np.float64)
    a, b, c = plant_state_space(params, sample_period)
    z = np.exp(2j * math.pi * frequency * dt)
    encoder, table = _transfer(a, b, c, z)
    velocity = encoder * (1.0 - 1.0 / z) / dt
    feedback = table if params.position_feedback == 'linear_scale' else encoder
    return PlantResponse(frequency_hz=frequency, motor_velocity=velocity,
                         position_feedback=feedback, table_position=table, drive_period=dt)


@functools.lru_cache(maxsize=64)
def _cached_plant(params: AxisParameters, sample_period: float) -> PlantResponse:
    return model_plant_response(params, None, sample_period)


def axis_plant_response(params: AxisParameters, sample_period: float = 1e-3) -> PlantResponse:
    """Return :func:`model_plant_response` on the default grid, cached per axis (read-only)."""
    return _cached_plant(params, float(sample_period))


def _axis_gains(params: AxisParameters, gains: ArrayLike | None) -> FloatArray:
    if gains is None:
        return np.array([params.kpp, params.kvp, params.kvi])
    return np.asarray(gains, dtype=np.float64)


def axis_margins(params: AxisParameters, gains: ArrayLike | None = None,
                 sample_period: float = 1e-3, *,
                 velocity_loop_alone: bool = False) -> LoopMargins:
    """
    Return the margins of both loops of the modelled axis.

    Parameters
    ----------
    params : AxisParameters
        The axis; its ``computation_delay`` is used.
    gains : array_like, shape (3,), optional
        ``(kpp 1/s, kvp V*s/mm, kvi V/mm)``; ``None`` takes the axis's own.
    sample_period : float
        Command sample period ``Ts`` [s].
    velocity_loop_alone : bool
        See :func:`loop_responses`.

    Returns
    -------
    LoopMargins

    """
    return loop_margins(axis_plant_response(params, sample_period),
                        _axis_gains(params, gains), computation_delay=params.computation_delay,
                        velocity_loop_alone=velocity_loop_alone)


def axis_margins_batch(params: AxisParameters, gains: ArrayLike, sample_period: float = 1e-3,
                       **options: Any) -> list[LoopMargins]:
    """
    Return :func:`axis_margins` for ``G`` gain sets, shape (G, 3), in one evaluation.

    ``options`` are those of :func:`loop_margins_batch` but ``computation_delay`` (the axis's).
    """
    return loop_margins_batch(axis_plant_response(params, sample_period), gains,
                              computation_delay=params.computation_delay, **options)


def axis_velocity_loop_cliff(params: AxisParameters, kpp: float | None = None,
                             kvi: float | None = None, sample_period: float = 1e-3,
                             **options: Any) -> float:
    """
    Return :func:`velocity_loop_cliff` of the modelled axis [V*s/mm].

    ``kpp``, ``kvi`` default to the axis's own; ``options`` are the keyword options of
    :func:`velocity_loop_cliff`.
    """
    return velocity_loop_cliff(axis_plant_response(params, sample_period),
                               params.kpp if kpp is None else kpp,
                               params.kvi if kvi is None else kvi,
                               computation_delay=params.computation_delay, **options)


def closed_loop_state_space(params: AxisParameters, gains: ArrayLike | None = None,
                            sample_period: float = 1e-3
                            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Return the whole linearized drive at its sub-step as one discrete-time system.

    Plant (:func:`plant_state_space`), encoder differentiation, PI integral, computation delay
    and position loop, stepped as the kernel steps them: ``q[n+1] = A q[n] + B r[n+1]``,
    ``y[n] = C q[n]``, with ``r`` the position setpoint of the sub-step as the drive
    interpolates it [mm] (velocity and acceleration setpoints zero, no transport delay). The
    state after :meth:`~servo_axis_sim.axis_model.AxisSimulator.reset` at 0 is zero.

    Parameters
    ----------
    params : AxisParameters
        The axis.
    gains : array_like, shape (3,), optional
        ``(kpp 1/s, kvp V*s/mm, kvi V/mm)``; ``None`` takes the axis's own.
    sample_period : float
        Command sample period ``Ts`` [s].

    Returns
    -------
    A : ndarray, shape (N, N)
        ``N = n + 4``: the plant states, then the previous encoder reading [mm], the velocity
        integral [mm], the drive output [V] and the output applied last [V].
    B : ndarray, shape (N,)
    C : ndarray, shape (3, N)
        Rows: position feedback [mm], drive output [V], table position [mm].

    """
    kpp, kvp, kvi = _axis_gains(params, gains)
    a, b, c = plant_state_space(params, sample_period)
    dt = drive_period(params, sample_period)
    encoder = c[0]
    feedback = c[1] if params.position_feedback == 'linear_scale' else c[0]
    n = a.shape[0]
    size = n + 4
    enc, integ, out, prev = n, n + 1, n + 2, n + 3
    applied = np.zeros(size)
    applied[prev if params.computation_delay else out] = 1.0
    plant = np.zeros((n, size))
    plant[:, :n] = a
    plant += np.outer(b, applied)
    encoder_next = encoder @ plant
    error = -kpp * (feedback @ plant) - encoder_next / dt
    error[enc] += 1.0 / dt
    integral_next = error * dt
    integral_next[integ] += 1.0
    a_cl = np.zeros((size, size))
    a_cl[:n] = plant
    a_cl[enc] = encoder_next
    a_cl[integ] = integral_next
    a_cl[out] = kvp * error + kvi * integral_next
    a_cl[prev, out] = 1.0
    b_cl = np.zeros(size)
    b_cl[integ] = kpp * dt
    b_cl[out] = kvp * kpp + kvi * kpp * dt
    c_cl = np.zeros((3, size))
    c_cl[0, :n] = feedback
    c_cl[1, out] = 1.0
    c_cl[2, :n] = c[1]
    return a_cl, b_cl, c_cl


NEGLIGIBLE_KVI = 1e-9
"""A velocity-loop integral gain below this is a P loop for the stability check [V/mm]: it
integrates a nanovolt per millimetre of velocity error, nothing a drive's output resolves."""


def closed_loop_spectral_radius(params: AxisParameters, gains: ArrayLike | None = None,
                                sample_period: float = 1e-3) -> float:
    """
    Return the largest closed-loop eigenvalue magnitude of the linearized drive.

    Of :func:`closed_loop_state_space`; below 1 is stable. An independent check of the
    margins for the modelled plant.

    Parameters
    ----------
    params : AxisParameters
        The axis.
    gains : array_like, shape (3,), optional
        ``(kpp, kvp, kvi)``; ``None`` takes the axis's own.
    sample_period : float
        Command sample period ``Ts`` [s].

    Returns
    -------
    float
        Spectral radius [-] of the states that move the axis.

    Notes
    -----
    With ``kvi = 0`` (a P velocity loop) the velocity integral drives nothing: its column of
    the closed-loop matrix is zero but for its own 1, so the matrix is block triangular and
    that 1 is an eigenvalue of an accumulator no physical quantity sees, not of the motion.
    It is left out; the motion's eigenvalues are those of the other states. The same holds
    below :data:`NEGLIGIBLE_KVI`: there the integral's eigenvalue is 1 - O(kvi) in exact
    arithmetic and 1 +- 1e-16 in floating point (an optimizer clipped to the box's kvi = 0
    proposes 3.7e-15 V/mm), which would call a stable P loop unstable.

    """
    a_cl = closed_loop_state_space(params, gains, sample_period)[0]
    if _axis_gains(params, gains)[2] < NEGLIGIBLE_KVI:
        integral = a_cl.shape[0] - 3  # the state order of closed_loop_state_space
        keep = np.arange(a_cl.shape[0]) != integral
        a_cl = a_cl[np.ix_(keep, keep)]
    return float(np.max(np.abs(np.linalg.eigvals(a_cl))))
