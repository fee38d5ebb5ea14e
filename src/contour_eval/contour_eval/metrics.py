"""
Tracking error (the paper's eq. 11 fitness) and contour error of a circle test.

Plain numpy, no ROS. Every function works on arrays of shape ``(..., N)``: ``N`` samples of one
window (one circle period) along the last axis and any number of leading batch dimensions, so the
offline twin evaluates a whole swarm with the same code path the evaluator node uses for one
window. Command arrays of shape ``(N,)`` broadcast against batched feedback ``(B, N)``.

Definitions (positions in mm):

- tracking error per sample: ``e = (xr - xf, yr - yf)``; the fitness is its RMS over the window,
  ``sqrt(mean(ex**2 + ey**2))`` (eq. 11 read as an RMS, labelled in mm in the paper), and
  ``fitness_mean_square`` is eq. 11 literally, ``mean(ex**2 + ey**2)`` [mm^2];
- contour (radial) error per sample: ``|p - c| - R`` for the actual point ``p``, signed, positive
  outside the commanded circle;
- circular deviation (ISO 230-4): the radial range ``max - min`` of the actual points' distance
  from the centre of their least-squares circle (:func:`fit_circle`), so that an offset of the
  whole path (e.g. a centre misplaced in the workpiece frame) does not count.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class ContourMetrics:
    """
    Tracking and contour error of one window, or of a batch of windows.

    Every field is an array of the batch shape (the leading dimensions of the inputs; ``()``
    for a single window, then a 0-d array).

    Attributes
    ----------
    fitness : ndarray
        RMS tracking error ``sqrt(mean(ex**2 + ey**2))`` (eq. 11 as an RMS) [mm].
    fitness_mean_square : ndarray
        ``mean(ex**2 + ey**2)`` (eq. 11 literally) [mm^2].
    contour_error_max : ndarray
        Largest absolute radial error [mm].
    contour_error_rms : ndarray
        RMS radial error [mm].
    circular_deviation : ndarray
        ISO 230-4 circular deviation: range of the actual points' distance from their
        least-squares centre [mm].
    worst_contour_angle : ndarray
        ``atan2`` about the centre of the actual point where the absolute radial error is
        largest, in ``(-pi, pi]`` [rad].
    follow_error_max_x, follow_error_max_y : ndarray
        Largest absolute following (tracking) error of each axis [mm].
    follow_error_rms_x, follow_error_rms_y : ndarray
        RMS following error of each axis [mm].

    """

    fitness: FloatArray
    fitness_mean_square: FloatArray
    contour_error_max: FloatArray
    contour_error_rms: FloatArray
    circular_deviation: FloatArray
    worst_contour_angle: FloatArray
    follow_error_max_x: FloatArray
    follow_error_max_y: FloatArray
    follow_error_rms_x: FloatArray
    follow_error_rms_y: FloatArray

    @classmethod
    def invalid(cls, shape: tuple[int, ...] = ()) -> ContourMetrics:
        """
        Return metrics that are NaN everywhere, for windows that must not be used.

        Parameters
        ----------
        shape : tuple of int
            Batch shape of every field.

        Returns
        -------
        ContourMetrics

        """
        return cls(**{f.name: np.full(shape, np.nan) for f in dataclasses.fields(cls)})

    def as_dict(self) -> dict[str, FloatArray]:
        """Return the fields as a mapping name -> array."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def radial_error(x: ArrayLike, y: ArrayLike, center: tuple[float, float],
                 radius: float) -> FloatArray:
    """
    Return the signed contour error of points against a circle.

    Parameters
    ----------
    x, y : array_like, shape (...)
        Actual positions [mm]; broadcast against each other.
    center : tuple of float
        Circle centre ``(cx, cy)`` [mm].
    radius : float
        Circle radius [mm].

    Returns
    -------
    ndarray, shape (...)
        ``hypot(x - cx, y - cy) - radius`` [mm]; positive outside the circle.

    """
    return np.hypot(np.asarray(x, dtype=float) - center[0],
                    np.asarray(y, dtype=float) - center[1]) - radius


def fit_circle(x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Fit circles to points by linear least squares (Kasa fit), batched.

    Parameters
    ----------
    x, y : array_like, shape (..., N)
        Points [mm], ``N >= 3`` per circle. Points on one line give some finite circle (the
        minimum-norm least-squares solution), not an error.

    Returns
    -------
    center_x, center_y, radius : ndarray, shape (...)
        Centre and radius of each least-squares circle [mm].

    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    # Shift to the mean first: the normal equations stay well conditioned far from the origin.
    x0 = np.mean(x, axis=-1, keepdims=True)
    y0 = np.mean(y, axis=-1, keepdims=True)
    u, v = x - x0, y - y0
    # Least squares of [2u, 2v, 1] @ (cu, cv, c) = u**2 + v**2 (the circle through the points:
    # centre (x0 + cu, y0 + cv), radius**2 = c + cu**2 + cv**2). With u and v centred it
    # splits: c = mean(u**2 + v**2), and (cu, cv) from the N x 2 centred design by a batched QR
    # (as accurate as the pseudo-inverse of the N x 3 design, also on short arcs, at half its
    # cost; normal equations would square the condition). A degenerate window (an axis that
    # tripped before it holds still: its points lie on a line or coincide) gets the
    # minimum-norm solution through the pseudo-inverse of R.
    target = u * u + v * v
    c = np.mean(target, axis=-1)
    q, r = np.linalg.qr(np.stack((u, v), axis=-1))
    rhs = np.swapaxes(q, -1, -2) @ (0.5 * (target - c[..., np.newaxis]))[..., np.newaxis]
    cu, cv = np.moveaxis((np.linalg.pinv(r) @ rhs)[..., 0], -1, 0)
    return x0[..., 0] + cu, y0[..., 0] + cv, np.sqrt(c + cu ** 2 + cv ** 2)


def evaluate_contour(x_ref: ArrayLike, y_ref: ArrayLike, x_fb: ArrayLike, y_fb: ArrayLike,
                     center: tuple[float, float], radius: float) -> ContourMetrics:
    """
    Evaluate the tracking and contour error of one window (or a batch of windows).

    Parameters
    ----------
    x_ref, y_ref : array_like, shape (..., N)
        Commanded positions [mm]; ``(N,)`` broadcasts against batched feedback.
    x_fb, y_fb : array_like, shape (..., N)
        Feedback (actual) positions [mm].
    center : tuple of float
        Commanded circle centre ``(cx, cy)`` [mm].
    radius : float
        Commanded circle radius [mm].

    Returns
    -------
    ContourMetrics
        Fields of the broadcast leading shape ``(...)``.

    Raises
    ------
    ValueError
        When the windows have no samples.

    """
    x_ref, y_ref, x_fb, y_fb = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (x_ref, y_ref, x_fb, y_fb)))
    if x_fb.ndim == 0 or x_fb.shape[-1] == 0:
        raise ValueError('evaluate_contour needs at least one sample per window')
    error_x = x_ref - x_fb
    error_y = y_ref - y_fb
    mean_square = np.mean(error_x ** 2 + error_y ** 2, axis=-1)
    radial = radial_error(x_fb, y_fb, center, radius)
    fitted_x, fitted_y, _ = fit_circle(x_fb, y_fb)
    from_fitted = np.hypot(x_fb - fitted_x[..., np.newaxis], y_fb - fitted_y[..., np.newaxis])
    worst = np.argmax(np.abs(radial), axis=-1)[..., np.newaxis]
    worst_angle = np.arctan2(np.take_along_axis(y_fb, worst, axis=-1) - center[1],
                             np.take_along_axis(x_fb, worst, axis=-1) - center[0])[..., 0]
    return ContourMetrics(
        fitness=np.sqrt(mean_square),
        fitness_mean_square=mean_square,
        contour_error_max=np.max(np.abs(radial), axis=-1),
        contour_error_rms=np.sqrt(np.mean(radial ** 2, axis=-1)),
        circular_deviation=np.max(from_fitted, axis=-1) - np.min(from_fitted, axis=-1),
        worst_contour_angle=worst_angle,
        follow_error_max_x=np.max(np.abs(error_x), axis=-1),
        follow_error_max_y=np.max(np.abs(error_y), axis=-1),
        follow_error_rms_x=np.sqrt(np.mean(error_x ** 2, axis=-1)),
        follow_error_rms_y=np.sqrt(np.mean(error_y ** 2, axis=-1)),
    )
