"""Shared test helpers: the central-difference Jacobian check (DESIGN.md)."""
import numpy as np


def numeric_jacobian(fun, x, h=1e-6):
    """Central differences of ``fun`` (returning an array) at ``x`` (1-D)."""
    x = np.asarray(x, dtype=float)
    f0 = np.asarray(fun(x))
    J = np.empty(f0.shape + x.shape)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h * max(1.0, abs(x[i]))
        J[..., i] = (np.asarray(fun(x + e)) - np.asarray(fun(x - e))) / (2 * e[i])
    return J


def assert_jacobian(fun, jac, x, rtol=1e-6, h=1e-6):
    """Analytic ``jac(x)`` equals central differences of ``fun`` at ``x``."""
    J = np.asarray(jac(x))
    Jn = numeric_jacobian(fun, x, h)
    scale = max(np.abs(Jn).max(), 1e-300)
    err = np.abs(J - Jn).max() / scale
    assert err < rtol, f"Jacobian mismatch: max relative error {err:.3g}"
