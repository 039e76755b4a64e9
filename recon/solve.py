"""Bound-constrained least squares min ||A x - b||_2 s.t. x >= 0 (thesis §5.3.2)."""
from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.sparse


def nnls(A, b) -> np.ndarray:
    """Exact active-set NNLS (Lawson-Hanson, scipy.optimize.nnls) on the dense form of A (q, r)."""
    A = A.toarray() if scipy.sparse.issparse(A) else np.asarray(A, float)
    b = np.asarray(b, float)
    if A.shape[1] == 0:
        return np.zeros(0)
    if not np.any(b > 0):
        return np.zeros(A.shape[1])
    x, _ = scipy.optimize.nnls(A, b, maxiter=50 * A.shape[1])
    return x


SOLVERS = {"nnls": nnls}
