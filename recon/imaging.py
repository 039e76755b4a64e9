"""Image formation for fire and its inverse (thesis §5.1, Eqs. 5.1-5.6).

Forward (5.5): I = tau * I_bg + (1 - tau) * I_inf, with tau = exp(-L) and L = sigma_t * ∫rho ds (5.2);
with a black background (I_bg = 0) this is (5.3): I = (1 - tau) * I_inf.

Inverse (5.4 / 5.6): L = -log((I - I_inf) / (I_bg - I_inf)).

The rule for pixels outside the model's range (so that no inf or NaN reaches a solver):
- saturated: the camera saturates at I_max = I_inf - eps (eps = 1 DN for 8-bit data, as in the thesis).
  Intensities at or above I_max are clamped to I_max, giving the finite largest line integral
  L_max = log((I_inf - I_bg) / eps). They are flagged in the returned mask: the true value is >= L_max.
- below background (noise on an empty ray, I < I_bg): clamped to I_bg, i.e. L = 0.
- non-finite input is an error (recon.errors.InputError, a ValueError), never silently mapped.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError, OptionError


def forward(line_integral, I_inf: float, background=0.0):
    """Pixel intensity from the optical depth L = sigma_t ∫rho ds (Eq. 5.5). Arrays broadcast; float64."""
    tau = np.exp(-np.asarray(line_integral, dtype=np.float64))
    return tau * np.asarray(background, dtype=np.float64) + (1.0 - tau) * I_inf


def to_line_integral(image, I_inf: float, background=0.0, eps: float = 1.0):
    """Optical depth L (float64, same shape as image) and the saturation mask (bool) (Eqs. 5.4, 5.6).

    image: intensities in the same units as I_inf (any numeric dtype); background: scalar or array
    broadcastable to image, each value < I_inf - eps. See the module docstring for the clamping rule.
    """
    I = np.asarray(image, dtype=np.float64)
    bg = np.broadcast_to(np.asarray(background, dtype=np.float64), I.shape)
    if not np.all(np.isfinite(I)):
        raise InputError("image holds non-finite values")
    if not eps > 0:
        raise OptionError(f"eps must be > 0, got {eps}")
    I_max = I_inf - eps
    if np.any(bg >= I_max):
        raise OptionError(f"background must stay below I_max = I_inf - eps = {I_max:g}")
    saturated = I >= I_max
    I = np.clip(I, bg, I_max)
    return -np.log((I_inf - I) / (I_inf - bg)), saturated


def max_line_integral(I_inf: float, background=0.0, eps: float = 1.0):
    """The largest optical depth the transform can report, log((I_inf - I_bg)/eps)."""
    return np.log((I_inf - np.asarray(background, dtype=np.float64)) / eps)


def default_I_inf(image) -> float:
    """Thesis §5.1: I_inf = I_max + eps with I_max the sensor's full scale (255 -> 256).

    Raises
    ------
    OptionError (a ValueError, recon.errors)
        For float images, which have no full scale: they need an explicit I_inf.
    """
    a = np.asarray(image)
    if np.issubdtype(a.dtype, np.integer):
        return float(np.iinfo(a.dtype).max) + 1.0
    raise OptionError("float images need an explicit I_inf (intensity of an infinitely thick flame)")


def default_eps(image, I_inf: float) -> float:
    """The saturation margin I_inf - I_max: 1 DN for integer images (thesis §5.1), I_inf / 256 for float
    images (the thesis's 8-bit ratio)."""
    return 1.0 if np.issubdtype(np.asarray(image).dtype, np.integer) else float(I_inf) / 256.0
