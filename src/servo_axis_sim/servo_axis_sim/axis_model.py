r"""
One machine-tool feed axis: cascaded P/PI servo drive on a two-mass ball-screw plant.

Plain numpy + one numba kernel, no ROS. The model, its defaults and their sources are in
``docs/plant.md``; in short, per axis and per drive sub-step ``h = Ts / loop_rate_multiple``:

* setpoint: the drive receives one command sample ``(x_r, v_r, a_r)`` per ``Ts`` (1 ms) and
  interpolates linearly from the previous one to it over the sub-steps (so its setpoint reaches
  sample ``k`` at the end of sample ``k``); with ``transport_delay`` it works on the sample
  received one command period earlier (fieldbus cycle);
* position loop (P + velocity feedforward): ``v_c = kpp (x_s - x_fb) + kvf v_s``;
* velocity loop (parallel PI + acceleration feedforward, velocity from the motor encoder by
  backward difference): ``u = kvp (v_c - v_m) + kvi \int (v_c - v_m) dt + kaf a_s``, saturated
  at ``torque_limit / torque_constant`` with conditional integration (anti-windup);
* torque-command filter: first-order low-pass of ``torque_filter_time_constant`` (0 = off);
* current loop: first-order lag of ``current_loop_bandwidth``; motor torque
  ``T = torque_constant * i``;
* mechanics (SI inside the kernel): motor + screw inertia ``J1`` and table mass ``m`` coupled
  by the screw/nut axial stiffness ``k`` and damping ``c`` through ``rg = lead / 2 pi``,
  ``J1 w' = T - rg F - Tf_m(w)``, ``m v' = F - Ff_t(v)``, ``F = k (rg theta - x) + c (rg w - v)``,
  or one rigid body ``J w' = T - Tf_m(w) - rg Ff_t(rg w)`` with ``J = J1 + m rg^2``;
  friction ``T_f(w) = (T_c + (T_s - T_c) exp(-(w/w_s)^2)) tanh(w/w_0) + b w`` per side;
  the linear part (filter, current loop, mechanics with the viscous ``b w``) is stepped by
  its exact zero-order-hold map (:func:`discrete_plant`), the Coulomb/Stribeck part is held
  over each of the ``MECHANICS_STEPS`` steps per drive sub-step and taken implicitly;
* measurement: motor encoder and linear scale quantized to their resolution; optional
  Gaussian noise (from the injected generator) on the position feedback.

The position feedback is the motor encoder or the linear scale (``position_feedback``); the
velocity loop always uses the motor encoder. The drive output is expressed in the paper's
"volts": a scaled torque command of ``torque_constant`` N*m per V (see ``docs/plant.md``).

A following-error monitor trips an axis on a non-finite state, a runaway velocity, a
following error beyond its limit or a drive output held in saturation too long; a tripped axis
stops integrating and holds until :meth:`AxisSimulator.reset`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from servo_model.measurement import DriveRateRecord
from xy_tune_common.names import GAIN_NAMES
from xy_tune_common.param_spec import check_value, field_specs, spec, validate_fields

FloatArray = NDArray[np.float64]

MECHANICS_STEPS = 1
"""Steps of the mechanics per drive sub-step. The linear plant is stepped by its exact hold
map, so the number changes only how often the Coulomb and Stribeck friction is evaluated
(``docs/plant.md`` §1: refining it to 8 changes the contour errors by far less than one encoder
count)."""

CHUNK_SAMPLES = 4096
"""Command samples stepped per kernel call when measurement noise is drawn (bounds memory)."""

TRIP_REASONS = (
    '',
    'non-finite state',
    'runaway velocity above max_velocity',
    'following error above max_following_error',
    'drive output saturated longer than max_saturation_time',
    'RMS motor torque above max_rms_torque (I2t overload)',
)
"""Trip reason text by the kernel's trip code (0 = not tripped)."""

FEEDFORWARD_MODES = ('paper', 'off', 'manual')
POSITION_FEEDBACK_SOURCES = ('linear_scale', 'motor_encoder')


IDEAL_PLANT: dict[str, Any] = dict(
    compliant_screw=False, motor_coulomb_friction=0.0, motor_viscous_friction=0.0,
    table_coulomb_friction=0.0, table_viscous_friction=0.0, current_loop_bandwidth=0.0,
    torque_filter_time_constant=0.0,
    torque_limit=0.0, motor_encoder_counts=0, scale_resolution=0.0, measurement_noise=0.0,
    transport_delay=False, computation_delay=False)
"""Every non-ideality of the axis switched off: the rigid plant of the paper's eq. 1-2."""


@dataclass(frozen=True)
class AxisParameters:
    """
    Plant, drive, feedforward, measurement and monitor parameters of one feed axis.

    The field names are the ``axis_sim`` node's ROS parameters; every field carries its
    description, unit and admissible range (:func:`xy_tune_common.param_spec.spec`). The ranges
    of ``kpp``, ``kvp`` and ``kvi`` are the machine's hard safety limits. Construction validates
    every field and raises ``ValueError`` naming the parameter. The defaults are the X axis of
    the default table (``config/table.yaml``, ``docs/plant.md``).
    """

    # Feedback gains (the tuned parameters).
    kpp: float = field(default=460.0, metadata=spec(
        'Position loop proportional gain', '1/s', 1.0, 1000.0))
    kvp: float = field(default=0.03, metadata=spec(
        'Velocity loop proportional gain', 'V*s/mm', 0.001, 0.1))
    kvi: float = field(default=0.6, metadata=spec(
        'Velocity loop integral gain (parallel PI: kvp + kvi/s)', 'V/mm', 0.0, 5.0))
    # Feedforward.
    feedforward_mode: str = field(default='paper', metadata=spec(
        'Feedforward: paper (eq. 4 from the nominal plant: kvf = 1, kaf = J/(rg*Kt)), off, '
        'or manual (kvf, kaf below)', '', choices=FEEDFORWARD_MODES))
    kvf: float = field(default=1.0, metadata=spec(
        'Velocity feedforward gain, used in manual mode', '-', 0.0, 2.0))
    kaf: float = field(default=0.0, metadata=spec(
        'Acceleration feedforward gain, used in manual mode', 'V*s^2/mm', 0.0, 0.01))
    # Mechanics.
    motor_inertia: float = field(default=1.2e-4, metadata=spec(
        'Rotor inertia of the servo motor (with coupling)', 'kg*m^2', 1e-6, 1.0))
    screw_inertia: float = field(default=7.4e-5, metadata=spec(
        'Ball screw inertia (on the motor side of the axial spring)', 'kg*m^2', 0.0, 1.0))
    table_mass: float = field(default=30.0, metadata=spec(
        'Moving mass driven by the nut (table, or table plus the axis it carries)', 'kg',
        0.1, 10000.0))
    screw_lead: float = field(default=10.0, metadata=spec(
        'Ball screw lead (table travel per motor revolution)', 'mm', 0.1, 100.0))
    compliant_screw: bool = field(default=True, metadata=spec(
        'Model the screw/nut axial compliance (two-mass); false: rigid single body'))
    axial_stiffness: float = field(default=50.0, metadata=spec(
        'Axial stiffness of screw, nut and thrust bearing in series', 'N/um', 1.0, 10000.0))
    axial_damping_ratio: float = field(default=0.03, metadata=spec(
        'Damping ratio of the first axial mode', '-', 0.0, 1.0))
    motor_viscous_friction: float = field(default=1.0e-3, metadata=spec(
        'Viscous friction of motor, bearings and nut', 'N*m*s/rad', 0.0, 10.0))
    motor_coulomb_friction: float = field(default=0.12, metadata=spec(
        'Coulomb friction torque of motor, bearings and nut', 'N*m', 0.0, 100.0))
    table_viscous_friction: float = field(default=100.0, metadata=spec(
        'Viscous friction of the guideways', 'N*s/m', 0.0, 1e6))
    table_coulomb_friction: float = field(default=25.0, metadata=spec(
        'Coulomb friction force of the guideways (rolling guides plus seals)', 'N', 0.0, 1e5))
    stribeck_ratio: float = field(default=1.3, metadata=spec(
        'Static over Coulomb friction (Stribeck peak); 1 = no Stribeck effect', '-', 1.0, 5.0))
    stribeck_velocity: float = field(default=0.5, metadata=spec(
        'Table speed over which the friction falls from static to Coulomb level', 'mm/s',
        1e-3, 100.0))
    friction_smoothing_velocity: float = field(default=0.02, metadata=spec(
        'Table speed of the tanh that smooths the friction sign through zero velocity',
        'mm/s', 1e-4, 10.0))
    # Drive.
    torque_constant: float = field(default=5.0, metadata=spec(
        'Motor torque per unit of drive output (the paper\'s volt is the drive\'s scaled '
        'torque command, see docs/plant.md)', 'N*m/V', 0.01, 1e4))
    torque_limit: float = field(default=7.2, metadata=spec(
        'Peak motor torque (amplifier current limit); 0 = no saturation', 'N*m', 0.0, 1e4))
    torque_filter_time_constant: float = field(default=3.0e-5, metadata=spec(
        'Time constant of the drive\'s first-order low-pass on the torque command, between '
        'the velocity loop and the current loop; 0 = off', 's', 0.0, 0.01))
    current_loop_bandwidth: float = field(default=2000.0, metadata=spec(
        'Bandwidth of the current loop, modelled as a first-order lag; 0 = ideal', 'Hz',
        0.0, 1e5))
    computation_delay: bool = field(default=True, metadata=spec(
        'Apply the drive output one loop cycle after the measurement it is computed from'))
    loop_rate_multiple: int = field(default=8, metadata=spec(
        'Drive position/velocity loop rate as a multiple of the command rate', '-', 1, 64))
    position_feedback: str = field(default='motor_encoder', metadata=spec(
        'Position loop feedback: linear_scale (table) or motor_encoder (velocity loop always '
        'uses the motor encoder)', '', choices=POSITION_FEEDBACK_SOURCES))
    motor_encoder_counts: int = field(default=1048576, metadata=spec(
        'Motor encoder counts per revolution; 0 = no quantization', '1/rev', 0, 2 ** 30))
    scale_resolution: float = field(default=5.0e-5, metadata=spec(
        'Linear scale resolution; 0 = no quantization', 'mm', 0.0, 0.1))
    measurement_noise: float = field(default=0.0, metadata=spec(
        'Standard deviation of Gaussian noise on the position feedback reading', 'mm',
        0.0, 0.1))
    transport_delay: bool = field(default=False, metadata=spec(
        'Apply each command sample one command period late (fieldbus cycle delay)'))
    # Following-error monitor.
    max_following_error: float = field(default=1.0, metadata=spec(
        'Following-error monitor limit', 'mm', 1e-3, 1000.0))
    max_velocity: float = field(default=1000.0, metadata=spec(
        'Runaway monitor: largest admissible motor speed, as table speed', 'mm/s', 1.0, 1e5))
    max_saturation_time: float = field(default=0.2, metadata=spec(
        'Longest time the drive output may stay saturated without a break', 's', 1e-3, 100.0))
    max_rms_torque: float = field(default=4.8, metadata=spec(
        'I2t overload monitor: largest RMS motor torque over overload_time_constant; '
        '0 = off', 'N*m', 0.0, 1000.0))
    overload_time_constant: float = field(default=1.0, metadata=spec(
        'Time constant of the I2t monitor\'s first-order filter of the squared torque', 's',
        1e-3, 1000.0))
    seed: int = field(default=1, metadata=spec(
        'Seed of the measurement-noise generator (used by the node)', '-', 0, 2 ** 31 - 1))

    def __post_init__(self) -> None:
        """Validate every field against its spec (ints given for floats are converted)."""
        validate_fields(self)

    @property
    def transmission_ratio(self) -> float:
        """``rg = lead / (2 pi)``, table travel per motor radian [mm/rad]."""
        return self.screw_lead / (2.0 * math.pi)

    @property
    def transmission_ratio_m(self) -> float:
        """``rg`` in SI units, table travel per motor radian [m/rad]."""
        return self.transmission_ratio * 1e-3

    @property
    def motor_side_inertia(self) -> float:
        """Inertia on the motor side of the axial spring, motor and screw, ``J1`` [kg*m^2]."""
        return self.motor_inertia + self.screw_inertia

    @property
    def total_inertia(self) -> float:
        """Inertia of motor, screw and reflected table mass, ``J1 + m rg^2`` [kg*m^2]."""
        return self.motor_side_inertia + self.table_mass * self.transmission_ratio_m ** 2

    def plant_constant(self) -> float:
        """Return ``E = J / (rg * Kt)`` of the paper's eq. 2 [V*s^2/mm]."""
        return self.total_inertia / (self.transmission_ratio * self.torque_constant)

    def feedforward_gains(self) -> tuple[float, float]:
        """Return ``(kvf [-], kaf [V*s^2/mm])`` in effect for the feedforward mode."""
        if self.feedforward_mode == 'paper':
            return 1.0, self.plant_constant()
        if self.feedforward_mode == 'off':
            return 0.0, 0.0
        return self.kvf, self.kaf

    def ideal(self) -> AxisParameters:
        """Return these parameters with every non-ideality switched off (``IDEAL_PLANT``)."""
        return replace(self, **IDEAL_PLANT)

    def paper_transfer_function(self) -> tuple[list[float], list[float]]:
        """
        Return eq. 1-2, command to feedback, for these gains and feedforward.

        Returns
        -------
        numerator, denominator : list of float
            Polynomial coefficients in ``s``, highest power first (``scipy.signal`` order):
            ``[A, B, C, D]`` and ``[E, F, G, H]`` of the paper, leading zeros of the
            numerator removed.

        """
        kvf, kaf = self.feedforward_gains()
        kpp, kvp, kvi = self.kpp, self.kvp, self.kvi
        numerator = np.trim_zeros([kaf, kvf * kvp, kvi * kvf + kvp * kpp, kpp * kvi], 'f')
        denominator = [self.plant_constant(), kvp, kvi + kvp * kpp, kpp * kvi]
        return [float(c) for c in numerator], denominator

    def axial_mode_frequency(self) -> float:
        """Return the first axial (motor against table) natural frequency [Hz]."""
        stiffness = self.axial_stiffness * 1e6
        return math.sqrt(stiffness * (1.0 / self.table_mass + self.transmission_ratio_m ** 2
                                      / self.motor_side_inertia)) / (2.0 * math.pi)

    def velocity_loop_bandwidth(self, kvp: float | None = None) -> float:
        """Return the rigid-plant velocity-loop bandwidth ``kvp / E`` [Hz]."""
        gain = self.kvp if kvp is None else kvp
        return gain / self.plant_constant() / (2.0 * math.pi)

    def reversal_torque_step(self) -> float:
        """
        Return the Coulomb friction step at a velocity reversal, seen at the motor [N*m].

        Motor and table Coulomb friction change sign together: ``2 (Tc_m + rg Fc_t)``. The
        Stribeck excess is left out: it lasts only while the speed is below
        ``stribeck_velocity``.
        """
        return 2.0 * (self.motor_coulomb_friction
                      + self.transmission_ratio_m * self.table_coulomb_friction)

    def reversal_following_error(self, kpp: float | None = None, kvp: float | None = None,
                                 kvi: float | None = None) -> float:
        """
        Return the quasi-static estimate of the following-error peak at a reversal [mm].

        At a reversal the friction torque steps by :meth:`reversal_torque_step`. Until the
        velocity integrator has taken it over (``kvi / kvp`` is only 10-20 1/s with the
        paper's gains), the position error alone must produce that torque through the
        cascade's stiffness at standstill, ``Kt (kvp kpp + kvi)`` [N*m/mm]: the P position
        loop feeding the PI velocity loop, whose integral of the velocity error is itself a
        position error. Hence ``e = dT / (Kt (kvp kpp + kvi))`` (``docs/plant.md`` §4).

        Parameters
        ----------
        kpp, kvp, kvi : float, optional
            Gains [1/s, V*s/mm, V/mm]; ``None`` takes this axis's own.

        Returns
        -------
        float
            Estimated peak following error [mm].

        """
        kpp = self.kpp if kpp is None else kpp
        kvp = self.kvp if kvp is None else kvp
        kvi = self.kvi if kvi is None else kvi
        return self.reversal_torque_step() / (self.torque_constant * (kvp * kpp + kvi))

    @property
    def gain_limits(self) -> FloatArray:
        """Hard safety limits of ``[kpp, kvp, kvi]``, shape (3, 2): rows of ``(low, high)``."""
        specs = field_specs(type(self))
        return np.array([[specs[n][1].low, specs[n][1].high] for n in GAIN_NAMES])


@dataclass(frozen=True)
class AxisTrace:
    """
    What :meth:`AxisSimulator.run` produced, per axis of the batch and per command sample.

    Attributes
    ----------
    command_position : ndarray, shape (B, N)
        Position command sample as received [mm].
    feedback_position : ndarray, shape (B, N)
        Position feedback (scale or motor encoder, quantized, with noise) at the end of each
        sample [mm].
    following_error : ndarray, shape (B, N)
        ``command_position - feedback_position`` [mm].
    velocity : ndarray, shape (B, N)
        Motor-encoder velocity feedback, as table speed [mm/s].
    drive_output : ndarray, shape (B, N)
        Saturated velocity-loop output (torque command) [V].
    table_position : ndarray, shape (B, N)
        True table position [mm].
    table_scale_position : ndarray, shape (B, N)
        The table position as a linear scale of ``scale_resolution`` reads it (the second
        encoder of a dual-feedback drive, or a grid encoder or ballbar at the table): the
        ground truth the contour is judged by [mm].
    tripped : ndarray, shape (B,)
        Whether each axis is tripped at the end of the run.
    trip_reason : list of str, length B
        Why each axis tripped, ``''`` if it did not.

    """

    command_position: FloatArray
    feedback_position: FloatArray
    following_error: FloatArray
    velocity: FloatArray
    drive_output: FloatArray
    table_position: FloatArray
    table_scale_position: FloatArray
    tripped: NDArray[np.bool_]
    trip_reason: list[str]
    drive_rate: DriveRateRecord | None = None


PLANT_STATES = ('theta', 'omega', 'table_x', 'table_v', 'current', 'torque_filter')
"""The linear plant's state, in this order: motor angle [rad], motor speed [rad/s], table
position [m], table speed [m/s], current [V: torque / torque_constant], torque-command filter
output [V]. They are also the first six entries of the kernel's state vector."""

PLANT_SIZE = len(PLANT_STATES)


@dataclass(frozen=True)
class LinearPlant:
    """
    The continuous-time linear part of one axis, from the drive output to the mechanics.

    ``s' = A s + b u + F f``: ``u`` the drive output applied [V], ``f = [f_m, f_t]`` the
    friction the linear part leaves out (Coulomb and Stribeck; the viscous friction is in
    ``A``): the torque on the motor side [N*m] and the force on the table [N]. On a rigid
    screw both act on the one body (``f_t`` through ``rg``) and ``x = rg theta``,
    ``v = rg omega`` hold at all times. A torque filter of time constant 0 or an ideal current
    loop (bandwidth 0) has no dynamics: its state follows its input at once (``instant``).

    Attributes
    ----------
    a : ndarray, shape (6, 6)
        State matrix, states as :data:`PLANT_STATES` [SI per second].
    b : ndarray, shape (6,)
        Drive-output input [state units per V per second].
    friction : ndarray, shape (6, 2)
        Friction inputs, columns ``f_m`` [per N*m] and ``f_t`` [per N], per second.
    instant : tuple of bool, length 2
        Whether the current and the torque filter follow their input at once.

    """

    a: FloatArray
    b: FloatArray
    friction: FloatArray
    instant: tuple[bool, bool]


def continuous_plant(params: AxisParameters) -> LinearPlant:
    """
    Return the continuous-time linear plant of an axis (:class:`LinearPlant`).

    The drive output passes the torque-command filter ``T_f f' = u - f`` and the current loop
    ``i' = w_c (f - i)`` (each skipped when off); the motor torque ``Kt i`` drives the two-mass
    mechanics of :mod:`servo_axis_sim.axis_model` (or the rigid body) with the viscous
    frictions; the Coulomb and Stribeck friction enter as the inputs ``f``.

    Parameters
    ----------
    params : AxisParameters
        The axis (gains, feedforward, quantization and monitors are not used).

    Returns
    -------
    LinearPlant

    """
    theta, omega, table_x, table_v, current, filtered = range(PLANT_SIZE)
    rg = params.transmission_ratio_m
    a = np.zeros((PLANT_SIZE, PLANT_SIZE))
    b = np.zeros(PLANT_SIZE)
    friction = np.zeros((PLANT_SIZE, 2))
    # What the current loop follows, and what the torque is made of: a row over the state
    # plus a part of the input, as a stage that is off passes its input straight on.
    source, source_in = np.zeros(PLANT_SIZE), 1.0
    filter_instant = params.torque_filter_time_constant == 0.0
    if not filter_instant:
        a[filtered, filtered] = -1.0 / params.torque_filter_time_constant
        b[filtered] = 1.0 / params.torque_filter_time_constant
        source, source_in = np.eye(PLANT_SIZE)[filtered], 0.0
    bandwidth = 2.0 * math.pi * params.current_loop_bandwidth
    current_instant = bandwidth == 0.0
    if current_instant:
        drive, drive_in = source, source_in
    else:
        a[current] = bandwidth * source
        a[current, current] -= bandwidth
        b[current] = bandwidth * source_in
        drive, drive_in = np.eye(PLANT_SIZE)[current], 0.0
    kt = params.torque_constant
    a[theta, omega] = 1.0
    if params.compliant_screw:
        j1 = params.motor_side_inertia
        mass = params.table_mass
        stiffness = params.axial_stiffness * 1e6
        effective_mass = 1.0 / (1.0 / mass + rg * rg / j1)
        damping = 2.0 * params.axial_damping_ratio * math.sqrt(stiffness * effective_mass)
        # F = k (rg theta - x) + c (rg omega - v) as a row over the state.
        force = np.zeros(PLANT_SIZE)
        force[[theta, omega, table_x, table_v]] = (stiffness * rg, damping * rg, -stiffness,
                                                   -damping)
        a[omega] = (kt * drive - rg * force) / j1
        a[omega, omega] -= params.motor_viscous_friction / j1
        b[omega] = kt * drive_in / j1
        friction[omega, 0] = -1.0 / j1
        a[table_x, table_v] = 1.0
        a[table_v] = force / mass
        a[table_v, table_v] -= params.table_viscous_friction / mass
        friction[table_v, 1] = -1.0 / mass
    else:
        inertia = params.total_inertia
        a[omega] = kt * drive / inertia
        a[omega, omega] -= (params.motor_viscous_friction
                            + rg * rg * params.table_viscous_friction) / inertia
        b[omega] = kt * drive_in / inertia
        friction[omega] = (-1.0 / inertia, -rg / inertia)
        a[table_x] = rg * a[theta]
        a[table_v] = rg * a[omega]
        b[table_v] = rg * b[omega]
        friction[table_v] = rg * friction[omega]
    return LinearPlant(a=a, b=b, friction=friction, instant=(current_instant, filter_instant))


def discrete_plant(params: AxisParameters,
                   step: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Return the exact zero-order-hold map of the linear plant over ``step``.

    ``s[n+1] = A s[n] + b u[n] + F f[n]`` with the drive output ``u`` and the friction ``f``
    held over the step: the matrix exponential of the continuous plant
    (:func:`continuous_plant`) augmented by its inputs, so the linear part is the physical
    plant's at the step's ends whatever the step. A stage without dynamics (``instant``) takes
    its input's value at the step's end.

    Parameters
    ----------
    params : AxisParameters
        The axis.
    step : float
        Hold interval [s].

    Returns
    -------
    A : ndarray, shape (6, 6)
    b : ndarray, shape (6,)
    F : ndarray, shape (6, 2)

    """
    plant = continuous_plant(params)
    n = PLANT_SIZE
    block = np.zeros((n + 3, n + 3))
    block[:n, :n] = plant.a * step
    block[:n, n] = plant.b * step
    block[:n, n + 1:] = plant.friction * step
    # Imported here: scipy costs a process that never builds a plant ~0.25 s at start-up.
    from scipy import linalg
    phi = linalg.expm(block)
    a, b, friction = phi[:n, :n], phi[:n, n].copy(), phi[:n, n + 1:].copy()
    current_instant, filter_instant = plant.instant
    filtered, current = PLANT_STATES.index('torque_filter'), PLANT_STATES.index('current')
    if filter_instant:
        a[filtered], b[filtered], friction[filtered] = 0.0, 1.0, 0.0
    if current_instant:
        a[current], b[current], friction[current] = a[filtered], b[filtered], friction[filtered]
    return a, b, friction


def _plant_key(params: AxisParameters) -> tuple[Any, ...]:
    """Return the fields :func:`continuous_plant` reads (not gains, monitors or sensors)."""
    return tuple(getattr(params, name) for name in _PLANT_FIELDS)


_PLANT_FIELDS = ('motor_inertia', 'screw_inertia', 'table_mass', 'screw_lead', 'compliant_screw',
                 'axial_stiffness', 'axial_damping_ratio', 'motor_viscous_friction',
                 'table_viscous_friction', 'torque_constant', 'torque_filter_time_constant',
                 'current_loop_bandwidth')


@functools.lru_cache(maxsize=256)
def _cached_plant_map(key: tuple[Any, ...], step: float) -> FloatArray:
    params = AxisParameters(**dict(zip(_PLANT_FIELDS, key)))
    a, b, friction = discrete_plant(params, step)
    merged = np.column_stack([a, b, friction])
    merged.setflags(write=False)
    return merged


def plant_map(params: AxisParameters, step: float) -> FloatArray:
    """
    Return the kernel's exact hold map ``[A | b | F]`` of :func:`discrete_plant` over ``step``.

    Cached per plant and step (read-only, shape (6, 9)): a twin builds simulators for every
    batch of candidates, which differ in their gains only.
    """
    return _cached_plant_map(_plant_key(params), float(step))


# Layout of the kernel's per-axis state vector: the linear plant first (PLANT_STATES).
_THETA, _OMEGA, _TABLE_X, _TABLE_V, _CURRENT, _FILTER = range(PLANT_SIZE)
_INTEGRAL, _OUTPUT, _ENCODER_PREV, _SP_X, _SP_V, _SP_A = range(6, 12)
_DELAYED_X, _DELAYED_V, _DELAYED_A, _FEEDBACK, _VELOCITY_FB, _SATURATED_TIME = range(12, 18)
_TRIP, _APPLIED, _TORQUE_SQUARED = range(18, 21)
_STATE_SIZE = 21

# Layout of the kernel's constant vector.
(_C_RG, _C_BM, _C_TCM, _C_TSM, _C_WSM, _C_W0M, _C_BT, _C_FCT, _C_FST, _C_VST, _C_V0T, _C_KT,
 _C_ULIM, _C_ENC_Q, _C_SCALE_Q, _C_NOISE, _C_MAX_FE, _C_MAX_V, _C_MAX_SAT, _C_DT,
 _C_OVERLOAD_ALPHA, _C_MAX_TORQUE_SQUARED) = range(22)
_CONST_SIZE = 22
# Layout of the kernel's integer flags.
(_F_SUBSTEPS, _F_COMPLIANT, _F_LINEAR_SCALE, _F_DELAY, _F_NOISE, _F_COMPUTE_DELAY, _F_EXCITE,
 _F_RECORD, _F_MECHANICS_STEPS) = range(9)
# Columns of the kernel's plant map (PLANT_SIZE rows): A, then b, then the friction inputs F.
_P_INPUT, _P_MOTOR_FRICTION, _P_TABLE_FRICTION = range(PLANT_SIZE, PLANT_SIZE + 3)


STRIBECK_CUTOFF = 100.0
"""``(speed / stribeck_speed)**2`` above which the Stribeck term is left out. ``exp(-100)`` is
4e-44: what is left out lies far below the float64 resolution of the Coulomb level and of the
slope it is added to; the slope it drops times the sign is never positive, so ``max(slope,
0)`` or a larger term absorbs it also without viscous friction (test_axis_model checks the
friction bit for bit on both shipped tables). ``exp`` is then skipped for two thirds of a
circle."""

TANH_SATURATION = 20.0
"""``|speed / smoothing_speed|`` above which the smoothed sign is taken as +-1: ``tanh`` is
exactly +-1 in float64 from 19.06 on."""


@numba.njit(cache=True, inline='always')
def _friction(speed: float, coulomb: float, static: float, stribeck_speed: float,
              smoothing_speed: float, viscous: float) -> tuple[float, float]:
    """
    Coulomb and Stribeck friction (torque or force) at ``speed`` and its slope there.

    ``viscous`` is the viscous coefficient the linear plant holds: the slope returned is that
    of the whole friction, at least 0, less ``viscous``.
    """
    # The tests against the cut-offs multiply instead of dividing: a division is the
    # costliest operation of the mechanics, and only the rare branches need the quotients.
    if speed * speed < STRIBECK_CUTOFF * stribeck_speed * stribeck_speed:
        ratio = speed / stribeck_speed
        decay = math.exp(-ratio * ratio)
        level = coulomb + (static - coulomb) * decay
        level_slope = -(static - coulomb) * decay * 2.0 * ratio / stribeck_speed
    else:
        level = coulomb
        level_slope = 0.0
    if abs(speed) < TANH_SATURATION * smoothing_speed:
        sign = math.tanh(speed / smoothing_speed)
        sign_slope = (1.0 - sign * sign) / smoothing_speed
    else:
        sign = math.copysign(1.0, speed)
        sign_slope = 0.0
    # The viscous part is in the linear plant; the slope of the whole friction is kept
    # non-negative (a falling Stribeck curve taken implicitly would feed energy in).
    slope = level_slope * sign + level * sign_slope + viscous
    return level * sign, max(slope, 0.0) - viscous


@numba.njit(cache=True, inline='always')
def _quantize(value: float, quantum: float) -> float:
    if quantum > 0.0:
        return quantum * math.floor(value / quantum + 0.5)
    return value


def _quantize_array(values: FloatArray, quantum: float) -> FloatArray:
    """Quantize like the kernel's measurement (round half up to a multiple of ``quantum``)."""
    return quantum * np.floor(values / quantum + 0.5) if quantum > 0.0 else values.copy()


# nogil: the X and Y axes of a batched circle run step in two threads at once (xy_table).
@numba.njit(cache=True, nogil=True)
def _step_kernel(state, gains, feedforward, const, plant, flags, x_ref, v_ref, a_ref, first,
                 stop, noise, out_feedback, out_velocity, out_output, out_table, excitation,
                 sub_applied, sub_velocity, sub_position, sub_table):  # pragma: no cover
    """
    Step every axis of the batch through command samples ``first .. stop - 1``.

    One code path for any B. ``state`` (B, _STATE_SIZE) is updated in place; ``gains`` (B, 3);
    ``feedforward`` (2,); ``plant`` (PLANT_SIZE, PLANT_SIZE + 3) the exact hold map of the
    linear plant over one mechanics step (``[A | b | F]``, :func:`discrete_plant`); commands
    (R, N) with R = 1 (shared) or B; ``noise`` (B, stop - first,
    M) standard normal draws, read only when ``flags[_F_NOISE]``; outputs (B, N).
    ``excitation`` (R, N, M) [V], added to the drive output of every sub-step when
    ``flags[_F_EXCITE]``; ``sub_*`` (B, N * M), written when ``flags[_F_RECORD]``.

    The axes of the batch are independent: the loops over them are innermost, so that the
    processor overlaps several axes' chains of dependent arithmetic (1.6x the speed of one
    axis after the other for a batch of 6, measured on 2026-12-16), and each axis's state is
    indexed in place (``state[b, i]``: a row view per step, or an inlined helper function,
    cost 2x). Every
    axis's operations and their order are those of one axis alone: its results do not
    depend on the batch, bit for bit.
    """
    n_axes = state.shape[0]
    substeps = flags[_F_SUBSTEPS]
    compliant = flags[_F_COMPLIANT] != 0
    linear_scale = flags[_F_LINEAR_SCALE] != 0
    delayed = flags[_F_DELAY] != 0
    noisy = flags[_F_NOISE] != 0
    compute_delay = flags[_F_COMPUTE_DELAY] != 0
    exciting = flags[_F_EXCITE] != 0
    recording = flags[_F_RECORD] != 0
    shared_commands = x_ref.shape[0] == 1
    shared_excitation = excitation.shape[0] == 1
    rg = const[_C_RG]               # m/rad
    rg_mm = rg * 1e3
    dt = const[_C_DT]               # drive sub-step [s]
    mechanics_steps = flags[_F_MECHANICS_STEPS]
    kvf = feedforward[0]
    kaf = feedforward[1]
    # Per axis, within one command sample: 0 while it steps, else why it tripped (-1: it was
    # tripped before the sample and holds), its targets and the output its mechanics hold.
    trip = np.zeros(n_axes, np.int64)
    targets = np.empty((n_axes, 3))
    applied = np.empty(n_axes)
    free = np.empty((n_axes, PLANT_SIZE))
    for k in range(first, stop):
        stepping = False
        for b in range(n_axes):
            if state[b, _TRIP] != 0.0:
                trip[b] = -1
                continue
            trip[b] = 0
            stepping = True
            r = 0 if shared_commands else b
            if delayed:
                targets[b, 0] = state[b, _DELAYED_X]
                targets[b, 1] = state[b, _DELAYED_V]
                targets[b, 2] = state[b, _DELAYED_A]
                state[b, _DELAYED_X] = x_ref[r, k]
                state[b, _DELAYED_V] = v_ref[r, k]
                state[b, _DELAYED_A] = a_ref[r, k]
            else:
                targets[b, 0] = x_ref[r, k]
                targets[b, 1] = v_ref[r, k]
                targets[b, 2] = a_ref[r, k]
        for j in range(1, substeps + 1):
            if not stepping:
                break
            for b in range(n_axes):
                if trip[b] == 0:
                    # Mechanics over one drive sub-step with the held drive output (the one
                    # computed a sub-step earlier with the computation delay).
                    applied[b] = state[b, _APPLIED] if compute_delay else state[b, _OUTPUT]
                    state[b, _APPLIED] = state[b, _OUTPUT]
            for _ in range(mechanics_steps):
                for b in range(n_axes):
                    if trip[b] != 0:
                        continue
                    omega = state[b, _OMEGA]
                    table_v = state[b, _TABLE_V]
                    fm, fm_slope = _friction(omega, const[_C_TCM], const[_C_TSM], const[_C_WSM],
                                             const[_C_W0M], const[_C_BM])
                    ft, ft_slope = _friction(table_v, const[_C_FCT], const[_C_FST], const[_C_VST],
                                             const[_C_V0T], const[_C_BT])
                    # The exact hold map of the linear plant with the friction at the step's
                    # start. The drive's stages (current loop, torque filter) do not see the
                    # mechanics or the friction: those entries of the map are exact zeros,
                    # left out.
                    u = applied[b]
                    for i in range(_CURRENT):
                        value = plant[i, _P_INPUT] * u + plant[i, _P_MOTOR_FRICTION] * fm \
                            + plant[i, _P_TABLE_FRICTION] * ft
                        for col in range(PLANT_SIZE):
                            value += plant[i, col] * state[b, col]
                        free[b, i] = value
                    current = plant[_CURRENT, _P_INPUT] * u \
                        + plant[_CURRENT, _CURRENT] * state[b, _CURRENT] \
                        + plant[_CURRENT, _FILTER] * state[b, _FILTER]
                    state[b, _FILTER] = plant[_FILTER, _P_INPUT] * u \
                        + plant[_FILTER, _FILTER] * state[b, _FILTER]
                    state[b, _CURRENT] = current
                    if fm_slope == 0.0 and ft_slope == 0.0:
                        # Both sides sliding fast: the friction is constant over the step.
                        for i in range(_CURRENT):
                            state[b, i] = free[b, i]
                    else:
                        # The friction's change over the step taken implicitly, linearized at
                        # its start, f = f0 + slope (speed_end - speed_start): a table below
                        # breakaway sticks instead of chattering across zero speed.
                        r_motor = free[b, _OMEGA] - omega
                        if compliant:
                            r_table = free[b, _TABLE_V] - table_v
                            m00 = 1.0 - plant[_OMEGA, _P_MOTOR_FRICTION] * fm_slope
                            m01 = -plant[_OMEGA, _P_TABLE_FRICTION] * ft_slope
                            m10 = -plant[_TABLE_V, _P_MOTOR_FRICTION] * fm_slope
                            m11 = 1.0 - plant[_TABLE_V, _P_TABLE_FRICTION] * ft_slope
                            det = m00 * m11 - m01 * m10
                            fm_change = fm_slope * (m11 * r_motor - m01 * r_table) / det
                            ft_change = ft_slope * (m00 * r_table - m10 * r_motor) / det
                        else:
                            d_omega = r_motor / (1.0 - plant[_OMEGA, _P_MOTOR_FRICTION]
                                                 * fm_slope - plant[_OMEGA, _P_TABLE_FRICTION]
                                                 * rg * ft_slope)
                            fm_change = fm_slope * d_omega
                            ft_change = ft_slope * rg * d_omega
                        for i in range(_CURRENT):
                            state[b, i] = free[b, i] \
                                + plant[i, _P_MOTOR_FRICTION] * fm_change \
                                + plant[i, _P_TABLE_FRICTION] * ft_change
                    if not compliant:
                        # One body: the table is where the screw puts it, to the last bit.
                        state[b, _TABLE_X] = rg * state[b, _THETA]
                        state[b, _TABLE_V] = rg * state[b, _OMEGA]
            stepping = False
            for b in range(n_axes):
                if trip[b] != 0:
                    continue
                # Measurement at the end of the sub-step [mm, mm/s].
                encoder = _quantize(state[b, _THETA] * rg_mm, const[_C_ENC_Q])
                velocity_fb = (encoder - state[b, _ENCODER_PREV]) / dt
                state[b, _ENCODER_PREV] = encoder
                if linear_scale:
                    position_fb = _quantize(state[b, _TABLE_X] * 1e3, const[_C_SCALE_Q])
                else:
                    position_fb = encoder
                if noisy:
                    position_fb += const[_C_NOISE] * noise[b, k - first, j - 1]
                # Control law for the next sub-step; setpoint interpolated in the sample.
                alpha = j / substeps
                sp_x = state[b, _SP_X] + (targets[b, 0] - state[b, _SP_X]) * alpha
                sp_v = state[b, _SP_V] + (targets[b, 1] - state[b, _SP_V]) * alpha
                sp_a = state[b, _SP_A] + (targets[b, 2] - state[b, _SP_A]) * alpha
                velocity_error = gains[b, 0] * (sp_x - position_fb) + kvf * sp_v - velocity_fb
                integral = state[b, _INTEGRAL] + velocity_error * dt
                unsaturated = gains[b, 1] * velocity_error + gains[b, 2] * integral \
                    + kaf * sp_a
                if exciting:
                    unsaturated += excitation[0 if shared_excitation else b, k, j - 1]
                limit = const[_C_ULIM]
                if limit > 0.0 and abs(unsaturated) > limit:
                    state[b, _OUTPUT] = math.copysign(limit, unsaturated)
                    state[b, _SATURATED_TIME] += dt
                else:
                    state[b, _OUTPUT] = unsaturated
                    state[b, _INTEGRAL] = integral
                    state[b, _SATURATED_TIME] = 0.0
                state[b, _FEEDBACK] = position_fb
                state[b, _VELOCITY_FB] = velocity_fb
                if recording:
                    i = k * substeps + j - 1
                    # The output the mechanics hold from this measurement on (the next
                    # sub-step's applied value): the plant's input as loop_margins has it.
                    sub_applied[b, i] = state[b, _APPLIED] if compute_delay else state[b, _OUTPUT]
                    sub_velocity[b, i] = velocity_fb
                    sub_position[b, i] = position_fb
                    sub_table[b, i] = state[b, _TABLE_X] * 1e3
                torque = const[_C_KT] * state[b, _CURRENT]
                state[b, _TORQUE_SQUARED] += (torque * torque - state[b, _TORQUE_SQUARED]) \
                    * const[_C_OVERLOAD_ALPHA]
                if not (math.isfinite(state[b, _THETA]) and math.isfinite(state[b, _OMEGA])
                        and math.isfinite(state[b, _TABLE_X])
                        and math.isfinite(state[b, _OUTPUT])):
                    trip[b] = 1
                elif abs(state[b, _OMEGA]) * rg_mm > const[_C_MAX_V]:
                    trip[b] = 2
                elif state[b, _SATURATED_TIME] > const[_C_MAX_SAT]:
                    trip[b] = 4
                elif 0.0 < const[_C_MAX_TORQUE_SQUARED] < state[b, _TORQUE_SQUARED]:
                    # An unstable loop chattering between the torque limits never stays
                    # saturated for long; the drive's I2t overload protection trips it.
                    trip[b] = 5
                else:
                    stepping = True
        for b in range(n_axes):
            if trip[b] >= 0:
                r = 0 if shared_commands else b
                state[b, _SP_X] = targets[b, 0]
                state[b, _SP_V] = targets[b, 1]
                state[b, _SP_A] = targets[b, 2]
                if trip[b] == 0 and abs(x_ref[r, k] - state[b, _FEEDBACK]) > const[_C_MAX_FE]:
                    trip[b] = 3
                if trip[b] > 0:
                    state[b, _TRIP] = trip[b]
            out_feedback[b, k] = state[b, _FEEDBACK]
            out_velocity[b, k] = state[b, _VELOCITY_FB]
            out_output[b, k] = state[b, _OUTPUT]
            out_table[b, k] = state[b, _TABLE_X] * 1e3


class AxisSimulator:
    """
    ``B`` independent feed axes with the same plant, stepped together (B = 1 for a node).

    Parameters
    ----------
    params : AxisParameters
        Plant, drive and monitor parameters; ``kpp``, ``kvp``, ``kvi`` are the initial gains.
    batch_size : int
        Number of independent axes ``B``.
    sample_period : float
        Command sample period ``Ts`` [s].
    rng : numpy.random.Generator or sequence of B Generators, optional
        Source of the measurement noise; required when ``params.measurement_noise > 0``. With
        one generator per axis of the batch, each axis's noise depends on its own generator
        only, not on which other axes share the batch (the twin's evaluations stay
        reproducible however a run is split into batches).

    Notes
    -----
    All axes start at rest at position 0; call :meth:`reset` to place them.

    """

    def __init__(self, params: AxisParameters, batch_size: int = 1, *,
                 sample_period: float = 1e-3,
                 rng: np.random.Generator | Sequence[np.random.Generator] | None = None,
                 mechanics_steps: int | None = None) -> None:
        if batch_size < 1:
            raise ValueError(f'batch_size must be at least 1, got {batch_size}')
        if not (math.isfinite(sample_period) and sample_period > 0.0):
            raise ValueError(f'sample_period must be positive, got {sample_period}')
        if params.measurement_noise > 0.0 and rng is None:
            raise ValueError('measurement_noise > 0 needs a numpy.random.Generator (rng)')
        if rng is not None and not isinstance(rng, np.random.Generator) \
                and len(rng) != batch_size:
            raise ValueError(f'rng must be one Generator or {batch_size} of them, got '
                             f'{len(rng)}')
        self.params = params
        self.batch_size = batch_size
        self.sample_period = sample_period
        self._rng = rng
        if mechanics_steps is None:
            mechanics_steps = MECHANICS_STEPS
        if not 1 <= mechanics_steps <= 64:
            raise ValueError(f'mechanics_steps must be 1 to 64, got {mechanics_steps}')
        self._const = self._constants(params, sample_period)
        self._plant = plant_map(params, sample_period / params.loop_rate_multiple
                                / mechanics_steps)
        self._flags = np.array([
            params.loop_rate_multiple, int(params.compliant_screw),
            int(params.position_feedback == 'linear_scale'), int(params.transport_delay),
            int(params.measurement_noise > 0.0), int(params.computation_delay), 0, 0,
            mechanics_steps],
            dtype=np.int64)
        self._feedforward = np.array(params.feedforward_gains(), dtype=np.float64)
        self._gains = np.empty((batch_size, 3))
        self._gains[:] = (params.kpp, params.kvp, params.kvi)
        self._state = np.zeros((batch_size, _STATE_SIZE))
        # NaN: were a flag left set by mistake, the kernel would read this placeholder (as
        # noise or excitation), and the axis would trip at once on a non-finite state instead
        # of running on with silent zeros or memory past the array.
        self._no_noise = np.full((1, 1, 1), np.nan)
        self._no_records = [np.zeros((1, 1))] * 4
        self.reset(0.0)

    @staticmethod
    def _constants(p: AxisParameters, sample_period: float) -> FloatArray:
        rg = p.transmission_ratio_m
        substep = sample_period / p.loop_rate_multiple
        const = np.zeros(_CONST_SIZE)
        const[_C_RG] = rg
        const[_C_BM] = p.motor_viscous_friction
        const[_C_TCM] = p.motor_coulomb_friction
        const[_C_TSM] = p.motor_coulomb_friction * p.stribeck_ratio
        const[_C_WSM] = p.stribeck_velocity / p.transmission_ratio
        const[_C_W0M] = p.friction_smoothing_velocity / p.transmission_ratio
        const[_C_BT] = p.table_viscous_friction
        const[_C_FCT] = p.table_coulomb_friction
        const[_C_FST] = p.table_coulomb_friction * p.stribeck_ratio
        const[_C_VST] = p.stribeck_velocity * 1e-3
        const[_C_V0T] = p.friction_smoothing_velocity * 1e-3
        const[_C_KT] = p.torque_constant
        const[_C_ULIM] = p.torque_limit / p.torque_constant
        const[_C_ENC_Q] = p.screw_lead / p.motor_encoder_counts if p.motor_encoder_counts \
            else 0.0
        const[_C_SCALE_Q] = p.scale_resolution
        const[_C_NOISE] = p.measurement_noise
        const[_C_MAX_FE] = p.max_following_error
        const[_C_MAX_V] = p.max_velocity
        const[_C_MAX_SAT] = p.max_saturation_time
        const[_C_DT] = substep
        const[_C_OVERLOAD_ALPHA] = -math.expm1(-substep / p.overload_time_constant)
        const[_C_MAX_TORQUE_SQUARED] = p.max_rms_torque ** 2
        return const

    @property
    def gains(self) -> FloatArray:
        """Feedback gains in effect, shape (B, 3): ``[kpp 1/s, kvp V*s/mm, kvi V/mm]``."""
        return self._gains.copy()

    @property
    def feedforward(self) -> tuple[float, float]:
        """``(kvf [-], kaf [V*s^2/mm])`` in effect."""
        return float(self._feedforward[0]), float(self._feedforward[1])

    def set_gains(self, gains: ArrayLike) -> None:
        """
        Set the feedback gains from the next command sample on.

        Parameters
        ----------
        gains : array_like, shape (3,) or (B, 3)
            ``[kpp, kvp, kvi]`` for every axis, or per axis.

        Raises
        ------
        ValueError
            Naming the first gain that is non-finite or outside its safety limits (then no
            gain is changed).

        """
        values = np.asarray(gains, dtype=np.float64)
        if values.shape not in ((3,), (self.batch_size, 3)):
            raise ValueError(f'gains must have shape (3,) or ({self.batch_size}, 3), '
                             f'got {values.shape}')
        specs = field_specs(AxisParameters)
        rows = values.reshape(-1, 3)
        for column, name in enumerate(GAIN_NAMES):
            param = specs[name][1]
            bad = ~np.isfinite(rows[:, column]) | (rows[:, column] < param.low) \
                | (rows[:, column] > param.high)
            if bad.any():
                row = int(np.argmax(bad))
                reason = check_value(name, param, float(rows[row, column]), 0.0)
                where = f' (axis {row})' if rows.shape[0] > 1 else ''
                raise ValueError(f'{reason}{where}')
        self._gains[:] = values

    def reset(self, position: ArrayLike) -> None:
        """
        Put the axes at rest at ``position``, clear integrators, outputs and trips.

        Parameters
        ----------
        position : float or array_like, shape (B,)
            Rest position of every axis [mm]; both the setpoint and the table go there.

        """
        where = np.broadcast_to(np.asarray(position, dtype=np.float64), (self.batch_size,))
        if not np.all(np.isfinite(where)):
            raise ValueError('reset position must be finite')
        const = self._const
        state = self._state
        state[:] = 0.0
        state[:, _THETA] = where * 1e-3 / const[_C_RG]
        state[:, _TABLE_X] = where * 1e-3
        encoder = _quantize_array(where, const[_C_ENC_Q])
        state[:, _ENCODER_PREV] = encoder
        if self.params.position_feedback == 'linear_scale':
            state[:, _FEEDBACK] = _quantize_array(where, const[_C_SCALE_Q])
        else:
            state[:, _FEEDBACK] = encoder
        state[:, _SP_X] = where
        state[:, _DELAYED_X] = where

    @property
    def tripped(self) -> NDArray[np.bool_]:
        """Whether each axis is tripped, shape (B,)."""
        return self._state[:, _TRIP] != 0.0

    @property
    def trip_reasons(self) -> list[str]:
        """Why each axis tripped, ``''`` for an axis that did not, length B."""
        return [TRIP_REASONS[int(code)] for code in self._state[:, _TRIP]]

    @property
    def table_position(self) -> FloatArray:
        """True table position now, shape (B,) [mm]."""
        return self._state[:, _TABLE_X] * 1e3

    @property
    def rms_torque(self) -> FloatArray:
        """RMS motor torque as the I2t monitor filters it, shape (B,) [N*m]."""
        return np.sqrt(self._state[:, _TORQUE_SQUARED])

    def run(self, x_ref: ArrayLike, v_ref: ArrayLike, a_ref: ArrayLike, *,
            excitation: ArrayLike | None = None, record: bool = False) -> AxisTrace:
        """
        Step all axes through ``N`` command samples.

        Parameters
        ----------
        x_ref, v_ref, a_ref : array_like, shape (N,) or (B, N)
            Position [mm], velocity [mm/s] and acceleration [mm/s^2] command samples, shared
            by all axes or per axis.
        excitation : array_like, shape (N * M,) or (B, N * M), optional
            Added to the drive output (the torque command) of every drive sub-step, before the
            output limit, as a drive's measurement function injects its test signal [V];
            ``M = loop_rate_multiple``.
        record : bool
            Also return every sub-step's drive output and feedbacks
            (:attr:`AxisTrace.drive_rate`).

        Returns
        -------
        AxisTrace
            Arrays of shape (B, N); a tripped axis repeats its held state.

        """
        commands = [np.ascontiguousarray(np.atleast_2d(np.asarray(c, dtype=np.float64)))
                    for c in (x_ref, v_ref, a_ref)]
        shape = commands[0].shape
        if any(c.shape != shape for c in commands) or len(shape) != 2 \
                or shape[0] not in (1, self.batch_size):
            raise ValueError(f'commands must share shape (N,) or ({self.batch_size}, N), '
                             f'got {[c.shape for c in commands]}')
        n_samples = shape[1]
        size = (self.batch_size, n_samples)
        feedback, velocity, output, table = (np.empty(size) for _ in range(4))
        substeps = self.params.loop_rate_multiple
        # The node path (one call per sample) runs without a copy of the flags.
        flags = self._flags if excitation is None and not record else self._flags.copy()
        excite = self._no_noise
        if excitation is not None:
            excite = np.ascontiguousarray(np.atleast_2d(np.asarray(excitation, np.float64)))
            if excite.ndim != 2 or excite.shape[0] not in (1, self.batch_size) \
                    or excite.shape[1] != n_samples * substeps:
                raise ValueError(f'excitation must have shape ({n_samples * substeps},) or '
                                 f'({self.batch_size}, {n_samples * substeps}), got '
                                 f'{np.shape(excitation)}')
            excite = excite.reshape(excite.shape[0], n_samples, substeps)
            flags[_F_EXCITE] = 1
        records = self._no_records
        if record:
            # NaN where a tripped axis took no sub-step.
            records = [np.full((self.batch_size, n_samples * substeps), np.nan)
                       for _ in range(4)]
            flags[_F_RECORD] = 1
        noisy = self._flags[_F_NOISE] != 0
        chunk = CHUNK_SAMPLES if noisy else max(n_samples, 1)
        for first in range(0, n_samples, chunk):
            stop = min(first + chunk, n_samples)
            noise = self._no_noise
            if noisy:
                noise_shape = (stop - first, self.params.loop_rate_multiple)
                if isinstance(self._rng, np.random.Generator):
                    noise = self._rng.standard_normal((self.batch_size, *noise_shape))
                else:
                    noise = np.stack([g.standard_normal(noise_shape) for g in self._rng])
            _step_kernel(self._state, self._gains, self._feedforward, self._const, self._plant,
                         flags, commands[0], commands[1], commands[2], first, stop,
                         noise, feedback, velocity, output, table, excite, *records)
        command = np.broadcast_to(commands[0], size).copy()
        return AxisTrace(
            command_position=command,
            feedback_position=feedback,
            following_error=command - feedback,
            velocity=velocity,
            drive_output=output,
            table_position=table,
            table_scale_position=_quantize_array(table, self._const[_C_SCALE_Q]),
            tripped=self.tripped,
            trip_reason=self.trip_reasons,
            drive_rate=DriveRateRecord(*records, drive_period=self.sample_period / substeps)
            if record else None,
        )
