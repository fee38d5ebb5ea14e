"""
Tests of contour_eval.metrics against an independent computation on asymmetric, noisy data.

The feedback is an ellipse about a shifted centre, with a different phase lag per axis and
seeded gaussian noise, so the X and Y errors differ. The reference values are computed here
sample by sample in plain Python floats (the contour error, eq. 11, the per-axis following
errors) and, for the ISO 230-4 circular deviation, about the centre of a geometric
least-squares circle fitted with ``scipy.optimize.least_squares``.
"""

import math

import numpy as np
from scipy.optimize import least_squares

from contour_eval.metrics import evaluate_contour, fit_circle

CENTER = (3.0, -2.0)  # commanded circle [mm]
RADIUS = 10.0  # the paper's tuning circle [mm]
SAMPLES = 2000
ANGLE = 2.0 * np.pi * np.arange(SAMPLES) / SAMPLES
X_REF = CENTER[0] + RADIUS * np.cos(ANGLE)
Y_REF = CENTER[1] + RADIUS * np.sin(ANGLE)

# Two windows. Per window: centre shift (dx, dy), semi-axes R + (ax, ay), phase lags (lx, ly)
# [rad], noise sigma [mm], noise seed. X lags more than Y and has the larger semi-axis, so the
# X following error is about twice the Y one.
WINDOWS = [
    ((0.004, -0.003), (0.006, -0.002), (0.0012, 0.0005), 0.0005, 2304),
    ((-0.002, 0.005), (-0.003, 0.004), (0.0004, 0.0015), 0.0008, 2305),
]


def feedback(shift, axes, lags, sigma, seed):
    """Return the actual x, y of one window [mm]."""
    noise = np.random.default_rng(seed).normal(0.0, sigma, (2, SAMPLES))
    x = CENTER[0] + shift[0] + (RADIUS + axes[0]) * np.cos(ANGLE - lags[0]) + noise[0]
    y = CENTER[1] + shift[1] + (RADIUS + axes[1]) * np.sin(ANGLE - lags[1]) + noise[1]
    return x, y


FEEDBACK = [feedback(*window) for window in WINDOWS]
X_FB = np.array([x for x, _ in FEEDBACK])
Y_FB = np.array([y for _, y in FEEDBACK])


def geometric_circle(x, y):
    """
    Fit a circle minimizing the sum of squared distances to it (residual = |p - c| - r).

    Returns the centre, the radius and the expected distance of an algebraic (Kasa) fit's
    centre from this one, ``3 |mean(e^2 exp(i phi))| / r`` with ``e`` the residuals and
    ``phi`` the points' angles about the centre: the Kasa residual is ``|p - c|^2 - r^2 =
    2 r e + e^2``, whose centre gradient at the geometric optimum (where ``sum e cos(phi) =
    0``) is ``3 r sum e^2 cos(phi)`` to leading order, over a Hessian ``r^2 N``.
    """
    def residual(p):
        return np.hypot(x - p[0], y - p[1]) - p[2]

    def jacobian(p):
        distance = np.hypot(x - p[0], y - p[1])
        return np.column_stack(((p[0] - x) / distance, (p[1] - y) / distance,
                                -np.ones_like(x)))

    start = [np.mean(x), np.mean(y), np.mean(np.hypot(x - np.mean(x), y - np.mean(y)))]
    fit = least_squares(residual, start, jac=jacobian, method='lm',
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert fit.success, fit.message
    cx, cy, r = fit.x
    e = residual(fit.x)
    phi = np.arctan2(y - cy, x - cx)
    kasa_offset = 3.0 * abs(np.mean(e ** 2 * np.exp(1j * phi))) / r
    return cx, cy, r, kasa_offset


def by_hand(x_fb, y_fb):
    """Return the reference metrics of one window, sample by sample."""
    error_x = [xr - xf for xr, xf in zip(X_REF, x_fb)]
    error_y = [yr - yf for yr, yf in zip(Y_REF, y_fb)]
    # Eq. 11: sum over the samples of ex^2 + ey^2, divided by the number of samples.
    mean_square = math.fsum(ex * ex + ey * ey for ex, ey in zip(error_x, error_y)) / SAMPLES
    radial = [math.sqrt((xf - CENTER[0]) ** 2 + (yf - CENTER[1]) ** 2) - RADIUS
              for xf, yf in zip(x_fb, y_fb)]
    worst = max(range(SAMPLES), key=lambda k: abs(radial[k]))
    cx, cy, _, kasa_offset = geometric_circle(x_fb, y_fb)
    distance = [math.sqrt((xf - cx) ** 2 + (yf - cy) ** 2) for xf, yf in zip(x_fb, y_fb)]
    return {
        'fitness': math.sqrt(mean_square),
        'fitness_mean_square': mean_square,
        'contour_error_max': max(abs(r) for r in radial),
        'contour_error_rms': math.sqrt(math.fsum(r * r for r in radial) / SAMPLES),
        'circular_deviation': max(distance) - min(distance),
        'worst_contour_angle': math.atan2(y_fb[worst] - CENTER[1], x_fb[worst] - CENTER[0]),
        'follow_error_max_x': max(abs(e) for e in error_x),
        'follow_error_max_y': max(abs(e) for e in error_y),
        'follow_error_rms_x': math.sqrt(math.fsum(e * e for e in error_x) / SAMPLES),
        'follow_error_rms_y': math.sqrt(math.fsum(e * e for e in error_y) / SAMPLES),
        'kasa_offset': kasa_offset,
    }


REFERENCE = [by_hand(x, y) for x, y in FEEDBACK]
# Rounding only (the module sums with numpy's pairwise summation, the reference with fsum, and
# hypot vs sqrt of a sum of squares): relative 1e-12 is a thousand times above that and a
# million times below any change of definition.
RTOL = 1e-12
# Errors of a few um on a 10 mm radius: |p - c| - R loses the digits of R, absolute 1e-14 mm.
RADIAL_ATOL = 1e-13
# The module fits the centre algebraically (Kasa, fit_circle), the reference geometrically. For
# points all round a full circle with radial deviations e << R the two centres differ by the
# first Fourier harmonic of e^2, 3 |mean(e^2 exp(i phi))| / R (geometric_circle's docstring):
# e is here mostly the ellipse's second harmonic plus noise, so this is small: 2.49e-8 and
# 1.62e-8 mm measured on the two windows, as predicted. The module's centre must lie
# within twice that prediction of the geometric centre (5e-8 / 3e-8 mm); the circular
# deviation (max - min of |p - c|) moves by at most 2 |dc| with the centre, so it must agree
# within twice the centre tolerance (1e-7 / 6e-8 mm, against 13 / 17 um of deviation). The
# points' centroid (1.3e-5 / 3.0e-5 mm off the geometric centre; deviation 4e-6 / 4e-5 mm off)
# or the commanded centre (5 um off) fail by far.
CENTER_MARGIN = 2.0


def test_fitness_is_eq_11_over_both_axes():
    # The X error is about twice the Y error (rms 10.3 vs 4.9 um in window 0, the other way
    # round in window 1): Y dropped and X doubled is off by a factor 1.6 and 0.2.
    result = evaluate_contour(X_REF, Y_REF, X_FB, Y_FB, CENTER, RADIUS)
    assert result.fitness.shape == (len(WINDOWS),)
    for k, reference in enumerate(REFERENCE):
        np.testing.assert_allclose(result.fitness_mean_square[k],
                                   reference['fitness_mean_square'], rtol=RTOL)
        np.testing.assert_allclose(result.fitness[k], reference['fitness'], rtol=RTOL)


def test_following_errors_are_per_axis_max_and_rms():
    result = evaluate_contour(X_REF, Y_REF, X_FB, Y_FB, CENTER, RADIUS)
    for k, reference in enumerate(REFERENCE):
        for name in ('follow_error_max_x', 'follow_error_max_y', 'follow_error_rms_x',
                     'follow_error_rms_y'):
            np.testing.assert_allclose(getattr(result, name)[k], reference[name], rtol=RTOL,
                                       err_msg=name)


def test_contour_error_is_the_radial_deviation_from_the_commanded_circle():
    result = evaluate_contour(X_REF, Y_REF, X_FB, Y_FB, CENTER, RADIUS)
    for k, reference in enumerate(REFERENCE):
        np.testing.assert_allclose(result.contour_error_max[k], reference['contour_error_max'],
                                   rtol=0.0, atol=RADIAL_ATOL)
        np.testing.assert_allclose(result.contour_error_rms[k], reference['contour_error_rms'],
                                   rtol=0.0, atol=RADIAL_ATOL)
        np.testing.assert_allclose(result.worst_contour_angle[k],
                                   reference['worst_contour_angle'], rtol=RTOL)


def test_circle_fit_agrees_with_the_geometric_least_squares_circle():
    center_x, center_y, radius = fit_circle(X_FB, Y_FB)
    for k, (x, y) in enumerate(FEEDBACK):
        cx, cy, r, kasa_offset = geometric_circle(x, y)
        assert math.hypot(center_x[k] - cx, center_y[k] - cy) <= CENTER_MARGIN * kasa_offset
        # The algebraic radius is sqrt(mean |p - c|^2) and the geometric one mean |p - c|: the
        # first is larger by var(|p - c|) / (2 R), 0.7 and 1.1 nm here.
        spread = np.var(np.hypot(x - cx, y - cy)) / (2.0 * r)
        assert abs(radius[k] - r) <= 2.0 * spread


def test_circular_deviation_is_the_radial_range_about_the_least_squares_centre():
    result = evaluate_contour(X_REF, Y_REF, X_FB, Y_FB, CENTER, RADIUS)
    for k, reference in enumerate(REFERENCE):
        np.testing.assert_allclose(result.circular_deviation[k],
                                   reference['circular_deviation'], rtol=0.0,
                                   atol=2.0 * CENTER_MARGIN * reference['kasa_offset'])


def test_a_single_window_gives_the_same_as_its_row_of_the_batch():
    batch = evaluate_contour(X_REF, Y_REF, X_FB, Y_FB, CENTER, RADIUS).as_dict()
    single = evaluate_contour(X_REF, Y_REF, X_FB[1], Y_FB[1], CENTER, RADIUS).as_dict()
    for name, value in single.items():
        assert value.shape == ()
        np.testing.assert_allclose(value, batch[name][1], rtol=RTOL, atol=RADIAL_ATOL,
                                   err_msg=name)
