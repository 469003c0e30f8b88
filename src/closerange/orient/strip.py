"""Bridging of models and strip formation (Lu Jue, sections 3.3 and 3.4).

A strip of ``m`` images gives ``m - 1`` dependent relative orientations: pair
``j`` (images ``j`` and ``j + 1``, 0-based) has ``R_j`` (image ``j + 1`` ->
image ``j``) and the baseline ``B_j`` (perspective centre of image ``j + 1``
in the frame of image ``j``, ``|B_j|`` = its base). Its model has its origin at
the centre of image ``j``, axes parallel to image ``j`` and the scale of
``B_j``.

Bridging (eq. 14): a point common to model ``j`` and model ``j + 1`` has the
coordinates ``X_j = B_j + k_{j+1} R_j X_{j+1}``; the scale ``k_{j+1}`` of model
``j + 1`` relative to model ``j`` is adjusted over all common points (three
observation equations per point, one unknown) on the engine.

Strip formation (eqs. 15-17) then chains rotations, scales and centres into
the frame of the first image (the strip frame, scale of the first model)::

    R'_0 = I,  R'_{j+1} = R'_j R_j,   k'_0 = 1,  k'_{j+1} = k'_j k_{j+1},
    S_0 = 0,   S_{j+1} = S_j + k'_j R'_j B_j.

The paper writes the product as ``R(j) ... R(1)``, which is the same chain
for rotations defined in the other direction; with ours (right -> left) the
factors multiply on the right.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import DegenerateGeometryError, InputError
from ..lsq import Adjustment, Options, adjust

__all__ = ["bridge", "Bridging", "ScaleModel", "form_strip", "Strip"]


class ScaleModel:
    """Observation equations of eq. 14 for the engine (:class:`closerange.lsq.Model`), one unknown ``k``:
    observed ``X_left - B`` (..., 3 n), computed ``k R X_right``; no conditions. As :func:`bridge` builds it."""

    title = "bridging of models (Lu Jue eq. 14)"
    names = ("k",)

    def __init__(self, left_points, right_points, R, baseline):
        self.observed = (left_points - baseline[..., None, :]).reshape(left_points.shape[:-2] + (-1,))
        self.rotated = np.einsum("...ij,...nj->...ni", R, right_points).reshape(self.observed.shape)

    def linearize(self, x):
        return self.observed - x * self.rotated, self.rotated[..., None], None

    def conditions(self, x):
        return None


@dataclass
class Bridging:
    """Scale of one model relative to the previous one (eq. 14).

    ``scale`` (...), ``sigma0`` (model units), ``residuals`` (..., n, 3),
    ``adjustment`` (the engine result).
    """

    scale: np.ndarray
    sigma0: np.ndarray
    residuals: np.ndarray
    adjustment: Adjustment

    def summary(self):
        return self.adjustment.summary() + f"\n  scale k = {np.asarray(self.scale).ravel()[0]:.9g}"


def bridge(left_points, right_points, R, baseline, options=None):
    """Scale ``k`` of the right model in the left model: ``X_left = B + k R X_right`` (eq. 14).

    Parameters
    ----------
    left_points : array_like, shape (..., n, 3)
        Common points in the left model (frame of its left image).
    right_points : array_like, shape (..., n, 3)
        The same points in the right model (frame of its own left image,
        which is the right image of the left model).
    R : array_like, shape (..., 3, 3)
        Rotation of that image into the left model's frame.
    baseline : array_like, shape (..., 3)
        Its perspective centre in the left model.

    Returns
    -------
    Bridging

    Raises
    ------
    InputError
        With no common point, NaN or wrong shapes.

    Examples
    --------
    >>> R = np.eye(3)
    >>> right = np.array([[0.0, 0.0, -3.0], [1.0, 0.0, -4.0]])
    >>> left = np.array([1.0, 0.0, 0.0]) + 2.5 * right
    >>> round(float(bridge(left, right, R, [1.0, 0.0, 0.0]).scale), 12)
    2.5
    """
    left_points = np.asarray(left_points, dtype=float)
    right_points = np.asarray(right_points, dtype=float)
    if left_points.shape[-1:] != (3,) or left_points.shape != right_points.shape or left_points.ndim < 2:
        raise InputError(
            f"bridging needs left and right model points of the same shape (..., n, 3), "
            f"got {left_points.shape} and {right_points.shape}"
        )
    if left_points.shape[-2] < 1:
        raise InputError("bridging needs at least one point common to both models")
    if not (np.isfinite(left_points).all() and np.isfinite(right_points).all()):
        raise InputError("bridging: model points contain NaN or infinite values")
    R = np.asarray(R, dtype=float)
    baseline = np.asarray(baseline, dtype=float)
    model = ScaleModel(left_points, right_points, R, baseline)
    batch = np.broadcast_shapes(model.observed.shape[:-1], R.shape[:-2], baseline.shape[:-1])
    # linear in k: the least-squares value is the start, one step confirms it
    num = np.einsum("...n,...n->...", model.rotated, model.observed)
    den = np.einsum("...n,...n->...", model.rotated, model.rotated)
    start = np.broadcast_to(num / den, batch)[..., None]
    res = adjust(model, start, options or Options())
    return Bridging(
        scale=res.x[..., 0],
        sigma0=res.sigma0,
        residuals=res.residuals.reshape(res.residuals.shape[:-1] + (-1, 3)),
        adjustment=res,
    )


@dataclass
class Strip:
    """Images of a strip in the frame of the first image (eqs. 15-17).

    ``R`` (..., m, 3, 3) image -> strip frame; ``centers`` (..., m, 3);
    ``model_scales`` (..., m - 1) the cumulated scales ``k'_j`` of the
    models; ``bridgings`` the list of :class:`Bridging` (one per model after
    the first).
    """

    R: np.ndarray
    centers: np.ndarray
    model_scales: np.ndarray
    bridgings: list

    def summary(self):
        lines = [f"strip of {self.R.shape[-3]} images (Lu Jue eqs. 14-17)"]
        scales = np.asarray(self.model_scales)
        for j in range(scales.shape[-1]):
            lines.append(f"  model {j + 1}: scale k' = {scales[..., j].ravel()[0]:.9g}")
        return "\n".join(lines)


def form_strip(relative, bridgings):
    """Chain relative orientations and bridging scales into one strip (eqs. 15-17).

    Parameters
    ----------
    relative : sequence of (R, baseline)
        For each pair ``j`` of consecutive images, ``R`` (..., 3, 3) and
        ``baseline`` (..., 3) of its dependent relative orientation.
    bridgings : sequence of Bridging
        ``len(relative) - 1`` scales, model ``j + 1`` relative to model ``j``.

    Returns
    -------
    Strip

    Examples
    --------
    Three images along X, unit bases, no rotation, second model at scale 2:

    >>> pair = (np.eye(3), np.array([1.0, 0.0, 0.0]))
    >>> b = bridge([[1.0, 0.0, -4.0]], [[0.0, 0.0, -2.0]], np.eye(3), [1.0, 0.0, 0.0])
    >>> form_strip([pair, pair], [b]).centers.round(12).tolist()
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0]]
    """
    if len(bridgings) != len(relative) - 1:
        raise InputError(f"a strip of {len(relative)} pairs needs {len(relative) - 1} bridgings, got {len(bridgings)}")
    R0, B0 = (np.asarray(a, dtype=float) for a in relative[0])
    batch = np.broadcast_shapes(R0.shape[:-2], B0.shape[:-1], *(np.shape(b.scale) for b in bridgings))
    rotations = [np.broadcast_to(np.eye(3), batch + (3, 3))]
    centers = [np.zeros(batch + (3,))]
    scale = np.ones(batch)
    scales = []
    for j, (R, B) in enumerate(relative):
        if j > 0:
            k = bridgings[j - 1].scale
            if np.any(~np.isfinite(k) | (k <= 0)):
                raise DegenerateGeometryError(
                    f"bridging of model {j + 1} to model {j} gave a non-positive scale: "
                    "the common points do not tie the models together"
                )
            scale = scale * k
        scales.append(scale)
        centers.append(centers[-1] + scale[..., None] * np.einsum("...ij,...j->...i", rotations[-1], B))
        rotations.append(rotations[-1] @ R)
    return Strip(
        R=np.stack(rotations, axis=-3),
        centers=np.stack(centers, axis=-2),
        model_scales=np.stack(scales, axis=-1),
        bridgings=list(bridgings),
    )
