"""
Tests of contour_eval.metrics that kill the mutants the other metrics tests let survive.

The first mutation run (``scripts/mutation.py``, ``docs/mutation.md``) found two promises
unchecked: a window of one sample is a window (only an empty one is refused, with that
message), and every result is computed in double precision whatever the input's dtype
(``FloatArray`` is float64: single-precision samples must not give single-precision errors).
"""

import numpy as np
import pytest

from contour_eval.metrics import evaluate_contour, fit_circle, radial_error

RADIUS = 10.0
CENTER = (1.0, -2.0)


def _circle(samples=64, radius=RADIUS, wobble=0.0):
    angle = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    r = radius + wobble * np.cos(3.0 * angle)
    return CENTER[0] + r * np.cos(angle), CENTER[1] + r * np.sin(angle)


def test_a_window_of_one_sample_is_evaluated():
    metrics = evaluate_contour([11.0], [-2.0], [11.25], [-2.0], CENTER, RADIUS)
    assert float(metrics.fitness) == 0.25
    assert float(metrics.contour_error_max) == 0.25
    assert float(metrics.follow_error_max_x) == 0.25 and float(metrics.follow_error_max_y) == 0


@pytest.mark.parametrize('empty', [np.empty(0), np.empty((3, 0)), np.float64(1.0)])
def test_an_empty_window_is_refused_with_its_reason(empty):
    with pytest.raises(ValueError,
                       match='^evaluate_contour needs at least one sample per window$'):
        evaluate_contour(empty, empty, empty, empty, CENTER, RADIUS)


def test_single_precision_samples_are_evaluated_in_double_precision():
    x_ref, y_ref = _circle()
    x_fb, y_fb = _circle(wobble=1e-3)
    single = [np.asarray(a, dtype=np.float32) for a in (x_ref, y_ref, x_fb, y_fb)]
    double = [a.astype(np.float64) for a in single]
    got = evaluate_contour(*single, CENTER, RADIUS).as_dict()
    expected = evaluate_contour(*double, CENTER, RADIUS).as_dict()
    for name, value in got.items():
        assert value.dtype == np.float64, name
        np.testing.assert_array_equal(value, expected[name], err_msg=name)
    radial = radial_error(single[2], single[3], CENTER, RADIUS)
    assert radial.dtype == np.float64
    np.testing.assert_array_equal(radial, radial_error(double[2], double[3], CENTER, RADIUS))
    for x, y in ((single[2], double[3]), (double[2], single[3]), (single[2], single[3])):
        for value, reference in zip(fit_circle(x, y), fit_circle(double[2], double[3])):
            assert value.dtype == np.float64
            np.testing.assert_array_equal(value, reference)
