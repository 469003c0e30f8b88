"""Whether the orientation steps run their optional compiled kernels (numba).

The kernels live in modules of their own (:mod:`._resection_kernel`),
imported on first use: importing numba costs about 0.4 s and loading a
cached kernel a few tenths more (compiling it, the first time, some 40 s),
which a process that orients a few images should not pay. :func:`wanted`
decides by ``lsq.Options.kernel``.
"""
from __future__ import annotations

import importlib.util

from ..exceptions import InputError

__all__ = ["available", "wanted", "WORTH"]

#: ``kernel="auto"`` runs the kernel for batches of this many problems (a rule of the input alone, so that the
#: same call gives the same numbers in every process)
WORTH = 50
_AVAILABLE = importlib.util.find_spec("numba") is not None


def available():
    """True if numba is installed."""
    return _AVAILABLE


def wanted(kernel, problems):
    """Whether a call of ``problems`` problems with ``Options.kernel = kernel`` runs the kernel."""
    if kernel == "numpy":
        return False
    if kernel == "numba":
        if not available():
            raise InputError("kernel='numba' needs numba installed (pip install numba)")
        return True
    return problems >= WORTH and available()


def resection(*args):
    """:func:`._resection_kernel.resection`, imported on first use."""
    from ._resection_kernel import resection as compiled

    return compiled(*args)
