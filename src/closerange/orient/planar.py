"""Interior orientation in closed form from views of a plane (Zhang 2000; Sturm and Maybank 1999).

A plane's image is a homography ``H`` (3 x 3) from plane coordinates
``(s, t)`` (the plane's own orthonormal frame ``X = X0 + s e1 + t e2``) to
image coordinates. In closerange's frame (DESIGN.md: x right, y up, the
camera looking along -z) ``(x, y, 1) ~ K R^T (X - C)`` with ``K = [[-f, 0,
x0], [0, -f, y0], [0, 0, 1]]``, so ``H ~ K [R^T e1, R^T e2, R^T (X0 - C)]``.
The first two columns are orthonormal after ``K^-1``: with the image of the
absolute conic ``w = K^-T K^-1 ~ [[1, 0, -x0], [0, 1, -y0], [-x0, -y0, f^2 +
x0^2 + y0^2]]`` (square pixels, no shear) each view gives Zhang's two linear
equations (2000, eqs. 3-4 and 8)::

    h1^T w h2 = 0,   h1^T w h1 - h2^T w h2 = 0

in the four unknowns ``b = (w11, w13, w23, w33)``: three views or more
determine ``f, x0, y0`` (the null vector of the stacked equations, by SVD,
eq. 9 with ``B12 = 0, B11 = B22``); ``x0 = -w13 / w11``, ``y0 = -w23 /
w11``, ``f^2 = w33 / w11 - x0^2 - y0^2``. Where the views leave the
principal point undetermined (fewer than 3 views, parallel planes, or a
solution off the image: Sturm and Maybank's singular configurations) it is
held at the nominal one and ``f`` alone is estimated from the same equations
in ``(w11, w33)`` (Sturm and Maybank 1999, sec. 5: one view suffices). Each
view's rotation and centre then follow from ``K^-1 H`` (Zhang, sec. 3.1),
the rotation made orthonormal, the sign chosen so that the plane is in front.

Image coordinates are conditioned (centred on the nominal principal point,
divided by their RMS distance from it, so the nominal principal distance plays no part) before the homographies and the
conic are estimated, and each homography is scaled to unit norm, so the
linear systems are well conditioned (Hartley 1997).

References: Z. Zhang (2000), A flexible new technique for camera calibration,
IEEE PAMI 22(11); P. Sturm and S. Maybank (1999), On plane-based camera
calibration, CVPR.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._util.checks import points
from ..camera import Camera
from ..exceptions import DegenerateGeometryError, InputError
from ..rotation import cross, orthonormalize
from .dlt import homogeneous_dlt

__all__ = ["PlanarInteriorOrientation", "planar_interior_orientation", "MIN_VIEWS_PRINCIPAL_POINT"]

MIN_POINTS = 4
MIN_VIEWS_PRINCIPAL_POINT = 3
_COPLANAR = 1e-3  # s3 / s1 of the centred object points at most this: a plane
_DETERMINED = 1e-4  # second smallest / largest singular value of the conic's system: principal point determined


@dataclass
class PlanarInteriorOrientation:
    """Result of :func:`planar_interior_orientation`.

    Fields
    ------
    f, x0, y0 : float
        Principal distance and principal point (image units).
    principal_point : str
        ``"estimated"`` (from the views) or ``"nominal"`` (held; the views do not determine it).
    R : (m, 3, 3)
        Image -> object rotation of each view.
    centers : (m, 3)
        Perspective centre of each view.
    singular_values : (4,)
        Of the conditioned system in ``(w11, w13, w23, w33)``; the two smallest tell whether the
        principal point is determined.
    views : int
    """

    f: float
    x0: float
    y0: float
    principal_point: str
    R: np.ndarray
    centers: np.ndarray
    singular_values: np.ndarray
    views: int

    def camera(self):
        """The interior orientation as a :class:`closerange.Camera` (no distortion)."""
        return Camera(self.f, self.x0, self.y0)

    def summary(self):
        how = ("f and principal point" if self.principal_point == "estimated"
               else "f, principal point held at the nominal one")
        s = self.singular_values
        return (f"planar interior orientation (Zhang 2000) from {self.views} views: {how}\n"
                f"  f {self.f:.6g}, x0 {self.x0:.6g}, y0 {self.y0:.6g}\n"
                f"  singular values of the conic's system: smallest {s[-1]:.3g}, second smallest {s[-2]:.3g}, "
                f"largest {s[0]:.3g}")


def planar_interior_orientation(xy_views, XYZ_views, nominal=None):
    """Principal distance, principal point and the views' orientations from images of a plane, in closed form.

    Parameters
    ----------
    xy_views : sequence of array_like, each (n_j, 2)
        Image coordinates of each view (closerange's frame, e.g. mm, y up).
    XYZ_views : sequence of array_like, each (n_j, 3)
        Coordinates of the same points, coplanar within each view (any plane, any frame).
    nominal : closerange.Camera, optional
        The nominal interior orientation: its principal point centres the conditioned coordinates
        and is kept where the views do not determine it (default: the centroid of all image
        points); its ``f`` is not used.

    Returns
    -------
    PlanarInteriorOrientation

    Raises
    ------
    InputError
        No view, a view with fewer than 4 points, lengths that do not match.
    DegenerateGeometryError
        Object points that are not coplanar or are collinear in a view, or views that give no real
        principal distance (all planes parallel to the image, or noise beyond the closed form).

    Examples
    --------
    Three views of a 5 x 4 grid by a camera with f 50, principal point (0.3, -0.2):

    >>> from closerange.rotation import from_angles
    >>> grid = np.stack(np.meshgrid(np.arange(5.0), np.arange(4.0)), -1).reshape(-1, 2)
    >>> XYZ = np.c_[grid, np.zeros(20)]
    >>> camera = Camera(50.0, 0.3, -0.2)
    >>> angles = np.radians([[20, 0, 10], [-15, 25, 80], [0, -30, -40]])
    >>> R = from_angles(*angles.T)
    >>> centers = np.array([2.0, 1.5, 0.0]) + R @ np.array([0, 0, 12.0])
    >>> xy = camera.project(R, centers, XYZ)
    >>> io = planar_interior_orientation(list(xy), [XYZ] * 3)
    >>> round(io.f, 9), round(io.x0, 9), round(io.y0, 9), io.principal_point
    (50.0, 0.3, -0.2, 'estimated')
    >>> bool(np.allclose(io.centers, centers))
    True
    """
    xy_list, XYZ_list = _views(xy_views, XYZ_views)
    m = len(xy_list)
    if nominal is not None and not isinstance(nominal, Camera):
        raise InputError(f"nominal must be a closerange.Camera, got {type(nominal).__name__}")
    all_xy = np.concatenate(xy_list)
    centre = all_xy.mean(axis=0) if nominal is None else np.array([nominal.x0, nominal.y0])
    scale = float(np.sqrt(np.mean(np.sum((all_xy - centre) ** 2, axis=1))))
    T = np.array([[1.0 / scale, 0.0, -centre[0] / scale], [0.0, 1.0 / scale, -centre[1] / scale], [0, 0, 1.0]])
    frames = [_plane_frame(XYZ, j) for j, XYZ in enumerate(XYZ_list)]
    H = np.stack([_homography((xy - centre) / scale, st) for xy, (st, _, _) in zip(xy_list, frames)])
    H /= np.linalg.norm(H, axis=(1, 2), keepdims=True)
    V = _conic_rows(H)  # (2 m, 4) in (w11, w13, w23, w33)
    _, sv, Vt = np.linalg.svd(V)
    sv = np.concatenate([sv, np.zeros(4 - len(sv))])
    w11, w13, w23, w33 = Vt[-1] if len(Vt) == 4 else (np.nan,) * 4
    p = np.array([-w13 / w11, -w23 / w11]) if w11 != 0 else np.full(2, np.nan)
    f2 = w33 / w11 - p @ p if w11 != 0 else np.nan
    estimated = (m >= MIN_VIEWS_PRINCIPAL_POINT and sv[-2] >= _DETERMINED * sv[0] and np.isfinite(f2) and f2 > 0
                 and np.hypot(*p) < 0.5 * np.sqrt(f2))
    if not estimated:  # the principal point held at the nominal one (the origin of the conditioned frame)
        A = V[:, [0, 3]]
        _, _, Vt2 = np.linalg.svd(A)
        w11, w33 = Vt2[-1]
        p, f2 = np.zeros(2), w33 / w11 if w11 != 0 else np.nan
    if not (np.isfinite(f2) and f2 > 0):
        raise DegenerateGeometryError(
            f"the {m} views of the plane give no real principal distance: the planes are (nearly) parallel to "
            "the image or the measurements do not fit a central projection of them; tilt the target")
    f, x0, y0 = float(np.sqrt(f2) * scale), *(p * scale + centre)
    K_inv = np.linalg.inv(np.array([[-f, 0.0, x0], [0.0, -f, y0], [0.0, 0.0, 1.0]]))
    R, centers = _poses(K_inv @ np.linalg.inv(T) @ H, frames)
    return PlanarInteriorOrientation(f, float(x0), float(y0), "estimated" if estimated else "nominal", R, centers,
                                     sv, m)


def _views(xy_views, XYZ_views):
    try:
        xy_list, XYZ_list = list(xy_views), list(XYZ_views)
    except TypeError:
        raise InputError("xy_views and XYZ_views must be sequences of arrays, one per view") from None
    if not xy_list:
        raise InputError("planar_interior_orientation needs at least one view")
    if len(xy_list) != len(XYZ_list):
        raise InputError(f"xy_views has {len(xy_list)} views but XYZ_views {len(XYZ_list)}")
    xy_list = [points(xy, f"xy_views[{j}]", 2) for j, xy in enumerate(xy_list)]
    XYZ_list = [points(XYZ, f"XYZ_views[{j}]", 3) for j, XYZ in enumerate(XYZ_list)]
    for j, (xy, XYZ) in enumerate(zip(xy_list, XYZ_list)):
        if xy.ndim != 2 or XYZ.ndim != 2 or len(xy) != len(XYZ):
            raise InputError(f"view {j}: xy_views[{j}] {xy.shape} and XYZ_views[{j}] {XYZ.shape} must be (n, 2) and "
                             "(n, 3) of the same points")
        if len(xy) < MIN_POINTS:
            raise InputError(f"view {j} has {len(xy)} points; a homography needs {MIN_POINTS}")
    return xy_list, XYZ_list


def _plane_frame(XYZ, j):
    """Plane coordinates (n, 2), origin X0 (3,) and frame E = [e1 e2 e3] (3, 3), det +1, of a view's points."""
    X0 = XYZ.mean(axis=0)
    _, s, Vt = np.linalg.svd(XYZ - X0)
    if s[1] <= 1e-9 * s[0]:
        raise DegenerateGeometryError(f"the object points of view {j} are collinear")
    if s[2] > _COPLANAR * s[0]:
        raise DegenerateGeometryError(f"the object points of view {j} are not coplanar (out of plane "
                                      f"{s[2] / s[0]:.2g} of their extent; at most {_COPLANAR:g})")
    E = Vt.T * np.array([1.0, 1.0, np.linalg.det(Vt)])
    return (XYZ - X0) @ E[:, :2], X0, E


def _homography(xy, st):
    """The homography (3, 3) ``(xy, 1) ~ H (st, 1)`` of one view (normalised linear DLT)."""
    H, _ = homogeneous_dlt(st[None], xy[None])
    return H[0]


def _conic_rows(H):
    """Zhang's two equations per view in ``(w11, w13, w23, w33)``: (2 m, 4)."""
    def v(i, j):
        a, b = H[:, :, i], H[:, :, j]
        return np.stack([a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1], a[:, 0] * b[:, 2] + a[:, 2] * b[:, 0],
                         a[:, 1] * b[:, 2] + a[:, 2] * b[:, 1], a[:, 2] * b[:, 2]], axis=-1)
    return np.stack([v(0, 1), v(0, 0) - v(1, 1)], axis=1).reshape(-1, 4)


def _poses(M, frames):
    """Rotations (m, 3, 3) and centres (m, 3) from ``M = K^-1 H ~ [R^T e1, R^T e2, R^T (X0 - C)]`` (Zhang 3.1)."""
    X0 = np.stack([x0 for _, x0, _ in frames])
    E = np.stack([e for _, _, e in frames])
    scale = 2.0 / (np.linalg.norm(M[:, :, 0], axis=1) + np.linalg.norm(M[:, :, 1], axis=1))
    scale = scale * np.where(M[:, 2, 2] < 0, 1.0, -1.0)  # the plane's origin in front: u_z < 0
    M = M * scale[:, None, None]
    r1, r2, t = M[:, :, 0], M[:, :, 1], M[:, :, 2]
    Rt = orthonormalize(np.stack([r1, r2, cross(r1, r2)], axis=-1) @ np.swapaxes(E, -1, -2))  # R^T
    R = np.swapaxes(Rt, -1, -2)
    return R, X0 - (R @ t[..., None])[..., 0]
