"""The image-formation transform (Eqs. 5.4-5.6) inverts the forward model (5.3, 5.5), extremes included."""

import numpy as np
import pytest

from recon.imaging import forward, max_line_integral, to_line_integral


@pytest.mark.parametrize("I_inf,bg", [(256.0, 0.0), (240.0, 0.0), (240.0, 37.5), (65536.0, 1000.0)])
def test_transform_inverts_forward_model(I_inf, bg):
    eps = 1.0
    L_max = float(max_line_integral(I_inf, bg, eps))
    # Optical depths from tiny to just below saturation, on a log grid (1e-12 .. L_max).
    L = np.concatenate([[0.0], np.geomspace(1e-12, L_max * (1 - 1e-9), 2000)])
    I = forward(L, I_inf, bg)
    back, sat = to_line_integral(I, I_inf, bg, eps)
    assert not sat[:-1].any()
    # Double precision: the error is the rounding of I, amplified by dL/dI = 1 / (I_inf - I).
    bound = 4 * np.finfo(float).eps * I_inf / (I_inf - I) + 1e-300
    assert np.all(np.abs(back - L) <= bound * np.maximum(1.0, L) + 1e-13)


def test_saturated_and_below_background_are_clamped_and_finite():
    I_inf, bg = 256.0, 20.0
    I = np.array([0.0, 19.0, 20.0, 255.0, 256.0, 1e6])
    L, sat = to_line_integral(I, I_inf, bg)
    assert np.all(np.isfinite(L)) and np.all(L >= 0)
    np.testing.assert_array_equal(L[:3], 0.0)  # at or below background: no fire
    np.testing.assert_allclose(L[3:], np.log((I_inf - bg) / 1.0))  # clamped at I_max = I_inf - eps
    np.testing.assert_array_equal(sat, [False, False, False, True, True, True])


def test_uint8_and_per_pixel_background():
    img = np.array([[0, 128], [255, 30]], dtype=np.uint8)
    bg = np.array([[0.0, 10.0], [10.0, 30.0]])
    L, sat = to_line_integral(img, 256.0, bg)
    np.testing.assert_allclose(L[0, 1], -np.log((128 - 256) / (10 - 256)))
    assert L[1, 1] == 0.0 and not sat[0, 1]


def test_invalid_input_is_refused():
    with pytest.raises(ValueError, match="non-finite"):
        to_line_integral(np.array([np.nan]), 256.0)
    with pytest.raises(ValueError, match="background"):
        to_line_integral(np.array([1.0]), 256.0, background=255.5)
