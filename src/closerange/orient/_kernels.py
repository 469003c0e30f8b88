"""Whether the orientation steps run their optional compiled kernels (numba).

The kernels live in modules of their own (:mod:`._resection_kernel`),
imported on first use: importing numba costs about 0.4 s and loading a
cached kernel a few tenths more (compiling it, the first time, some 10-20 s),
which a process that orients a few images should not pay. :func:`wanted`
decides by ``lsq.Options.kernel``: ``"auto"`` runs the kernel for a batch of
:data:`WORTH` problems or more, and for any call once the kernel has run in
the process (it is loaded: a single call then costs a fraction of a
millisecond instead of about two). Kernel and array path give the same
numbers to rounding (1e-12 relative; the tests check it), so the result of
a call does not depend on what ran before it.
"""
from __future__ import annotations

import importlib.util

from ..exceptions import InputError

__all__ = ["available", "wanted", "WORTH"]

#: ``kernel="auto"`` runs the kernel for batches of this many problems, and for any call once it has run
WORTH = 50
_AVAILABLE = importlib.util.find_spec("numba") is not None
_LOADED = False  # the resection kernel has run in this process (compiled, or loaded from numba's disk cache)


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
    return (problems >= WORTH or _LOADED) and available()


def resection(*args):
    """:func:`._resection_kernel.resection`, imported on first use."""
    global _LOADED
    from ._resection_kernel import resection as compiled

    result = compiled(*args)
    _LOADED = True
    return result
