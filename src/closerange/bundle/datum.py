"""The datum of a free network: inner constraints ``G^T dx = 0`` (Okamoto eqs. 8-12).

Without control the bundle's design matrix ``A`` is rank deficient: any
transformation of object space that the camera model can follow leaves every
image coordinate unchanged. Its linearisation at the current approximations
gives the columns of ``G`` with ``A G = 0`` (eq. 8):

* :func:`projective_vectors`, 15 columns: a 3D projective transformation
  ``X' ~ (I + E) X`` (homogeneous, 16 elements of ``E`` less the overall
  scale), which DLT cameras follow by ``P' = P (I + E)^-1`` (eqs. 4, 10).
  With ``normalize=False`` the columns are exactly eq. 10: ``g1..g3``
  translations (``E = e_i e_4^T``), ``g4..g12`` the linear part (``E = -e_i
  e_j^T``, ``j`` = X, Y, Z outer, ``i`` inner), ``g13..g15`` the projective
  part (``E = -e_4 e_j^T``, point part ``X_j (X, Y, Z)``);
* :func:`similarity_vectors`, 7 columns: a 3D similarity (3 translations, 3
  small rotations, scale), which metric cameras (centre + small object-frame
  rotation, :class:`closerange.bundle.general.MetricCameras`) follow.

``normalize=True`` (the default, used by the solver) builds the same
transformations in Hartley-conditioned coordinates (centroid of the points
at the origin, mean distance sqrt 3): the columns differ but span the same
space (the linearised projective and similarity groups are invariant under
such a change of coordinates), and they have comparable sizes.

A :class:`Datum` tells the bundle solver which constraints to apply: over
all points (Meissl's inner constraints, minimum trace of the points'
covariance) or over a chosen set of datum points (minimum trace over those),
optionally with the camera rows as in eq. 10 (minimum norm over all unknowns,
which mixes units). :func:`s_transformation` carries a solution or a
covariance matrix from one datum to another (Baarda's S-transformation);
:func:`change_datum` applies it to a metric network's points and their
cofactor matrix exactly (the fitting similarity applied, not linearised).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..exceptions import InputError
from ._so3 import exp_so3

__all__ = ["Datum", "projective", "similarity", "projective_vectors", "similarity_vectors", "s_transformation",
           "change_datum"]


@dataclass(frozen=True)
class Datum:
    """Inner constraints for :func:`closerange.bundle.solver.solve`.

    Fields
    ------
    name : str
        For reports, e.g. ``"inner constraints, 15 projective"``.
    vectors : callable
        ``vectors(cameras, points) -> (G_cameras (..., m, p, d), G_points
        (..., n, 3, d))`` at the current approximations (camera states as the
        camera model stores them).
    points : tuple of int or None
        Datum points (indices); None: every free point.
    cameras : bool
        Also constrain the camera parameters (eq. 10's camera rows).
    """

    name: str
    vectors: Callable
    points: tuple | None = None
    cameras: bool = False


def projective(points=None, cameras=False):
    """The 15-parameter projective datum of a DLT network (Okamoto eqs. 10, 12).

    Examples
    --------
    >>> projective(points=[0, 1, 2, 3, 4]).name
    'inner constraints, 15 projective (5 datum points)'
    """
    return Datum(_name("15 projective", points, cameras), lambda L, XYZ: projective_vectors(L, XYZ),
                 _points(points), bool(cameras))


def similarity(points=None, cameras=False):
    """The 7-parameter similarity datum of a metric network (the conventional free network).

    For camera states ``(Xs, Ys, Zs, a1 ... c3)`` with increments
    ``(dXs, dYs, dZs, theta)`` (:class:`closerange.bundle.general.MetricCameras`).

    Examples
    --------
    >>> similarity().name
    'inner constraints, 7 similarity (all points)'
    """
    return Datum(_name("7 similarity", points, cameras), lambda state, XYZ: similarity_vectors(state[..., :3], XYZ),
                 _points(points), bool(cameras))


def _name(kind, points, cameras):
    where = "all points" if points is None else f"{len(_points(points))} datum points"
    return f"inner constraints, {kind} ({where}{', and the cameras' if cameras else ''})"


def _points(points):
    if points is None:
        return None
    index = np.asarray(points)
    if index.ndim != 1 or index.size == 0 or not np.issubdtype(index.dtype, np.integer):
        raise InputError(f"datum points must be a non-empty list of point indices, got {points!r}")
    return tuple(int(i) for i in index)


def _frame(XYZ, normalize):
    """Centroid (..., 3) and scale (...) of the conditioning (0 and 1 without it)."""
    if not normalize:
        return np.zeros(XYZ.shape[:-2] + (3,)), np.ones(XYZ.shape[:-2])
    centroid = XYZ.mean(axis=-2)
    scale = np.sqrt(3.0) / np.linalg.norm(XYZ - centroid[..., None, :], axis=-1).mean(axis=-1)
    return centroid, scale


def _generators():
    """The 15 matrices E (15, 4, 4) of eq. 10, in its order and signs."""
    E = np.zeros((15, 4, 4))
    for i in range(3):
        E[i, i, 3] = 1.0  # g1..g3: translations
    for j in range(3):
        for i in range(3):
            E[3 + 3 * j + i, i, j] = -1.0  # g4..g12
    for j in range(3):
        E[12 + j, 3, j] = -1.0  # g13..g15
    return E


def projective_vectors(L, XYZ, normalize=True):
    """The 15 null-space vectors of a DLT network (Okamoto eq. 10).

    Parameters
    ----------
    L : array_like, shape (..., m, 11)
        DLT parameters of the m images (current approximations).
    XYZ : array_like, shape (..., n, 3)
        Object points (current approximations).
    normalize : bool
        Build the transformations in conditioned coordinates (module
        docstring); False gives eq. 10's columns exactly.

    Returns
    -------
    G_cameras : ndarray, shape (..., m, 11, 15)
    G_points : ndarray, shape (..., n, 3, 15)

    Examples
    --------
    Eq. 10's first column at the camera ``L`` and the point (X, Y, Z):

    >>> L = np.arange(1.0, 12.0)
    >>> Gc, Gp = projective_vectors(L[None], [[2.0, 3.0, 4.0]], normalize=False)
    >>> Gc[0, :, 0].tolist() == (L[8] * L - [0, 0, 0, L[0], 0, 0, 0, L[4], 0, 0, 0]).tolist()
    True
    >>> Gp[0, :, 0].tolist(), Gp[0, :, 12].tolist()
    ([1.0, 0.0, 0.0], [4.0, 6.0, 8.0])
    """
    L = np.asarray(L, dtype=float)
    XYZ = np.asarray(XYZ, dtype=float)
    centroid, scale = _frame(XYZ, normalize)
    T = np.zeros(centroid.shape[:-1] + (4, 4))  # conditioned = T original (homogeneous)
    T[..., :3, :3] = scale[..., None, None] * np.eye(3)
    T[..., :3, 3] = -scale[..., None] * centroid
    T[..., 3, 3] = 1.0
    E = np.linalg.solve(T[..., None, :, :], _generators() @ T[..., None, :, :])  # (..., 15, 4, 4), original frame
    Xh = np.concatenate([XYZ, np.ones(XYZ.shape[:-1] + (1,))], axis=-1)
    dXh = np.swapaxes(E @ np.swapaxes(Xh, -1, -2)[..., None, :, :], -1, -3)  # (..., n, 4, 15)
    G_points = dXh[..., :3, :] - XYZ[..., :, None] * dXh[..., 3:, :]
    P = np.concatenate([L, np.ones(L.shape[:-1] + (1,))], axis=-1).reshape(L.shape[:-1] + (3, 4))
    dP = -(P[..., :, None, :, :] @ E[..., None, :, :, :]).reshape(L.shape[:-1] + (15, 12))  # dP = -P E
    dL = dP[..., :11] - L[..., None, :] * dP[..., 11:]  # keep P34 = 1
    return np.swapaxes(dL, -1, -2), G_points


def similarity_vectors(centers, XYZ, normalize=True):
    """The 7 null-space vectors of a metric network: translation, rotation, scale.

    Camera increments ``(dXs, dYs, dZs, theta_X, theta_Y, theta_Z)`` with
    ``R <- exp([theta]x) R`` (object-frame rotation); points ``dX = t +
    omega x (X - c) + s (X - c)``, centres likewise, ``theta = omega``.

    Parameters
    ----------
    centers : array_like, shape (..., m, 3)
        Perspective centres.
    XYZ : array_like, shape (..., n, 3)
        Object points.
    normalize : bool
        Rotation and scale about the points' centroid, divided by their mean
        distance from it (False: about the origin, unscaled).

    Returns
    -------
    G_cameras : ndarray, shape (..., m, 6, 7)
    G_points : ndarray, shape (..., n, 3, 7)

    Examples
    --------
    >>> Gc, Gp = similarity_vectors([[0.0, 0.0, 10.0]], [[1.0, 0.0, 0.0]], normalize=False)
    >>> Gp[0, :, 5].tolist(), Gc[0, :, 5].tolist()  # rotation about Z
    ([0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    """
    centers = np.asarray(centers, dtype=float)
    XYZ = np.asarray(XYZ, dtype=float)
    centroid, scale = _frame(XYZ, normalize)

    def block(points):
        d = (points - centroid[..., None, :]) * scale[..., None, None]
        G = np.zeros(points.shape[:-1] + (3, 7))
        G[..., :, :3] = np.eye(3)
        for a, e in enumerate(np.eye(3)):
            G[..., :, 3 + a] = np.cross(e, d)
        G[..., :, 6] = d
        return G

    G_cameras = np.zeros(centers.shape[:-1] + (6, 7))
    G_cameras[..., :3, :] = block(centers)
    G_cameras[..., 3:, 3:6] = scale[..., None, None, None] * np.eye(3)
    return G_cameras, block(XYZ)


def s_transformation(G, datum):
    """Baarda's S-transformation into the datum of minimum norm over ``datum``.

    ``S = I - G (G^T W G)^-1 G^T W`` with ``W = diag(datum)``: ``S dx``
    carries a solution (its difference from the approximations, or its error)
    from any datum into the one with ``G^T W dx = 0``, ``S Q S^T`` its
    cofactor matrix. With ``W`` selecting the datum points' coordinates the
    new datum is the inner-constraint one over those points, whose cofactor
    matrix has the least trace over them of all datums.

    Parameters
    ----------
    G : array_like, shape (..., u, d)
        Null-space vectors (rows: the unknowns of the solution to transform).
    datum : array_like, shape (..., u)
        Weights of the unknowns in the datum's norm: 1 for the coordinates
        of datum points, 0 for the others (any non-negative weights).

    Returns
    -------
    S : ndarray, shape (..., u, u)

    Raises
    ------
    InputError
        If the datum unknowns do not fix the d datum parameters.

    Examples
    --------
    Two points on a line, datum = their mean (translation only):

    >>> S = s_transformation(np.ones((2, 1)), [1.0, 1.0])
    >>> (S @ [3.0, 5.0]).tolist()
    [-1.0, 1.0]
    """
    G = np.asarray(G, dtype=float)
    W = np.asarray(datum, dtype=float)
    GW = np.swapaxes(G, -1, -2) * W[..., None, :]
    M = GW @ G
    if np.any(np.linalg.matrix_rank(M) < G.shape[-1]):
        raise InputError("s_transformation: the datum unknowns do not fix all datum parameters")
    return np.eye(G.shape[-2]) - G @ np.linalg.solve(M, GW)


def change_datum(points, cofactor, reference, datum_points=None, max_iterations=20):
    """Carry a metric network's points and their cofactor matrix into another datum (S-transformation).

    The new datum is the inner-constraint datum of a 7-parameter similarity
    over the ``datum_points`` with respect to ``reference``: the points are
    moved by the similarity that fits them, over the datum points, to the
    reference in the least squares sense (``G^T W (X_new - reference) = 0``,
    solved exactly by iterating the linearised fit and applying the
    similarity exactly), and the cofactor matrix is ``S M Q M^T S^T`` with
    ``M`` the similarity's linear part and ``S`` Baarda's S-matrix
    (:func:`s_transformation`) at the new points. The shape (and so every
    datum-invariant quantity) is unchanged.

    Parameters
    ----------
    points : array_like, shape (n, 3)
        A solution in any datum (e.g. minimal constraints).
    cofactor : array_like, shape (3 n, 3 n)
        Its cofactor (or covariance) matrix (``Options(full_point_covariance=True)``).
    reference : array_like, shape (n, 3)
        The coordinates the new datum refers to (e.g. the approximations).
    datum_points : sequence of int, optional
        The points of the new datum (default all).
    max_iterations : int

    Returns
    -------
    points : ndarray, shape (n, 3)
    cofactor : ndarray, shape (3 n, 3 n)

    Raises
    ------
    InputError
        Wrong shapes, or datum points that do not fix a similarity.

    Examples
    --------
    A triangle moved by 1 in X comes back onto its reference:

    >>> X = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> moved, Q = change_datum(X + [1.0, 0, 0], np.eye(12), X)
    >>> bool(np.allclose(moved, X, atol=1e-12)), Q.shape
    (True, (12, 12))
    """
    X = np.array(points, dtype=float)
    ref = np.asarray(reference, dtype=float)
    Q = np.asarray(cofactor, dtype=float)
    n = len(X)
    if X.shape != (n, 3) or ref.shape != (n, 3) or Q.shape != (3 * n, 3 * n):
        raise InputError(f"change_datum needs points (n, 3), cofactor (3 n, 3 n) and reference (n, 3), got "
                         f"{X.shape}, {Q.shape}, {ref.shape}")
    W = np.zeros((n, 3))
    W[slice(None) if datum_points is None else list(_points(datum_points))] = 1.0
    W = W.reshape(-1)
    M = np.eye(3)
    for _ in range(max_iterations):
        centroid, scale = _frame(X[W.reshape(n, 3)[:, 0] > 0], True)
        G = _similarity_columns(X, centroid, scale)
        GW = G.T * W
        normal = GW @ G
        if np.linalg.matrix_rank(normal) < 7:
            raise InputError("change_datum: the datum points do not fix the 7 parameters of a similarity")
        p = np.linalg.solve(normal, GW @ (ref - X).reshape(-1))
        rotation = exp_so3(scale * p[3:6]) * (1.0 + scale * p[6])
        X = centroid + p[:3] + (X - centroid) @ rotation.T
        M = rotation @ M
        if np.abs(p).max() <= 1e-15 * max(1.0, np.abs(X).max()):
            break
    centroid, scale = _frame(X[W.reshape(n, 3)[:, 0] > 0], True)
    S = s_transformation(_similarity_columns(X, centroid, scale), W)
    big = np.kron(np.eye(n), M)
    return X, S @ big @ Q @ big.T @ S.T


def _similarity_columns(X, centroid, scale):
    d = (X - centroid) * scale
    G = np.zeros(X.shape[:-1] + (3, 7))
    G[..., :, :3] = np.eye(3)
    for a, e in enumerate(np.eye(3)):
        G[..., :, 3 + a] = np.cross(e, d)
    G[..., :, 6] = d
    return G.reshape(-1, 7)
