"""Whether the orientation steps run their optional compiled kernels (numba).

The kernels live in modules of their own (:mod:`._resection_kernel`),
imported on first use: importing numba and loading a cached kernel costs a
new process about 0.5-0.7 s, once (compiling it, the first time, some 14-21
s). :func:`wanted` decides by ``lsq.Options.kernel``: ``"auto"`` runs the
kernel wherever numba is installed, as the bundle's kernel does, so that the
same call gives the same numbers in every process of an installation (a
serial run and its dask workers); kernel and array path agree to 1e-10
(the tests check it), not to the last bit.
"""
from __future__ import annotations

import importlib.util

from ..exceptions import InputError

__all__ = ["available", "wanted"]

_AVAILABLE = importlib.util.find_spec("numba") is not None


def available():
    """True if numba is installed."""
    return _AVAILABLE


def wanted(kernel):
    """Whether a call with ``Options.kernel = kernel`` runs the kernel."""
    if kernel == "numpy":
        return False
    if kernel == "numba" and not available():
        raise InputError("kernel='numba' needs numba installed (pip install numba)")
    return available()


def resection(*args):
    """:func:`._resection_kernel.resection`, imported on first use."""
    from ._resection_kernel import resection as compiled

    return compiled(*args)
