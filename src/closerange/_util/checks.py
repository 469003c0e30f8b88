"""Argument checks shared by the steps: one sentence naming the argument and the point."""
from __future__ import annotations

import numpy as np

from ..exceptions import InputError


def in_problem(flat, batch):
    """``" in problem i"`` (or ``(i, j)``) for a flat index into a batch shape; ``""`` without a batch."""
    if not batch:
        return ""
    index = tuple(int(i) for i in np.unravel_index(flat, batch))
    return f" in problem {index[0] if len(index) == 1 else index}"


def points(value, name, width):
    """``value`` as a float array of shape (..., n, width), finite; else an :class:`InputError`
    naming ``name`` and the first point (and problem) at fault."""
    try:
        a = np.asarray(value)
        complex_values = a.dtype.kind == "c"  # would lose its imaginary part
        a = a.astype(float) if not complex_values else None
    except (TypeError, ValueError):
        complex_values, a = False, None
    if a is None:
        raise InputError(f"{name} must be an array of numbers with shape (..., n, {width})"
                         + (", got complex numbers" if complex_values else ""))
    if a.ndim < 2 or a.shape[-1] != width:
        raise InputError(f"{name} must have shape (..., n, {width}), got {a.shape}")
    bad = ~np.isfinite(a).all(axis=-1)
    if bad.any():
        flat = int(np.flatnonzero(bad)[0])
        n = a.shape[-2]
        where = in_problem(flat // n, a.shape[:-2])
        raise InputError(f"{name} contains NaN or infinite values at point {flat % n}{where}")
    return a


def spread(centred):
    """Singular values (m, 3), descending, and right singular vectors (m, 3, 3) (rows) of centred point sets
    (m, n, 3): from the eigen-decomposition of the 3 x 3 scatter matrices, and from the SVD of the points
    themselves where the scatter's rounding (eps of its largest eigenvalue) could hide a second singular value
    below 1e-6 of the first (a collinear set)."""
    eigenvalues, vectors = np.linalg.eigh(np.swapaxes(centred, -1, -2) @ centred)
    sv, Vt = np.sqrt(np.clip(eigenvalues[:, ::-1], 0.0, None)), np.swapaxes(vectors[:, :, ::-1], -1, -2)
    close = eigenvalues[:, 1] <= 1e-12 * eigenvalues[:, 2]
    if close.any():
        _, sv[close], Vt[close] = np.linalg.svd(centred[close], full_matrices=False)
    return sv, Vt
