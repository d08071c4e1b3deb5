"""LQR gain design with scipy's continuous-time Riccati solver.

Given the linear model ẋ = A·x + B·u, LQR finds K minimising ∫ xᵀQx + uᵀRu dt, and the
law u = −K·x. Bryson's rule picks the weights from what you will tolerate:
Q = diag(1/x_max²), R = 1/u_max².

The brain only ever sees the resulting numbers; the model comes from the same reference
model the tests hold the physics against, so the learner designs on what they simulate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg


def bryson(x_max: Sequence[float], u_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Q, R from the largest tolerated state excursions and input."""
    q = np.diag([1.0 / float(v) ** 2 for v in x_max])
    r = np.array([[1.0 / float(u_max) ** 2]])
    return q, r


def lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """K for u = −K·x, from the continuous algebraic Riccati equation."""
    p = scipy.linalg.solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ p)


def closed_loop_poles(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Eigenvalues of A − B·K, sorted by real part."""
    poles = np.linalg.eigvals(a - b @ k)
    return poles[np.argsort(poles.real)]
