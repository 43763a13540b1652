"""refrax_2d / refrax_2d_yu / refrax_quartic: structural mistakes raise, out-of-domain values give NaN."""

import numpy as np
import pytest

import flatport


def test_unknown_method_names_the_argument():
    with pytest.raises(ValueError, match="method"):
        flatport.refrax_2d(0.05, 1.333, 1.0, 0.5, method="ferrari")


def test_shapes_that_do_not_broadcast():
    with pytest.raises(ValueError, match="broadcast"):
        flatport.refrax_2d(np.ones(3), 1.333, np.ones(4), 0.5)


def test_non_numeric_input_is_a_type_error():
    with pytest.raises(TypeError, match="sx"):
        flatport.refrax_2d(0.05, 1.333, np.array(["a"]), 0.5)


@pytest.mark.parametrize("method", ["halley", "closed_form", "newton", "bisection", "numpy_roots"])
def test_out_of_domain_rows_are_nan_and_the_rest_is_not(method):
    e = np.array([0.05, -0.05, 0.05, 0.05, np.nan, 0.05])
    r = np.array([1.333, 1.333, 0.0, -1.0, 1.333, 1.333])
    sx = np.array([1.0, 1.0, 1.0, 1.0, 1.0, np.inf])
    sy = np.full(6, 0.5)
    y, u = (np.asarray(a) for a in flatport.refrax_2d_yu(e, r, sx, sy, method=method))
    assert np.isfinite(y[0]) and np.isfinite(u[0]) and 0 < y[0] < 0.5
    assert np.all(np.isnan(y[1:])) and np.all(np.isnan(u[1:]))


def test_scalar_and_array_results_agree_and_broadcast():
    y = np.asarray(flatport.refrax_2d(0.05, 1.333, np.array([[1.0], [2.0]]), np.array([0.1, 0.2, 0.3])))
    assert y.shape == (2, 3)
    assert y[1, 2] == pytest.approx(float(flatport.refrax_2d(0.05, 1.333, 2.0, 0.3)), rel=1e-15)
    assert flatport.refrax_quartic(0.05, 1.333, np.ones(4), 0.5).shape == (4, 5)
