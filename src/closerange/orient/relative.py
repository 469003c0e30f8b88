"""Dependent relative orientation (Lu Jue, section 3.1).

The model frame is the frame of the left image (origin at its perspective
centre). The right image has the rotation ``R`` (right-image vectors -> model
frame, ``R_model_from_right``) and its perspective centre at the baseline
``B = (Bx, By, Bz)`` with ``|B| = base``. Each point measured in both images
gives the coplanarity condition (eq. 7)::

    F = det [B; X1; X2] = B . (X1 x X2) = 0,   X1 = v1,  X2 = R v2,

with the image vectors ``v = (x - x0, y - y0, -f)`` (distortion corrected,
:meth:`closerange.Camera.image_vectors`). As the paper does, the twelve
unknowns ``Bx By Bz a1 ... c3`` (``R`` row-major) are adjusted with seven
conditions (eq. 11): ``|B|^2 = base^2`` and six orthogonality conditions, on
the engine :func:`closerange.lsq.adjust`; redundancy ``n - 12 + 7 = n - 5``.

Two corrections to the paper, both checked by the tests:

* eq. 10's ``a15`` is ``dF/da2 = (y2 - y0)(By Z1 - Bz Y1)``; in general
  ``dF/dR_ij = (B x X1)_i v2_j`` and ``dF/dB = X1 x X2``.
* the orthogonality conditions are ``R^T R = I`` (three column norms and the
  three products of columns). Eq. 11 mixes row norms with column products;
  that set loses rank wherever the matrix of squared elements of ``R`` is
  singular, e.g. for a rotation of 45 degrees about a coordinate axis, and the
  bordered normal equations become singular there.

Weights. ``F`` is a function of four measured coordinates ``(x1, y1, x2,
y2)``; each equation gets ``p = 1 / (sigma^2 |g|^2)`` with the gradient ``g =
dF/d(x1, y1, x2, y2)``, recomputed at every linearisation (the first-order
equivalent of the Gauss-Helmert model). The residual of a point is then the
Sampson distance ``F / |g|`` in mm: the shortest shift of its four image
coordinates that satisfies the linearised coplanarity condition, and
``sigma0`` (with ``sigma=None``) estimates the standard deviation of one image
coordinate in mm.

No approximate values are needed. The closed-form start of 8 and more points
is the normalised linear 8-point essential matrix (:func:`essential_candidates`),
its fourfold ambiguity resolved by triangulating the points and keeping the
candidate that puts them in front of both images (image-space depth ``u_z <
0``).

Five to seven points (the five independent unknowns are determined by five
points; von Gruber's six are the textbook case) start from the minimal
5-point essential matrix (Nister 2004, Stewenius et al. 2006;
:func:`.minimal.five_point_essential`, least squares in its null space for
6 and 7 points): up to ten real solutions, each split into the orientation
with the most points in front. With exactly 5 points the adjustment has no
redundancy: every solution with every point in front is refined and
returned, the one with the smallest ``v^T P v`` as the result, the others in
``.alternatives``, and ``.summary()`` says the points cannot tell them apart.
With 6 and 7 points the starts whose RMS Sampson distance is within
``START_RATIO`` of the best are refined; the best refined one is the result,
and another that fits about as well (``FIT_RATIO``) is an alternative, as for
points near a critical surface.

Coplanar points. The conditioned 8-point system then has three null vectors
instead of one, and the coplanarity condition has two solutions that both put
every point in front of both images (Longuet-Higgins 1986). The points count
as (nearly) coplanar when the 7th singular value of that system is within
``COPLANAR_RATIO`` of the 9th (the noise level) and a homography transfers
image 1 to image 2 at least twice as well as a rotation alone. A homography
then gives both starts (:func:`homography_candidates`), both are refined, the
better one (smaller ``v^T P v``) is the solution, the other is returned in
``.alternatives`` and named in ``.summary()``. A second solution that puts
points behind an image is dropped, and the summary says so.

Zero baseline. When a rotation alone transfers image 1 to image 2 within
``ROTATION_RATIO`` times the noise (``sqrt 2 sigma0`` per coordinate, from
the adjustment; exactly, for noise-free points) the perspective centres
coincide and the baseline direction is not determined:
:class:`~closerange.exceptions.DegenerateGeometryError`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from .._util.checks import points
from ..camera import Camera
from ..exceptions import DatumDefectError, DegenerateGeometryError, InputError
from ..lsq import Estimate, adjust, checked_options, deferred, in_problem
from ..rotation import angles_jacobian, cross, orthogonality, orthonormalize, to_angles
from .dlt import hartley_conditioning
from .minimal import five_point_essential, per_problem, ranked_distinct

__all__ = [
    "RelativeOrientation",
    "CoplanarityModel",
    "coplanarity",
    "essential_candidates",
    "homography_candidates",
    "relative_orientation",
]

NAMES = ("Bx", "By", "Bz", "a1", "a2", "a3", "b1", "b2", "b3", "c1", "c2", "c3")
#: five points determine the five degrees of freedom; eight and more use the linear start
MIN_POINTS = MINIMAL_POINTS = 5
LINEAR_POINTS = 8
#: below LINEAR_POINTS: 5-point solutions whose RMS Sampson distance is within START_RATIO
#: times the best (plus START_FLOOR f) are refined ...
START_RATIO = 10.0
START_FLOOR = 1e-6
#: ... and, with 6 or 7 points, a refined one within FIT_RATIO times the best (plus SAME_FIT f)
#: fits as well and is an alternative
FIT_RATIO = 2.0
SAME_FIT = 1e-9
#: (nearly) coplanar points: 7th <= COPLANAR_RATIO * 9th singular value of the
#: conditioned 8-point design matrix (noise level), or <= RANK_TOLERANCE * the 1st
COPLANAR_RATIO = 10.0
RANK_TOLERANCE = 1e-9
#: coplanar: besides, a homography transfers image 1 to image 2 this much better than a rotation
PLANE_RATIO = 0.5
#: pure rotation: a rotation transfers image 1 to image 2 within this factor of the noise
ROTATION_RATIO = 2.0
_PURE_ROTATION = ("the points are explained by a rotation alone{where}: the two perspective centres coincide "
                  "(zero baseline, pure rotation), so the baseline direction is not determined")
#: two refined solutions are the same when R and B / base agree to this; below 8 points, where two
#: real solutions of the 5-point system can be close (near a critical configuration), to SAME_MINIMAL
SAME_SOLUTION = 1e-6
SAME_MINIMAL = 1e-8
_W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class RelativeOrientation(Estimate):
    """Result of :func:`relative_orientation`. Arrays carry the batch dimensions ``(...)``.

    Fields
    ------
    R : (..., 3, 3)
        Rotation of the right image: right-image vectors -> model frame (the
        left image's frame).
    baseline : (..., 3)
        Perspective centre of the right image in the model frame, ``|baseline| = base``.
    sigma0 : (...,)
        A posteriori standard deviation of unit weight: with ``sigma=None``
        the estimated standard deviation of an image coordinate in mm,
        otherwise the ratio to the given ``sigma``.
    cov, cofactor : (..., 12, 12)
        ``sigma0^2 Q`` and ``Q`` of ``Bx By Bz a1 ... c3``; ``Q`` is the a
        priori covariance when ``sigma`` is given.
    residuals : (..., n)
        Sampson distances ``F_i / |dF_i / d(x1, y1, x2, y2)|`` in mm (signed).
    iterations, converged, termination
        From the engine.
    adjustment : closerange.lsq.Adjustment
        The engine's result for the solution.
    coplanar : (...,) bool
        Whether the points were found (nearly) coplanar (the homography start;
        always False below 8 points, which start from the 5-point solver).
    alternatives : list
        The other solutions that also put every point in front of both
        images, as ``(R, baseline)`` tuples, best first: the second solution
        of a (nearly) coplanar scene; with 5 points every other solution of
        the 5-point essential matrix; with 6 or 7 points those that fit the
        points about as well as the result. For a batch, nested lists with
        the batch shape (one list per problem).
    alternatives_sigma0 : list
        Their ``sigma0``, in the same layout.
    """

    R: np.ndarray
    baseline: np.ndarray
    coplanar: np.ndarray
    alternatives: list
    alternatives_sigma0: list

    def summary(self):
        """The engine's report plus angles, baseline and any alternative solution."""
        text = [self.adjustment.summary(), "", "  residuals: Sampson distance F / |dF/d(x1, y1, x2, y2)|, mm"]
        if np.ndim(self.sigma0) > 0:
            second = sum(1 for a in per_problem(self.alternatives, np.ndim(self.sigma0)) if a)
            many = int(np.count_nonzero(self.coplanar))
            text.append(f"  (nearly) coplanar points in {many} of {np.size(self.sigma0)} problems; "
                        f"{second} problems have other solutions in .alternatives")
            return "\n".join(text)
        std = np.sqrt(np.maximum(np.diagonal(self.cov), 0.0))
        text += [
            "  R (right -> model), phi omega kappa (deg)   " + _angles_text(self.R, self.cov),
            f"  baseline Bx By Bz (|B| = {np.linalg.norm(self.baseline):.6g})   "
            + "  ".join(f"{b:.6f} +- {s:.2g}" for b, s in zip(self.baseline, std[:3])),
        ]
        if self.alternatives and not self.coplanar:
            many = len(self.alternatives)
            if int(self.adjustment.redundancy) == 0:
                text += [f"  Five points, no redundancy: the 5-point essential matrix has {many} other solution(s)",
                         "  that also put every point in front of both images, in .alternatives (sigma0 undefined):"]
            else:
                text += [f"  {many} other solution(s) fit the points about as well (RMS Sampson distance within "
                         f"{FIT_RATIO:g} times",
                         "  this one's; points near a critical surface or a plane), in .alternatives (sigma0 "
                         + ", ".join(f"{s:.3g}" for s in self.alternatives_sigma0) + "):"]
            text += _alternatives_text(self.alternatives)
            text.append("  The points cannot tell them apart: add points (off the plane) or a third image.")
        elif self.alternatives:
            text += [
                "  The object points are (nearly) coplanar: the coplanarity condition has a second solution",
                "  that also puts every point in front of both images (Longuet-Higgins 1986); it is in",
                f"  .alternatives[0] (sigma0 {self.alternatives_sigma0[0]:.3g}, "
                f"this solution {float(self.sigma0):.3g}):",
            ] + _alternatives_text(self.alternatives) + [
                "  The two images alone cannot tell them apart: add points off the plane or a third image.",
            ]
        elif self.coplanar:
            text.append("  The object points are (nearly) coplanar; the second solution of the coplanarity "
                        "condition puts points behind an image, so this solution is unique.")
        return "\n".join(text)


def _alternatives_text(alternatives):
    return [line for R, B in alternatives for line in (
        "    phi omega kappa (deg)   " + "  ".join(f"{a:.6f}" for a in to_angles(R, degrees=True)),
        "    baseline Bx By Bz       " + "  ".join(f"{b:.6f}" for b in B))]


def _angles_text(R, cov):
    angles = to_angles(R, degrees=True)
    try:
        J = angles_jacobian(R)
        std = np.degrees(np.sqrt(np.maximum(np.diagonal(J @ cov[3:, 3:] @ J.T), 0.0)))
    except np.linalg.LinAlgError:  # gimbal lock: angles not differentiable
        std = np.full(3, np.nan)
    return "  ".join(f"{a:.6f} +- {s:.2g}" for a, s in zip(angles, std))


def coplanarity(baseline, R, v1, v2):
    """Coplanarity condition (eq. 7) and its derivatives (eq. 10, corrected).

    ``baseline`` (..., 3), ``R`` (..., 3, 3), image vectors ``v1``, ``v2``
    (..., n, 3). Returns ``F`` (..., n), ``dF/dB`` (..., n, 3), ``dF/d(a1 ...
    c3)`` (..., n, 9), ``dF/dv1`` and ``dF/dv2`` (..., n, 3).
    """
    B = baseline[..., None, :]
    X2 = np.einsum("...ij,...nj->...ni", R, v2)
    d_B = cross(v1, X2)
    F = (B * d_B).sum(axis=-1)
    B_x_X1 = cross(B, v1)  # dF/dX2
    d_R = (B_x_X1[..., :, None] * v2[..., None, :]).reshape(F.shape + (9,))
    return F, d_B, d_R, cross(X2, B), np.einsum("...ji,...nj->...ni", R, B_x_X1)


class CoplanarityModel:
    """Observation equations (eqs. 7, 9, 10) and conditions (eqs. 11, 12) for the engine.

    Unknowns ``x = (Bx, By, Bz, a1 ... c3)`` (..., 12); one observation per
    point, ``F = 0``, with the weight ``1 / (sigma^2 |dF/d(x1, y1, x2, y2)|^2)``.
    ``v1``, ``v2`` (..., n, 3) image vectors; ``J1``, ``J2`` (..., n, 2, 2)
    the derivative of the corrected reduced coordinates by the measured ones
    (None without distortion); ``sigma`` (..., n); ``base`` (...,).
    """

    title = "dependent relative orientation: coplanarity with 9 rotation elements (Lu Jue eqs. 7-12)"
    names = NAMES

    def __init__(self, v1, v2, J1, J2, sigma, base):
        self.v1, self.v2, self.J1, self.J2, self.sigma, self.base = v1, v2, J1, J2, sigma, base

    def observation_gradient(self, x):
        """``dF / d(x1, y1, x2, y2)`` (..., n, 4) at ``x``."""
        return self._evaluate(x)[1]

    def _evaluate(self, x):
        x = np.asarray(x, dtype=float)
        R = x[..., 3:].reshape(x.shape[:-1] + (3, 3))
        F, d_B, d_R, d_v1, d_v2 = coplanarity(x[..., :3], R, self.v1, self.v2)
        g1, g2 = d_v1[..., :2], d_v2[..., :2]
        if self.J1 is not None:
            g1 = np.einsum("...nk,...nkl->...nl", g1, self.J1)
        if self.J2 is not None:
            g2 = np.einsum("...nk,...nkl->...nl", g2, self.J2)
        return F, np.concatenate([g1, g2], axis=-1), np.concatenate([d_B, d_R], axis=-1)

    def linearize(self, x):
        F, g, A = self._evaluate(x)
        g2 = np.maximum((g * g).sum(axis=-1), np.finfo(float).tiny)
        return -F, A, 1.0 / (self.sigma**2 * g2)

    def conditions(self, x):
        x = np.asarray(x, dtype=float)
        B = x[..., :3]
        W_R, C_R = orthogonality(x[..., 3:].reshape(x.shape[:-1] + (3, 3)))
        W = np.concatenate([((B * B).sum(axis=-1) - self.base**2)[..., None], W_R], axis=-1)
        C = np.zeros(x.shape[:-1] + (7, 12))
        C[..., 0, :3] = 2.0 * B
        C[..., 1:, 3:] = C_R
        return W, C


# ---------------------------------------------------------------- closed-form starts


def _conditioned(v):
    """Homogeneous conditioned points ``m = T (p, 1)`` of ``p = v_xy / v_z`` (:func:`.dlt.hartley_conditioning`)."""
    m, T = hartley_conditioning(v[..., :2] / v[..., 2:])
    return np.concatenate([m, np.ones(m.shape[:-1] + (1,))], axis=-1), T


def _null_vector(A):
    """Right singular vector of the smallest singular value and all nine singular values."""
    missing = 9 - A.shape[-2]
    if missing > 0:  # fewer rows than unknowns: zero rows add the null space explicitly
        A = np.concatenate([A, np.zeros(A.shape[:-2] + (missing, 9))], axis=-2)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    return Vt[..., -1, :].reshape(A.shape[:-2] + (3, 3)), sv


def _essential(v1, v2):
    """Normalised 8-point essential matrix: candidates (R, B) and the design singular values."""
    m1, T1 = _conditioned(v1)
    m2, T2 = _conditioned(v2)
    # v1^T E v2 = 0 with E = [B]x R (from F = -v1^T [B]x R v2); row i: kron(m1_i, m2_i)
    E_hat, sv = _null_vector((m1[..., :, None] * m2[..., None, :]).reshape(m1.shape[:-1] + (9,)))
    E = np.swapaxes(T1, -1, -2) @ E_hat @ T2  # the scale of each v drops out of the condition
    return _decompose(E) + (sv,)


def _decompose(E):
    """The four (R, unit B) of essential matrices ``E ~ [B]x R`` (..., 3, 3): (..., 4, 3, 3), (..., 4, 3)."""
    U, _, Vt = np.linalg.svd(E)
    U = U * np.sign(np.linalg.det(U))[..., None, None]
    Vt = Vt * np.sign(np.linalg.det(Vt))[..., None, None]
    Ra, Rb = U @ _W @ Vt, U @ _W.T @ Vt
    t = U[..., :, 2]
    return np.stack([Ra, Ra, Rb, Rb], axis=-3), np.stack([t, -t, t, -t], axis=-2)


def essential_candidates(v1, v2):
    """The four relative orientations of the normalised linear 8-point essential matrix.

    Parameters
    ----------
    v1, v2 : array_like, shape (..., n, 3)
        Image vectors ``(x - x0, y - y0, -f)`` of the same points in the left
        and right image (:meth:`closerange.Camera.image_vectors`), ``n >= 8``.

    Returns
    -------
    R : ndarray, shape (..., 4, 3, 3)
        Candidate rotations right image -> model frame.
    baseline : ndarray, shape (..., 4, 3)
        Candidate baselines, unit length.

    Notes
    -----
    Hartley conditioning is applied to ``v_xy / v_z`` and undone; the
    essential matrix ``E ~ [B]x R`` (so that ``v1^T E v2 = -F``, eq. 7) is
    projected to two equal singular values and split into ``R = U W V^T`` or
    ``U W^T V^T`` and ``B = +-u3``. One candidate puts the points in front of
    both images (:func:`relative_orientation` picks it). For coplanar object
    points the linear system has three null vectors and the candidates are
    meaningless: use :func:`homography_candidates`.

    References
    ----------
    Longuet-Higgins (1981), Nature 293; Hartley (1997), IEEE PAMI 19(6).

    Examples
    --------
    >>> from closerange import Camera
    >>> from closerange.rotation import from_angles
    >>> cam, R = Camera(50.0), from_angles(20, 10, -30, degrees=True)
    >>> X = np.random.default_rng(0).uniform([-4, -4, -12], [4, 4, -8], (9, 3))
    >>> v1 = cam.image_vectors(cam.project(np.eye(3), np.zeros(3), X))
    >>> v2 = cam.image_vectors(cam.project(R, [1.0, 0, 0], X))
    >>> Rs, Bs = essential_candidates(v1, v2)
    >>> Rs.shape, bool(np.min(np.abs(Rs - R).max(axis=(1, 2))) < 1e-9)
    ((4, 3, 3), True)
    """
    return _essential(np.asarray(v1, dtype=float), np.asarray(v2, dtype=float))[:2]


def _homography(v1, v2):
    """DLT homography ``v2 ~ H v1`` (conditioned), scaled to middle singular value 1, v2 . H v1 > 0."""
    m1, T1 = _conditioned(v1)
    m2, T2 = _conditioned(v2)
    z = np.zeros_like(m1)
    rows = np.stack(
        [np.concatenate([z, -m2[..., 2:] * m1, m2[..., 1:2] * m1], axis=-1),
         np.concatenate([m2[..., 2:] * m1, z, -m2[..., :1] * m1], axis=-1)],
        axis=-2,
    )  # m2 x (H m1) = 0, two rows per point
    H_hat, _ = _null_vector(rows.reshape(m1.shape[:-2] + (-1, 9)))
    H = np.linalg.solve(T2, H_hat @ T1)
    H = H / np.linalg.svd(H, compute_uv=False)[..., 1, None, None]
    sign = np.sign(np.einsum("...ni,...ij,...nj->...", v2, H, v1))
    return H * np.where(sign == 0, 1.0, sign)[..., None, None]


def homography_candidates(v1, v2):
    """The four relative orientations of a homography, for (nearly) coplanar object points.

    A plane ``N^T Y1 = d`` seen from both images gives ``Y2 = (R' + T N^T / d) Y1``
    for the camera-frame coordinates ``Y``, so ``v2 ~ H v1``; the homography
    is estimated by the conditioned linear DLT and decomposed by the SVD
    method of Ma et al. (2004, section 5.3.3) into four ``(R', T, N)``; in
    the conventions here ``R = R'^T`` and ``B = -R T`` (normalised).

    Parameters
    ----------
    v1, v2 : array_like, shape (..., n, 3)
        Image vectors of the same points in the left and right image, ``n >= 4``.

    Returns
    -------
    R : ndarray, shape (..., 4, 3, 3)
    baseline : ndarray, shape (..., 4, 3)
        Unit length (zero for a pure rotation, where the baseline is not defined).

    Notes
    -----
    Two candidates are the mirror images of the other two (``B -> -B``, ``N ->
    -N``) and put the points behind the images; the other two are the two
    solutions of Longuet-Higgins (1986), in general both with every point in
    front of both images.

    References
    ----------
    Ma, Soatto, Kosecka, Sastry (2004), An Invitation to 3-D Vision, Springer,
    section 5.3.3; Longuet-Higgins (1986), Proc. R. Soc. Lond. B 227.

    Examples
    --------
    >>> from closerange import Camera
    >>> from closerange.rotation import from_angles
    >>> cam, R = Camera(50.0), from_angles(20, 10, -30, degrees=True)
    >>> X = np.c_[np.random.default_rng(0).uniform(-4, 4, (6, 2)), np.full(6, -10.0)]
    >>> v1 = cam.image_vectors(cam.project(np.eye(3), np.zeros(3), X))
    >>> v2 = cam.image_vectors(cam.project(R, [1.0, 0, 0], X))
    >>> Rs, Bs = homography_candidates(v1, v2)
    >>> bool(np.min(np.abs(Rs - R).max(axis=(1, 2)) + np.abs(Bs - [1, 0, 0]).max(axis=1)) < 1e-9)
    True
    """
    return _homography_poses(_homography(np.asarray(v1, dtype=float), np.asarray(v2, dtype=float)))


def _homography_poses(H):
    """The four (R, unit B) of homographies H (..., 3, 3) scaled as :func:`_homography` scales them."""
    _, S, Vt = np.linalg.svd(H)  # H^T H = V diag(s1^2, 1, s3^2) V^T
    s1, s3 = S[..., 0] ** 2, S[..., 2] ** 2
    a = np.sqrt(np.maximum(1.0 - s3, 0.0))[..., None]
    b = np.sqrt(np.maximum(s1 - 1.0, 0.0))[..., None]
    den = np.sqrt(np.maximum(s1 - s3, np.finfo(float).tiny))[..., None]
    v_1, v_2, v_3 = Vt[..., 0, :], Vt[..., 1, :], Vt[..., 2, :]
    Rs, Ts = [], []
    for u in ((a * v_1 + b * v_3) / den, (a * v_1 - b * v_3) / den):
        Hv, Hu = np.einsum("...ij,...j->...i", H, v_2), np.einsum("...ij,...j->...i", H, u)
        U = np.stack([v_2, u, cross(v_2, u)], axis=-1)
        Wm = np.stack([Hv, Hu, cross(Hv, Hu)], axis=-1)
        R_right_from_left = Wm @ np.swapaxes(U, -1, -2)
        T = np.einsum("...ij,...j->...i", H - R_right_from_left, cross(v_2, u))
        R = orthonormalize(np.swapaxes(R_right_from_left, -1, -2), strict=False)
        B = -np.einsum("...ij,...j->...i", R, T)
        B = B / np.maximum(np.linalg.norm(B, axis=-1), np.finfo(float).tiny)[..., None]
        Rs += [R, R]
        Ts += [B, -B]
    return np.stack(Rs, axis=-3), np.stack(Ts, axis=-2)


def _in_front(R, baseline, v1, v2):
    """Triangulate (closest points of the two rays) and test image-space depth ``u_z < 0`` in both images.

    The point on ray 1 is ``lambda1 v1`` with image-1 depth ``lambda1 v1_z``;
    on ray 2 it is ``B + lambda2 R v2`` with image-2 depth ``lambda2 v2_z``.
    ``lambda = numerator / det`` with ``det = |v1 x R v2|^2 >= 0``, so the
    numerators carry the signs. Returns a boolean array (..., n).
    """
    X2 = np.einsum("...ij,...nj->...ni", R, v2)
    B = baseline[..., None, :]
    a, b, c = (v1 * v1).sum(-1), (v1 * X2).sum(-1), (X2 * X2).sum(-1)
    d, e = (v1 * B).sum(-1), (X2 * B).sum(-1)
    return ((d * c - b * e) * v1[..., 2] < 0) & ((b * d - a * e) * v2[..., 2] < 0)


def _transfer(M, v1, v2):
    """Residuals (..., n, 2) in mm of image-2 coordinates transferred from image 1 by ``v2 ~ M v1``."""
    w = np.einsum("...ij,...nj->...ni", M, v1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = v2[..., 2:] * w[..., :2] / w[..., 2:] - v2[..., :2]
    return np.where(w[..., 2:] < 0, r, np.inf)  # behind image 2: no transfer


def _rms(r, sigma, parameters):
    """RMS per coordinate of residuals (..., n, 2) divided by ``sigma`` (..., n), ``parameters`` estimated."""
    r = r / np.asarray(sigma)[..., None]
    return np.sqrt((r * r).sum(axis=(-2, -1)) / (2 * r.shape[-2] - parameters))


# ---------------------------------------------------------------- the public function


def relative_orientation(xy1, xy2, camera1, camera2=None, base=1.0, sigma=None, options=None):
    """Dependent relative orientation of an image pair, without approximate values.

    The closed-form start (8-point essential matrix, or a homography for
    (nearly) coplanar points; below 8 points the 5-point essential matrix)
    feeds the paper's adjustment with conditions: unknowns ``Bx By Bz a1 ...
    c3``, one coplanarity condition per point, seven conditions, redundancy
    ``n - 5``.

    Parameters
    ----------
    xy1, xy2 : array_like, shape (..., n, 2)
        Measured image coordinates (mm, x right, y up) of the same ``n >= 5``
        points in the left and right image.
    camera1 : closerange.Camera
        Interior orientation of the left image; one camera per problem when
        its parameters are arrays (``camera1.shape`` broadcasts to the batch).
    camera2 : closerange.Camera, optional
        Of the right image; defaults to ``camera1``.
    base : float or array_like (...,)
        ``|B|``, the length of the baseline, fixing the model scale (default 1).
    sigma : None, float or array_like (..., n)
        Standard deviation of the image coordinates (mm), per point or for
        all; None means 1 mm, so ``sigma0`` estimates it.
    options : closerange.lsq.Options, optional
        Iteration control of the engine.

    Returns
    -------
    RelativeOrientation
        ``R`` (..., 3, 3) right image -> model frame, ``baseline`` (..., 3),
        ``sigma0``, ``cov``/``cofactor`` (..., 12, 12), ``residuals`` (..., n)
        (Sampson distances, mm), ``iterations``, ``converged``,
        ``termination``, ``adjustment``, ``coplanar``, ``alternatives``,
        ``alternatives_sigma0``, ``summary()``.

    Raises
    ------
    InputError
        Wrong shapes, NaN or infinite values, fewer than 5 points, a point
        pair given twice, ``base`` or ``sigma`` not positive, wrong types
        (naming the point and, in a batch, the problem).
    DegenerateGeometryError
        Collinear image points; points explained by a rotation alone (zero
        baseline); no solution with every point in front of both images.
    DatumDefectError
        If the normal equations are singular (points on a critical surface).

    Notes
    -----
    Coplanar points are detected (homography start) from 8 points on; below
    8 the 5-point solver, which holds for planes too, gives both solutions
    of a plane (in ``.alternatives``). With 5 points ``sigma0`` is undefined
    (NaN) and every solution in front is returned. The model frame is the
    left image's frame; in front of an image means image-space depth ``u_z <
    0``.

    References
    ----------
    Lu Jue, section 3.1, eqs. 7 and 9-12 (coplanarity, corrected eq. 10,
    conditions); Hartley (1997), IEEE PAMI 19(6) (normalised 8-point);
    Longuet-Higgins (1986), Proc. R. Soc. Lond. B 227 (two solutions for a plane);
    Nister (2004), IEEE PAMI 26(6), and Stewenius, Engels, Nister (2006),
    ISPRS J. 60(4) (the 5-point essential matrix).

    Examples
    --------
    >>> from closerange import Camera
    >>> from closerange.rotation import from_angles, to_angles
    >>> cam = Camera(50.0)
    >>> X = np.random.default_rng(1).uniform([-5, -5, -20], [5, 5, -10], size=(12, 3))
    >>> R, B = from_angles(-30, 10, 20, degrees=True), np.array([6.0, 1.0, -2.0])
    >>> xy1 = cam.project(np.eye(3), np.zeros(3), X)
    >>> ro = relative_orientation(xy1, cam.project(R, B, X), cam, base=np.linalg.norm(B))
    >>> to_angles(ro.R, degrees=True).round(6).tolist(), ro.baseline.round(6).tolist()
    ([-30.0, 10.0, 20.0], [6.0, 1.0, -2.0])
    >>> int(ro.adjustment.redundancy), ro.alternatives
    (7, [])
    """
    camera2 = camera1 if camera2 is None else camera2
    xy1, xy2, base, sigma, options = _validate(xy1, xy2, camera1, camera2, base, sigma, options)
    batch, n = xy1.shape[:-2], xy1.shape[-2]
    P = int(np.prod(batch, dtype=int))
    v1, v2 = camera1.image_vectors(xy1), camera2.image_vectors(xy2)
    _check_spread(v1, v2, batch)
    f2 = np.broadcast_to(camera2.f, batch)  # the right image's principal distance, per problem
    r_rotation = _rotation_transfer(v1, v2, f2, batch)
    if n >= LINEAR_POINTS:  # one start per problem, two for coplanar points
        coplanar, R0, B0 = _starts(v1, v2, r_rotation)
        active = np.stack([np.ones(batch, dtype=bool), coplanar], axis=-1)
    else:  # every promising solution of the 5-point essential matrix
        R0, B0, active = _minimal_starts(v1, v2, f2[..., None])
        coplanar = np.zeros(batch, dtype=bool)

    # refine every start in one call of the engine
    starts = np.flatnonzero(active.reshape(-1))
    problem = starts // active.shape[-1]
    J1, J2 = (None if c.distortion is None else c.correction_jacobian(xy) for c, xy in ((camera1, xy1), (camera2, xy2)))
    sigma_n = np.broadcast_to(sigma, batch + (n,))
    take = (lambda a: None if a is None else a.reshape((P,) + a.shape[len(batch):])[problem])
    every = CoplanarityModel(take(v1), take(v2), take(J1), take(J2), take(sigma_n), take(base))
    adj, front = _refine(every, R0.reshape(-1, 3, 3)[starts], B0.reshape(-1, 3)[starts] * take(base)[:, None], options)
    rms, f2 = _rms_fit(adj, problem, sigma_n), take(f2)
    exact, usable, chosen = _best(adj, front, starts, problem, active.shape, rms, f2, _rms(r_rotation, sigma, 3), batch)
    alternatives, alternatives_sigma0 = _alternatives(adj, problem, chosen, exact, usable, rms, f2, take(base), batch)
    chosen_adj = _take(adj, chosen, batch)
    return RelativeOrientation(
        R=chosen_adj.x[..., 3:].reshape(batch + (3, 3)), baseline=chosen_adj.x[..., :3],
        sigma0=chosen_adj.sigma0, cov=chosen_adj.cov, cofactor=chosen_adj.cofactor,
        residuals=chosen_adj.residuals * np.sqrt(chosen_adj.weights) * sigma_n,
        iterations=chosen_adj.iterations, converged=chosen_adj.converged,
        termination=deferred(lambda: chosen_adj.termination), adjustment=chosen_adj, coplanar=coplanar,
        alternatives=alternatives, alternatives_sigma0=alternatives_sigma0,
    )


def _check_spread(v1, v2, batch):
    """A DegenerateGeometryError for the first problem whose left or right image points are collinear."""
    for name, v in (("xy1", v1), ("xy2", v2)):
        centred = v[..., :2] - v[..., :2].mean(axis=-2)[..., None, :]
        sv = np.linalg.svd(centred, compute_uv=False)
        _raise_first(sv[..., 1] <= RANK_TOLERANCE * sv[..., 0], batch, DegenerateGeometryError,
                     lambda where: f"the points of {name} are collinear{where}: relative orientation "
                     "needs points spread over the image")


def _rms_fit(adj, problem, sigma_n):
    """RMS Sampson distance (mm) of every refined start (k,) over its problem's points."""
    P, n = int(np.prod(sigma_n.shape[:-1], dtype=int)), sigma_n.shape[-1]
    r = adj.residuals * np.sqrt(adj.weights) * sigma_n.reshape(P, n)[problem]
    return np.sqrt((r * r).mean(axis=-1))


def _best(adj, front, starts, problem, slots, rms, f2, rotation_rms, batch):
    """The solution of each problem: every point in front, converged (or exact), smallest ``v^T P v``.

    With five points a solution that fits exactly counts even where the engine met singular normal equations
    (two solutions of the 5-point system about to merge, near a critical configuration). ``slots`` (..., K):
    the batch and the starts per problem; ``rms`` and ``f2`` (k,) of the starts (:func:`_rms_fit`, the right
    image's principal distance); ``rotation_rms`` (...,) of a rotation alone (:func:`_rotation_transfer`).
    Returns ``exact`` and ``usable`` (k,) of the refined starts and the index of the chosen one of each problem
    (P,); raises where a problem has none, or where a rotation alone explains the points.
    """
    P, K = int(np.prod(slots[:-1], dtype=int)), slots[-1]
    exact = (rms <= SAME_FIT * f2) & (adj.residuals.shape[-1] == MINIMAL_POINTS)
    accepted = ~adj.singular | exact
    dead = np.bincount(problem, weights=accepted, minlength=P) == 0
    _raise_first(dead.reshape(batch), batch, DatumDefectError,
                 lambda where: f"relative orientation{where}: the normal equations are singular "
                 "(the points do not determine the orientation)")
    slot = np.full(K * P, -1)
    slot[starts] = np.arange(len(starts))
    slot = slot.reshape(P, K)
    usable = front.all(axis=-1) & np.isfinite(adj.x).all(axis=-1) & accepted
    valid = np.where(slot >= 0, usable[slot], False)
    rank = np.where(adj.converged, 0, np.where(exact, 1, 2))
    vtpv = np.where((slot >= 0) & np.isfinite(adj.vtpv[slot]), adj.vtpv[slot], np.inf)
    best = np.lexsort((vtpv, np.where(valid, rank[slot], 3)), axis=-1)[:, 0]
    rows = np.arange(P)
    # a rotation alone transfers image 1 to image 2 within the noise (sqrt 2 sigma0 per coordinate)
    pure = rotation_rms.reshape(P) <= ROTATION_RATIO * np.sqrt(2.0) * adj.sigma0[slot[rows, best]]
    _raise_first(pure.reshape(batch), batch, DegenerateGeometryError, lambda where: _PURE_ROTATION.format(where=where))
    if not valid[rows, best].all():
        p = int(np.flatnonzero(~valid[rows, best])[0])
        k = max((k for k in slot[p] if k >= 0), key=lambda k: front[k].sum())
        raise DegenerateGeometryError(
            f"no solution puts every point in front of both images{in_problem(p, batch)}: point(s) "
            f"{', '.join(map(str, np.flatnonzero(~front[k])[:10]))} are behind an image with the best one "
            "(mismatched points, or points from both sides of the baseline)"
        )
    return exact, usable, slot[rows, best]


def _alternatives(adj, problem, chosen, exact, usable, rms, f2, base, batch):
    """The other solutions of each problem as lists ``[(R, baseline)]`` and their sigma0, batch-shaped: the
    second of coplanar points; with 5 points every one; with 6 or 7 those that fit the points as well as the
    best (as for coplanar or critical points); each distinct one once, by rank and ``v^T P v``."""
    P, n = len(chosen), adj.residuals.shape[-1]
    rank = np.where(adj.converged, 0, np.where(exact, 1, 2))
    second = usable & (adj.converged | exact)
    if LINEAR_POINTS > n > MINIMAL_POINTS:
        second &= rms <= FIT_RATIO * rms[chosen][problem] + SAME_FIT * f2
    same = SAME_SOLUTION if n >= LINEAR_POINTS else SAME_MINIMAL
    tolerance = same * np.concatenate([np.repeat(base[:, None], 3, axis=1), np.ones((len(problem), 9))], axis=1)
    ranked = ranked_distinct(adj.x, problem, P, second, (rank, adj.vtpv), tolerance)
    alternatives = np.empty(P, dtype=object)
    alternatives_sigma0 = np.empty(P, dtype=object)
    for p in range(P):  # at most nine entries per problem
        others = [k for k in ranked[p] if k >= 0 and k != chosen[p]]
        alternatives[p] = [(adj.x[k, 3:].reshape(3, 3), adj.x[k, :3]) for k in others]
        alternatives_sigma0[p] = [float(adj.sigma0[k]) for k in others]
    if not batch:
        return alternatives[0], alternatives_sigma0[0]
    return alternatives.reshape(batch).tolist(), alternatives_sigma0.reshape(batch).tolist()


def _rotation_transfer(v1, v2, f2, batch):
    """Image-2 transfer residuals (..., n, 2) of the best rotation alone (for the pure-rotation
    test); an exact transfer (noise-free zero baseline) is a DegenerateGeometryError."""
    rotation_only = orthonormalize(np.einsum("...ni,...nj->...ij", _unit(v1), _unit(v2)), strict=False)
    r_rotation = _transfer(np.swapaxes(rotation_only, -1, -2), v1, v2)
    _raise_first(_rms(r_rotation, 1.0, 3) <= RANK_TOLERANCE * f2, batch, DegenerateGeometryError,
                 lambda where: _PURE_ROTATION.format(where=where))
    return r_rotation


def _minimal_starts(v1, v2, f2):
    """Starts from the 5-point essential matrices (:func:`.minimal.five_point_essential`), for
    fewer than ``LINEAR_POINTS`` points; ten slots per problem.

    Each real solution is split into its four orientations, and the one with the most points in
    front is kept. With 5 points every solution with every point in front is a start; with more,
    those among them whose RMS Sampson distance over all points is within ``START_RATIO`` times
    the best (plus ``START_FLOOR f``); where none has every point in front, the one with the most.
    Returns ``R`` (..., 10, 3, 3), unit ``B`` (..., 10, 3) and which slots are starts (..., 10).
    """
    E, real = five_point_essential(v1, v2)
    R4, B4 = _decompose(np.where(real[..., None, None], E, np.eye(3)))
    front = _in_front(R4, B4, v1[..., None, None, :, :], v2[..., None, None, :, :])  # (..., 10, 4, n)
    count = np.where(real[..., None], front.sum(axis=-1), -1)
    pick = np.argmax(count, axis=-1)[..., None]  # (..., 10, 1)
    R = np.take_along_axis(R4, pick[..., None, None], axis=-3)[..., 0, :, :]
    B = np.take_along_axis(B4, pick[..., None], axis=-2)[..., 0, :]
    count = np.take_along_axis(count, pick, axis=-1)[..., 0]
    everywhere = count == v1.shape[-2]
    F, _, _, d_v1, d_v2 = coplanarity(B, R, v1[..., None, :, :], v2[..., None, :, :])
    g2 = (d_v1[..., :2] ** 2).sum(-1) + (d_v2[..., :2] ** 2).sum(-1)
    rms = np.sqrt(np.mean(F * F / np.maximum(g2, np.finfo(float).tiny), axis=-1))
    rms = np.where(real, rms, np.inf)
    if v1.shape[-2] == MINIMAL_POINTS:
        start = everywhere
    else:
        best = np.min(np.where(everywhere, rms, np.inf), axis=-1, keepdims=True)
        start = everywhere & (rms <= START_RATIO * best + START_FLOOR * f2)
    most = (np.arange(count.shape[-1]) == np.argmax(count, axis=-1)[..., None]) & real
    start = np.where(start.any(axis=-1, keepdims=True), start, most)
    return R, B, start


def _starts(v1, v2, r_rotation):
    """Closed-form starts of ``LINEAR_POINTS`` or more points, two slots per problem: the 8-point
    candidate with the most points in front (second slot unused), or for coplanar points the two
    best homography candidates; ``r_rotation`` from :func:`_rotation_transfer`. Returns
    ``coplanar`` (...,), ``R`` (..., 2, 3, 3), unit ``B`` (..., 2, 3).
    """
    R_e, B_e, sv = _essential(v1, v2)
    rms_rotation = _rms(r_rotation, 1.0, 3)
    H = _homography(v1, v2)
    rms_homography = _rms(_transfer(H, v1, v2), 1.0, 8)
    null_space_3 = (sv[..., 6] <= COPLANAR_RATIO * sv[..., 8]) | (sv[..., 6] <= RANK_TOLERANCE * sv[..., 0])
    coplanar = null_space_3 & (rms_homography <= PLANE_RATIO * rms_rotation)
    vv = (v1[..., None, :, :], v2[..., None, :, :])
    rank_e = np.argsort(-_in_front(R_e, B_e, *vv).sum(axis=-1), axis=-1, kind="stable")[..., :1]
    R_h = np.broadcast_to(np.eye(3), R_e.shape[:-3] + (2, 3, 3)).copy()
    B_h = np.zeros(R_e.shape[:-3] + (2, 3))
    if coplanar.any():  # the two homography poses with the most points in front, where they are used
        R4, B4 = _homography_poses(H[coplanar])
        front = _in_front(R4, B4, v1[coplanar][..., None, :, :], v2[coplanar][..., None, :, :]).sum(axis=-1)
        rank_h = np.argsort(-front, axis=-1, kind="stable")[..., :2]
        R_h[coplanar] = np.take_along_axis(R4, rank_h[..., None, None], -3)
        B_h[coplanar] = np.take_along_axis(B4, rank_h[..., None], -2)
    c = coplanar[..., None]
    R = np.where(c[..., None, None], R_h, np.take_along_axis(R_e, rank_e[..., None, None], -3))
    B = np.where(c[..., None], B_h, np.take_along_axis(B_e, rank_e[..., None], -2))
    return coplanar, R, B


def _refine(every, R0, B0, options):
    """The engine on all starts ``R0`` (k, 3, 3), ``B0`` (k, 3) at once, ``every`` the observation equations
    of those starts. Returns the result and which points each solution puts in front of both images (k, n).
    Singular normal equations stop a start without an error (``adj.singular``).
    """
    x0 = np.concatenate([B0, R0.reshape(-1, 9)], axis=-1)
    adj = adjust(every, x0, options, raise_singular=False)
    return adj, _in_front(adj.x[:, 3:].reshape(-1, 3, 3), adj.x[:, :3], every.v1, every.v2)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1)[..., None]


def _take(adj, index, batch):
    """The engine's result for the starts ``index`` (one per problem), shaped to ``batch``."""
    def pick(a):
        a = a[index]
        return a.reshape(batch + a.shape[1:]) if batch else a[0]
    arrays = {f.name: getattr(adj, f.name) for f in fields(adj)}
    return replace(adj, **{name: pick(a) for name, a in arrays.items()
                           if isinstance(a, np.ndarray) and a.shape[:1] == (len(adj.x),)})


def _raise_first(bad, batch, error, message):
    """Raise ``error(message(where))`` for the first problem where ``bad`` (batch-shaped) holds."""
    bad = np.asarray(bad)
    if bad.any():
        raise error(message(in_problem(int(np.flatnonzero(bad)[0]), batch)))


def _validate(xy1, xy2, camera1, camera2, base, sigma, options):
    for name, camera in (("camera1", camera1), ("camera2", camera2)):
        if not isinstance(camera, Camera):
            raise InputError(f"{name} must be a closerange.Camera, got {type(camera).__name__}")
    xy1, xy2 = points(xy1, "xy1", 2), points(xy2, "xy2", 2)
    if xy1.shape != xy2.shape:
        raise InputError(f"xy1 and xy2 must have the same shape, got {xy1.shape} and {xy2.shape}")
    batch, n = xy1.shape[:-2], xy1.shape[-2]
    if n < MIN_POINTS:
        raise InputError(f"relative orientation needs at least {MIN_POINTS} points in xy1 and xy2, got {n}")
    for name, camera in (("camera1", camera1), ("camera2", camera2)):
        try:
            fits = np.broadcast_shapes(camera.shape, batch) == batch
        except ValueError:
            fits = False
        if not fits:
            raise InputError(f"{name} holds cameras of batch shape {camera.shape}, which does not broadcast to "
                             f"the batch {batch} of xy1 and xy2")
    pairs = np.concatenate([xy1, xy2], axis=-1)
    order = np.lexsort(np.moveaxis(pairs, -1, 0)[::-1], axis=-1)
    ordered = np.take_along_axis(pairs, order[..., None], axis=-2)
    same = (ordered[..., 1:, :] == ordered[..., :-1, :]).all(axis=-1)
    if same.any():
        flat = int(np.flatnonzero(same)[0])
        p, k = divmod(flat, n - 1)
        i, j = sorted(order.reshape(-1, n)[p, k:k + 2])
        raise InputError(f"points {i} and {j} are the same point pair (equal xy1 and xy2){in_problem(p, batch)}: "
                         "give each point once")
    try:
        base = np.asarray(base, dtype=float)
        base = np.broadcast_to(base, batch).copy() if base.ndim <= len(batch) else None
    except (TypeError, ValueError):
        base = None
    if base is None or not (np.isfinite(base) & (base > 0)).all():
        raise InputError(f"base must be a positive finite number (or one per problem), got {_short(base)}")
    if sigma is None:
        sigma = np.ones(())
    else:
        try:
            sigma = np.broadcast_to(np.asarray(sigma, dtype=float), batch + (n,))
        except (TypeError, ValueError):
            raise InputError(f"sigma must be None, a number or one per point (..., {n}), "
                             f"got shape {np.shape(sigma)}") from None
        bad = ~(np.isfinite(sigma) & (sigma > 0))
        if bad.any():
            flat = int(np.flatnonzero(bad)[0])
            raise InputError(f"sigma must be positive and finite, point {flat % n}{in_problem(flat // n, batch)} "
                             f"has {sigma.reshape(-1)[flat]!r}")
    return xy1, xy2, base, sigma, checked_options(options)


def _short(value):
    return "an invalid value" if value is None else np.array2string(np.asarray(value), threshold=5)
