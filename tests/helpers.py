"""Shared test helpers: the central-difference Jacobian check (DESIGN.md) and the shared data folder."""
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPOSITORY = Path(__file__).resolve().parents[1]


def shared_data(*parts):
    """A path in the project's read-only data, ``shared/data`` beside the repository.

    Looked for in ``$CLOSERANGE_SHARED``, beside this checkout, and beside the repository a clone was made
    from (``git remote get-url origin``), so a fresh clone elsewhere (CI) finds it too.
    """
    candidates = [Path(os.environ["CLOSERANGE_SHARED"])] if os.environ.get("CLOSERANGE_SHARED") else []
    candidates.append(REPOSITORY.parent / "shared")
    origin = subprocess.run(["git", "-C", str(REPOSITORY), "remote", "get-url", "origin"], capture_output=True,
                            text=True).stdout.strip()
    if origin and Path(origin).is_dir():
        candidates.append(Path(origin).resolve().parent / "shared")
    for root in candidates:
        if (root / "data").is_dir():
            return root.joinpath("data", *parts)
    pytest.fail("the shared data folder is missing: put it beside the repository as ../shared (or set "
                f"CLOSERANGE_SHARED); looked in {', '.join(map(str, candidates))}")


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
