"""Error figures (thesis §5.3.6: MSE on input and held-out views; 3D error where truth exists)."""

from __future__ import annotations

import numpy as np


def mse(a, b) -> float:
    return float(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))


def relative_rmse(estimate, reference) -> float:
    """RMS(estimate - reference) / RMS(reference): 0 is perfect, 1 is as large as the signal."""
    ref = np.asarray(reference, float)
    denom = np.sqrt(np.mean(ref**2))
    return float(np.sqrt(mse(estimate, ref)) / denom) if denom > 0 else float("inf")


def nrmse(estimate, truth) -> float:
    """3D density error ||est - truth||_2 / ||truth||_2 (absolute: simulated scenes know sigma_t)."""
    return relative_rmse(estimate, truth)
