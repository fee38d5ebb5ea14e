"""Tests of contour_eval.metrics against hand-computed circle cases."""

import numpy as np
import pytest

from contour_eval.metrics import ContourMetrics, evaluate_contour, fit_circle, radial_error

CENTER = (3.0, -2.0)
RADIUS = 10.0
SAMPLES = 400  # a multiple of 4: the circle's axis points (0, pi/2, pi, 3pi/2) are samples


def circle(angle, radius=RADIUS, center=CENTER):
    """Return the points of a circle at the given angles [rad]."""
    return center[0] + radius * np.cos(angle), center[1] + radius * np.sin(angle)


ANGLE = 2.0 * np.pi * np.arange(SAMPLES) / SAMPLES
X_REF, Y_REF = circle(ANGLE)


def test_radial_error_is_signed_distance_from_the_circle():
    np.testing.assert_allclose(radial_error([13.5, 3.0], [-2.0, -11.0], CENTER, RADIUS),
                               [0.5, -1.0])


def test_perfect_circle_gives_zero():
    result = evaluate_contour(X_REF, Y_REF, X_REF, Y_REF, CENTER, RADIUS)
    for name, value in result.as_dict().items():
        if name != 'worst_contour_angle':
            np.testing.assert_allclose(value, 0.0, atol=1e-12, err_msg=name)
    assert result.fitness.shape == ()


def test_known_radial_offset():
    offset = 0.02
    x_fb, y_fb = circle(ANGLE, RADIUS + offset)
    result = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    np.testing.assert_allclose(result.fitness, offset)
    np.testing.assert_allclose(result.fitness_mean_square, offset ** 2)
    np.testing.assert_allclose(result.contour_error_max, offset)
    np.testing.assert_allclose(result.contour_error_rms, offset)
    np.testing.assert_allclose(result.circular_deviation, 0.0, atol=1e-12)
    np.testing.assert_allclose(result.follow_error_max_x, offset)
    np.testing.assert_allclose(result.follow_error_rms_x, offset / np.sqrt(2.0))
    np.testing.assert_allclose(result.follow_error_rms_y, offset / np.sqrt(2.0))


def test_known_phase_lag_is_tracking_error_without_contour_error():
    lag = 0.01  # [rad]
    x_fb, y_fb = circle(ANGLE - lag)
    result = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    chord = 2.0 * RADIUS * np.sin(lag / 2.0)
    np.testing.assert_allclose(result.fitness, chord)
    np.testing.assert_allclose(result.fitness_mean_square, chord ** 2)
    np.testing.assert_allclose(result.contour_error_max, 0.0, atol=1e-12)
    np.testing.assert_allclose(result.circular_deviation, 0.0, atol=1e-12)
    # Each axis's error is chord * sin(angle - lag/2): RMS chord/sqrt(2), max close to chord.
    np.testing.assert_allclose(result.follow_error_rms_x, chord / np.sqrt(2.0))
    np.testing.assert_allclose(result.follow_error_rms_y, chord / np.sqrt(2.0))
    np.testing.assert_allclose(result.follow_error_max_x, chord, rtol=1e-4)


def test_known_ellipse_from_mismatched_axis_gains():
    # X overshoots and Y undershoots its amplitude: the actual path is an ellipse with
    # semi-axes R*gain_x, R*gain_y; the radial error runs from R*(gain_y-1) to R*(gain_x-1).
    gain_x, gain_y = 1.003, 0.998
    x_fb = CENTER[0] + gain_x * RADIUS * np.cos(ANGLE)
    y_fb = CENTER[1] + gain_y * RADIUS * np.sin(ANGLE)
    result = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    np.testing.assert_allclose(result.contour_error_max, RADIUS * (gain_x - 1.0))
    np.testing.assert_allclose(result.circular_deviation, RADIUS * (gain_x - gain_y))
    np.testing.assert_allclose(result.follow_error_max_x, RADIUS * (gain_x - 1.0))
    np.testing.assert_allclose(result.follow_error_max_y, RADIUS * (1.0 - gain_y))
    mean_square = RADIUS ** 2 * ((gain_x - 1.0) ** 2 + (gain_y - 1.0) ** 2) / 2.0
    np.testing.assert_allclose(result.fitness_mean_square, mean_square)
    # The largest |radial error| is on the X axis (angle 0 or pi; argmax takes the first).
    np.testing.assert_allclose(result.worst_contour_angle, 0.0, atol=1e-12)


def test_circular_deviation_is_about_the_least_squares_centre():
    # ISO 230-4: a perfect circle whose centre is off by 1 um has a contour error of 1 um
    # against the commanded circle but no circular deviation.
    x_fb, y_fb = circle(ANGLE, center=(CENTER[0] + 1e-3, CENTER[1]))
    result = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    np.testing.assert_allclose(result.contour_error_max, 1e-3, rtol=1e-3)
    np.testing.assert_allclose(result.circular_deviation, 0.0, atol=1e-12)


def test_fit_circle_recovers_circles_far_from_the_origin_batched():
    centers = np.array([[1000.0, -2000.0], [3.0, 4.0]])
    radii = np.array([25.0, 0.5])
    x = centers[:, :1] + radii[:, None] * np.cos(ANGLE[:100])
    y = centers[:, 1:] + radii[:, None] * np.sin(ANGLE[:100])
    center_x, center_y, radius = fit_circle(x, y)
    np.testing.assert_allclose(center_x, centers[:, 0], rtol=1e-12)
    np.testing.assert_allclose(center_y, centers[:, 1], rtol=1e-12)
    np.testing.assert_allclose(radius, radii, rtol=1e-9)


@pytest.mark.parametrize('radius, arc, center_x, rtol', [
    (1e-3, 0.01, 0.0, 1e-11),     # a micrometre circle, a hundredth of a radian of it
    (10.0, 1e-3, 1000.0, 1e-7),   # a milliradian of a 10 mm circle, far from the origin
])
def test_fit_circle_recovers_short_arcs_of_any_size(radius, arc, center_x, rtol):
    # Normal equations would square the condition of these thin point sets; the QR of the
    # centred design keeps the fit as good as the pseudo-inverse of the whole design.
    angle = np.linspace(0.0, arc, 500)
    _, _, fitted = fit_circle(center_x + radius * np.cos(angle), radius * np.sin(angle))
    np.testing.assert_allclose(fitted, radius, rtol=rtol)


def test_a_window_of_a_tripped_axis_holding_still_is_evaluated_without_error():
    # Before the fix, fit_circle's normal equations were singular here and the batch failed.
    x_fb = np.vstack([circle(ANGLE)[0], np.full(SAMPLES, CENTER[0] + RADIUS)])
    y_fb = np.vstack([circle(ANGLE)[1], np.full(SAMPLES, CENTER[1])])
    result = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    np.testing.assert_allclose(result.circular_deviation, [0.0, 0.0], atol=1e-9)
    assert np.all(np.isfinite(result.fitness))


def test_worst_contour_angle_finds_a_local_glitch():
    x_fb, y_fb = circle(ANGLE)
    glitch = SAMPLES // 4 + 7
    x_fb[glitch] += 0.05 * np.cos(ANGLE[glitch])
    y_fb[glitch] += 0.05 * np.sin(ANGLE[glitch])
    result = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    np.testing.assert_allclose(result.worst_contour_angle, ANGLE[glitch])
    np.testing.assert_allclose(result.contour_error_max, 0.05)


def test_batched_equals_per_row():
    rng = np.random.default_rng(20160806)
    batch = 5
    x_fb = X_REF + rng.normal(scale=0.01, size=(batch, SAMPLES))
    y_fb = Y_REF + rng.normal(scale=0.01, size=(batch, SAMPLES))
    batched = evaluate_contour(X_REF, Y_REF, x_fb, y_fb, CENTER, RADIUS)
    for row in range(batch):
        single = evaluate_contour(X_REF, Y_REF, x_fb[row], y_fb[row], CENTER, RADIUS)
        for name, value in single.as_dict().items():
            assert getattr(batched, name).shape == (batch,)
            np.testing.assert_allclose(getattr(batched, name)[row], value, err_msg=name)


def test_invalid_is_nan_of_the_batch_shape():
    invalid = ContourMetrics.invalid((3,))
    for name, value in invalid.as_dict().items():
        assert value.shape == (3,), name
        assert np.all(np.isnan(value)), name


def test_empty_window_is_refused():
    with pytest.raises(ValueError):
        evaluate_contour([], [], [], [], CENTER, RADIUS)
