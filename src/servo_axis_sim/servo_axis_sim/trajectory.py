r"""
Circular contour with a jerk-limited lead-in from rest: the CNC interpolator's core.

The table starts at rest on the circle at angle 0 (the point ``+X`` from the centre). During
the lead-in the path speed ramps from 0 to :attr:`CircleTrajectory.speed` along the circle with
the quintic "smootherstep" profile

.. math:: v(t) = V\,(10u^3 - 15u^4 + 6u^5),\quad u = t / T_{lead},

whose acceleration and jerk are both continuous (zero at both ends of the ramp), so neither the
start nor the hand-over to constant speed is a velocity, acceleration or jerk step. The peak
tangential acceleration is ``1.875 V / T_lead`` and the peak tangential jerk
``10 / sqrt(3) V / T_lead**2`` (about 5.77). From sample :attr:`CircleTrajectory.circle_start_seq`
on the table circles at constant speed forever.

Two roundings make the sample stream exactly periodic (documented here once):

* the path speed is adjusted from ``feed`` so that one circle period is an integer number of
  samples, ``samples_per_period = round(2*pi*R / (feed/60) / Ts)`` and
  ``speed = 2*pi*R / (samples_per_period * Ts)`` (for the paper's R = 10 mm at 600 mm/min:
  6283 samples, speed 10.0003 mm/s);
* the lead-in lasts ``circle_start_seq = max(1, round(lead_in_time / Ts))`` whole samples.

Sample ``k`` has time ``k * Ts``. Every block is computed directly from its sample indices (no
state), and the angle after the lead-in is taken modulo one period in integer arithmetic, so
sample ``k`` and sample ``k + samples_per_period`` are bit-identical however long the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from xy_tune_common.param_spec import spec, validate_fields

MIN_SAMPLES_PER_PERIOD = 8
"""Fewest samples per circle period accepted (coarser is not a circle any more)."""


@dataclass(frozen=True)
class TrajectoryBlock:
    """
    Consecutive command samples of both axes.

    Attributes
    ----------
    x, y : ndarray, shape (count,)
        Position command [mm].
    vx, vy : ndarray, shape (count,)
        Velocity command [mm/s].
    ax, ay : ndarray, shape (count,)
        Acceleration command [mm/s^2].
    period_index : int
        Circle period of the first sample; -1 while it is in the lead-in.
    phase : float
        Angle of the first sample's point on the circle, in [0, 2*pi) [rad], 0 = +X.

    """

    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    period_index: int
    phase: float


@dataclass(frozen=True)
class CircleTrajectory:
    """
    A circle run at constant path speed after a jerk-limited lead-in from rest.

    The field names are the ``/trajectory`` node's ROS parameters. Construction validates every
    field against its spec and raises ``ValueError`` with the reason.
    """

    radius: float = field(default=10.0, metadata=spec(
        'Circle radius', 'mm', 0.1, 1000.0, read_only=True))
    center_x: float = field(default=0.0, metadata=spec(
        'Circle centre, X', 'mm', -1000.0, 1000.0, read_only=True))
    center_y: float = field(default=0.0, metadata=spec(
        'Circle centre, Y', 'mm', -1000.0, 1000.0, read_only=True))
    feed: float = field(default=600.0, metadata=spec(
        'Nominal path speed on the circle (adjusted slightly so that one period is a whole '
        'number of samples)', 'mm/min', 1.0, 60000.0, read_only=True))
    direction: str = field(default='ccw', metadata=spec(
        'Direction of travel: ccw (counter-clockwise) or cw (clockwise) seen from +Z', '',
        choices=('ccw', 'cw'), read_only=True))
    sample_period: float = field(default=0.001, metadata=spec(
        'Time between consecutive interpolator samples', 's', 1e-4, 0.01, read_only=True))
    lead_in_time: float = field(default=0.5, metadata=spec(
        'Duration of the jerk-limited ramp of the path speed from rest to feed (rounded to '
        'whole samples)', 's', 0.001, 60.0, read_only=True))

    def __post_init__(self) -> None:
        """Validate every field against its spec and the period against its minimum."""
        validate_fields(self)
        if self.samples_per_period < MIN_SAMPLES_PER_PERIOD:
            raise ValueError(
                f'one circle period would be only {self.samples_per_period} samples '
                f'(radius {self.radius} mm at feed {self.feed} mm/min); at least '
                f'{MIN_SAMPLES_PER_PERIOD} are needed')

    @property
    def direction_sign(self) -> int:
        """+1 for counter-clockwise, -1 for clockwise (the ``PathSetpoint.direction`` value)."""
        return 1 if self.direction == 'ccw' else -1

    @property
    def samples_per_period(self) -> int:
        """Samples in one circle period, ``round(2*pi*R / (feed/60) / Ts)``."""
        return int(round(2.0 * math.pi * self.radius / (self.feed / 60.0) / self.sample_period))

    @property
    def speed(self) -> float:
        """Path speed on the circle after the lead-in [mm/s], an integer-sample period."""
        return 2.0 * math.pi * self.radius / (self.samples_per_period * self.sample_period)

    @property
    def circle_start_seq(self) -> int:
        """Index of the first sample after the lead-in (the start of period 0)."""
        return max(1, int(round(self.lead_in_time / self.sample_period)))

    @property
    def start_point(self) -> tuple[float, float]:
        """Position of sample 0, angle 0 on the circle (table at rest) [mm]."""
        return (self.center_x + self.radius, self.center_y)

    @property
    def circle_start_angle(self) -> float:
        """Angle reached at the end of the lead-in, unwrapped [rad] (the lead-in arc is V*T/2)."""
        lead_in_duration = self.circle_start_seq * self.sample_period
        return self.direction_sign * 0.5 * self.speed * lead_in_duration / self.radius

    def period_index(self, seq: int | npt.ArrayLike) -> int | np.ndarray:
        """
        Return the circle period of sample(s) ``seq``; -1 in the lead-in.

        Parameters
        ----------
        seq : int or array_like of int
            Sample index (indices).

        Returns
        -------
        int or ndarray of int64
            Same shape as ``seq``.

        """
        if np.ndim(seq) == 0:
            offset = int(seq) - self.circle_start_seq
            return -1 if offset < 0 else offset // self.samples_per_period
        offset = np.asarray(seq, dtype=np.int64) - self.circle_start_seq
        return np.where(offset < 0, -1, offset // self.samples_per_period)

    def samples(self, first_seq: int, count: int) -> TrajectoryBlock:
        """
        Compute the command samples ``first_seq .. first_seq + count - 1``.

        Parameters
        ----------
        first_seq : int
            Index of the first sample (>= 0).
        count : int
            Number of samples (>= 1).

        Returns
        -------
        TrajectoryBlock
            Arrays of shape (count,).

        """
        if first_seq < 0 or count < 1:
            raise ValueError(f'need first_seq >= 0 and count >= 1, got {first_seq}, {count}')
        seq = np.arange(first_seq, first_seq + count, dtype=np.int64)
        angle, path_speed, path_accel = self._path_state(seq)
        cos_angle = np.cos(angle)
        sin_angle = np.sin(angle)
        sign = self.direction_sign
        centripetal = path_speed * path_speed / self.radius
        tangential = sign * path_accel
        return TrajectoryBlock(
            x=self.center_x + self.radius * cos_angle,
            y=self.center_y + self.radius * sin_angle,
            vx=-sign * path_speed * sin_angle,
            vy=sign * path_speed * cos_angle,
            ax=-centripetal * cos_angle - tangential * sin_angle,
            ay=-centripetal * sin_angle + tangential * cos_angle,
            period_index=int(self.period_index(first_seq)),
            phase=float(angle[0] % (2.0 * math.pi)),
        )

    def _path_state(self, seq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angle [rad], path speed [mm/s] and tangential acceleration [mm/s^2] at ``seq``."""
        lead_samples = self.circle_start_seq
        lead_duration = lead_samples * self.sample_period
        top_speed = self.speed
        in_lead = seq < lead_samples
        # Lead-in: smootherstep speed profile and its integral (arc length V*T*P(u)).
        u = np.minimum(seq, lead_samples) / lead_samples
        u2 = u * u
        ramp = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
        ramp_slope = 30.0 * u2 * (1.0 - u) ** 2
        ramp_integral = u2 * u2 * (2.5 + u * (-3.0 + u))
        lead_angle = self.direction_sign * top_speed * lead_duration * ramp_integral / self.radius
        # Circling: integer phase within the period keeps the stream exactly periodic.
        spp = self.samples_per_period
        within_period = np.maximum(seq - lead_samples, 0) % spp
        circle_angle = self.circle_start_angle \
            + self.direction_sign * 2.0 * math.pi * within_period / spp
        angle = np.where(in_lead, lead_angle, circle_angle)
        path_speed = np.where(in_lead, top_speed * ramp, top_speed)
        path_accel = np.where(in_lead, top_speed / lead_duration * ramp_slope, 0.0)
        return angle, path_speed, path_accel
