"""Rotation matrices and the two angle conventions of DESIGN.md.

A rotation matrix ``R = [[a1, a2, a3], [b1, b2, b3], [c1, c2, c3]]`` maps
image-space vectors to object space (Lu Jue, eq. 2). closerange stores and
estimates the nine elements; angles are only a view of them:

``"phi-omega-kappa"`` (primary axis Y, Lu Jue's Table 1)
    ``R = Rphi(phi) @ Romega(omega) @ Rkappa(kappa)`` with
    ``Rphi = [[c, 0, -s], [0, 1, 0], [s, 0, c]]``,
    ``Romega = [[1, 0, 0], [0, c, -s], [0, s, c]]``,
    ``Rkappa = [[c, -s, 0], [s, c, 0], [0, 0, 1]]``.
``"omega-phi-kappa"`` (primary axis X; ASPRS, PhotoModeler, Metashape)
    ``R = Romega(omega) @ Rphi'(phi) @ Rkappa(kappa)``,
    ``Rphi' = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``.

Angles are given and returned in the order the convention names them
(:func:`angle_names`): ``(phi, omega, kappa)`` for ``"phi-omega-kappa"``,
``(omega, phi, kappa)`` for ``"omega-phi-kappa"``; so are their derivatives
and covariances. They come back with the middle angle in [-90, 90] degrees
and the others in (-180, 180]. The first two angles are read off the
matrix, then kappa from the remaining rotation ``M = R_2^T R_1^T R``, which
keeps matrix -> angles -> matrix exact to 1e-15 right up to gimbal lock.
At gimbal lock (middle angle +-90 degrees, ``cos < 1e-12``) only the sum or
difference of the outer angles is defined: the first angle is set to 0 and
kappa takes the whole rotation.

Rotation vectors and quaternions: :func:`exp_so3` (Rodrigues) and
:func:`log_so3` map rotation vectors (axis times angle, rad) to matrices and
back, :func:`from_quaternion` and :func:`to_quaternion` unit quaternions
``(w, x, y, z)`` (Hamilton, scalar first). They describe the matrix as it
is, whatever it maps (BAL's and COLMAP's object -> camera rotations, the
bundle's small increments).

All functions accept one item or a stack: angles broadcast, matrices are
``(..., 3, 3)``.
"""
from __future__ import annotations

import numpy as np

from .exceptions import InputError

__all__ = ["from_angles", "to_angles", "angle_names", "orthonormalize", "angles_jacobian", "angle_covariance",
           "angles_increment_jacobian", "orthogonality", "cross", "exp_so3", "log_so3", "from_quaternion",
           "to_quaternion", "CONVENTIONS"]


def _rphi(a):
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([c, z, -s, z, o, z, s, z, c], -1).reshape(a.shape + (3, 3))


def _rphi_prime(a):
    return np.swapaxes(_rphi(a), -1, -2)


def _romega(a):
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(a.shape + (3, 3))


def _rkappa(a):
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def _phi_omega(R):
    # R = Rphi Romega Rkappa: b3 = -sin(omega), a3 = -sin(phi) cos(omega), c3 = cos(phi) cos(omega)
    omega = np.arctan2(-R[..., 1, 2], np.hypot(R[..., 1, 0], R[..., 1, 1]))
    lock = np.hypot(R[..., 0, 2], R[..., 2, 2]) < 1e-12
    phi = np.where(lock, 0.0, np.arctan2(-R[..., 0, 2], R[..., 2, 2]))
    first = _rphi(phi) @ _romega(omega)
    return phi, omega, first


def _omega_phi(R):
    # R = Romega Rphi' Rkappa: a3 = sin(phi), b3 = -sin(omega) cos(phi), c3 = cos(omega) cos(phi)
    phi = np.arctan2(R[..., 0, 2], np.hypot(R[..., 0, 0], R[..., 0, 1]))
    lock = np.hypot(R[..., 1, 2], R[..., 2, 2]) < 1e-12
    omega = np.where(lock, 0.0, np.arctan2(-R[..., 1, 2], R[..., 2, 2]))
    first = _romega(omega) @ _rphi_prime(phi)
    return omega, phi, first


# convention -> (matrix from the angles in the convention's order, (first, second angle, R1 R2) from a matrix)
CONVENTIONS = {
    "phi-omega-kappa": (lambda p, o, k: _rphi(p) @ _romega(o) @ _rkappa(k), _phi_omega),
    "omega-phi-kappa": (lambda o, p, k: _romega(o) @ _rphi_prime(p) @ _rkappa(k), _omega_phi),
}


def _convention(name):
    try:
        return CONVENTIONS[name]
    except KeyError:
        raise InputError(f"unknown angle convention {name!r}; use one of {sorted(CONVENTIONS)}") from None


def angle_names(convention="phi-omega-kappa"):
    """The names of the angles of ``convention`` in its order, that of every angle closerange takes or gives.

    Examples
    --------
    >>> angle_names("omega-phi-kappa")
    ('omega', 'phi', 'kappa')
    """
    _convention(convention)
    return tuple(convention.split("-"))


def from_angles(a1, a2, a3, convention="phi-omega-kappa", degrees=False):
    """Rotation matrix (image -> object) from three angles.

    Parameters
    ----------
    a1, a2, a3 : float or array_like
        Angles in the convention's order, ``phi, omega, kappa`` or
        ``omega, phi, kappa``, in radians (degrees with ``degrees=True``);
        they broadcast.
    convention : {"phi-omega-kappa", "omega-phi-kappa"}
        See the module docstring.

    Returns
    -------
    R : ndarray, shape (..., 3, 3)

    Examples
    --------
    >>> R = from_angles(-30, 0, 0, degrees=True)
    >>> np.round(R @ [0, 0, -1], 3)  # viewing direction of Lu Jue's image 1
    array([-0.5  ,  0.   , -0.866])
    """
    matrix, _ = _convention(convention)
    angles = np.stack(np.broadcast_arrays(*(_real(a, name) for a, name in ((a1, "a1"), (a2, "a2"), (a3, "a3")))), axis=-1)
    if not np.all(np.isfinite(angles)):
        raise InputError("angles must be finite numbers")
    if degrees:
        angles = np.radians(angles)
    return matrix(angles[..., 0], angles[..., 1], angles[..., 2])


def to_angles(R, convention="phi-omega-kappa", degrees=False):
    """The three angles of rotation matrices, in the convention's order.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)
        Rotation matrices (image -> object); they must be orthonormal with
        determinant +1 to 1e-6, else :class:`InputError`.
    convention : {"phi-omega-kappa", "omega-phi-kappa"}

    Returns
    -------
    angles : ndarray, shape (..., 3)
        ``(phi, omega, kappa)`` or ``(omega, phi, kappa)`` (the convention's
        order) in radians (degrees with ``degrees=True``).

    Examples
    --------
    >>> to_angles(from_angles(-30, 0, -20, degrees=True), degrees=True).round(9) + 0.0
    array([-30.,   0., -20.])
    >>> to_angles(from_angles(10, 20, 30, "omega-phi-kappa", degrees=True), "omega-phi-kappa",
    ...           degrees=True).round(9).tolist()  # omega, phi, kappa
    [10.0, 20.0, 30.0]
    """
    _, first_two = _convention(convention)
    R = _check_rotation(R, "R")
    a1, a2, first = first_two(R)
    M = np.swapaxes(first, -1, -2) @ R  # = Rkappa(kappa)
    kappa = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    angles = np.stack([a1, a2, kappa], axis=-1)
    angles = np.where(angles <= -np.pi, angles + 2 * np.pi, angles)  # (-pi, pi]
    return np.degrees(angles) if degrees else angles


def orthonormalize(M, strict=True):
    """Nearest rotation matrix (Frobenius norm) to each ``(3, 3)`` matrix.

    The orthogonal polar factor ``U V^T`` of the SVD, with the sign of the
    last singular vector flipped where needed so that ``det = +1``.

    Examples
    --------
    Raises :class:`~closerange.exceptions.InputError` for a shape other than
    (..., 3, 3), non-finite elements or a matrix of rank below 2 (no unique
    nearest rotation; the zero matrix, say). ``strict=False`` (the closed
    forms that orthonormalise batches of candidates, some degenerate, and
    judge them afterwards) skips the rank check.

    Examples
    --------
    >>> R = orthonormalize(np.eye(3) + 1e-3)
    >>> bool(np.allclose(R @ R.T, np.eye(3)))
    True
    >>> orthonormalize(np.zeros((3, 3)))
    Traceback (most recent call last):
    ...
    closerange.exceptions.InputError: M has rank 0 (singular values 0, 0, 0): no unique nearest rotation
    """
    M = _real(M, "M")
    if M.shape[-2:] != (3, 3):
        raise InputError(f"M must have shape (..., 3, 3), got {M.shape}")
    if not np.isfinite(M).all():
        raise InputError("M contains NaN or infinite values")
    U, s, Vt = np.linalg.svd(M)
    low = s[..., 1] <= 1e-12 * s[..., 0]
    if strict and low.any():
        k = np.unravel_index(int(np.argmax(low)), low.shape) if low.ndim else ()
        where = f" at index {tuple(int(i) for i in k)}" if low.ndim else ""
        rank = int((s[k] > 1e-12 * s[k][0]).sum()) if s[k][0] > 0 else 0
        raise InputError(f"M{where} has rank {rank} (singular values {', '.join(f'{v:.3g}' for v in s[k])}): "
                         "no unique nearest rotation")
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    U = U * np.concatenate([np.ones(d.shape + (2,)), d[..., None]], axis=-1)[..., None, :]
    return U @ Vt


def angles_jacobian(R, convention="phi-omega-kappa"):
    """Derivative of the angles (in the convention's order) with respect to the
    nine elements ``a1 ... c3`` of ``R`` (row-major), shape (..., 3, 9).

    Valid for changes tangent to the rotations (``dR = [dtheta]_x R``), which
    is where a covariance of the nine elements under the orthogonality
    conditions lives: ``cov_angles = J cov_R J^T`` (radians). The small
    object-frame rotation is ``dtheta = vee(dR R^T)``; the angle rates
    ``dtheta = K d(a1, a2, a3)`` have, for ``R = R1(a1) R2(a2) R3(a3)``, the
    columns axis1, ``R1`` axis2, ``R1 R2`` axis3 (in the order of the factors).
    Singular at gimbal lock.

    Examples
    --------
    >>> R = from_angles(0.1, 0.2, 0.3)
    >>> dR = from_angles(0.1, 0.2, 0.3 + 1e-7) - R
    >>> ((angles_jacobian(R) @ dR.ravel() / 1e-7).round(5) + 0.0).tolist()
    [0.0, 0.0, 1.0]
    """
    _, first_two = _convention(convention)
    R = _check_rotation(R, "R")
    a1, a2, _ = first_two(R)
    ex, ey, ez = np.eye(3)
    if convention == "phi-omega-kappa":  # R1 = Rphi (axis -y), R2 = Romega (axis x)
        R1, axis1, R2, axis2 = _rphi(a1), -ey, _romega(a2), ex
    else:  # R1 = Romega (axis x), R2 = Rphi' (axis y)
        R1, axis1, R2, axis2 = _romega(a1), ex, _rphi_prime(a2), ey
    K = np.stack([np.broadcast_to(axis1, R.shape[:-1]), R1 @ axis2, R1 @ R2 @ ez], axis=-1)  # dtheta / d(a1, a2, a3)
    # T: vee(dR R^T) as a linear map of the nine elements of dR
    T = np.zeros(R.shape[:-2] + (3, 3, 3))
    for row, (i, j) in enumerate(((2, 1), (0, 2), (1, 0))):
        # 0.5 * ((dR R^T)[i, j] - (dR R^T)[j, i]), (dR R^T)[i, j] = dR[i, :] . R[j, :]
        T[..., row, i, :] += 0.5 * R[..., j, :]
        T[..., row, j, :] -= 0.5 * R[..., i, :]
    T = T.reshape(R.shape[:-2] + (3, 9))
    return np.linalg.solve(K, T)


_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def angles_increment_jacobian(R, convention="phi-omega-kappa"):
    """Derivative (..., 3, 3) of the angles (in the convention's order) with respect to a small object-frame
    rotation ``theta`` in ``R <- exp([theta]x) R`` (the bundle's rotation increment): ``dR / dtheta_a = [e_a]x
    R`` carried through :func:`angles_jacobian`.

    Examples
    --------
    At phi = omega = kappa = 0, phi turns about -Y, omega about X and kappa about Z (DESIGN.md):

    >>> (angles_increment_jacobian(np.eye(3)).round(12) + 0.0).tolist()
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    R = _check_rotation(R, "R")
    skew = np.zeros((3, 3, 3))
    skew[0, 2, 1], skew[0, 1, 2], skew[1, 0, 2], skew[1, 2, 0], skew[2, 1, 0], skew[2, 0, 1] = 1, -1, 1, -1, 1, -1
    dR = np.einsum("aij,...jk->...aik", skew, R).reshape(R.shape[:-2] + (3, 9))
    return angles_jacobian(R, convention) @ np.swapaxes(dR, -1, -2)


def angle_covariance(R, theta_cov, convention="phi-omega-kappa"):
    """Covariance (..., 3, 3) of the angles (in the convention's order) from that of a small object-frame rotation.

    ``theta_cov`` (..., 3, 3) is the covariance of ``theta`` in ``R <- exp([theta]x) R`` (the bundle's
    rotation increment, rad^2), through :func:`angles_increment_jacobian`.

    Examples
    --------
    A rotation about the image axis only, of 1e-6 rad^2, is a kappa variance at phi = omega = 0:

    >>> cov = angle_covariance(np.eye(3), np.diag([0.0, 0.0, 1e-6]))
    >>> (np.diag(cov).round(12) + 0.0).tolist()
    [0.0, 0.0, 1e-06]
    """
    J = angles_increment_jacobian(R, convention)
    return J @ np.asarray(theta_cov, dtype=float) @ np.swapaxes(J, -1, -2)


def orthogonality(R):
    """The six orthogonality conditions of the nine elements (Lu Jue eqs. 3, 6).

    The independent elements of ``R^T R - I``: the column norms
    ``a1^2 + b1^2 + c1^2 - 1`` (columns 1, 2, 3), then the column products
    ``a1 a2 + b1 b2 + c1 c2`` (columns 1-2, 1-3, 2-3). Eq. 3 as printed mixes
    row norms with column products; that set has the same solutions but loses
    rank wherever the matrix of squared elements of ``R`` is singular (e.g.
    at 45 degrees about a coordinate axis), which makes the bordered normal
    equations singular there. ``R^T R = I`` has rank 6 at every rotation.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    W : ndarray, shape (..., 6)
        Misclosures.
    C : ndarray, shape (..., 6, 9)
        Derivatives with respect to ``a1 ... c3`` (row-major).

    Examples
    --------
    >>> W, C = orthogonality(from_angles(0.0, 0.0, np.pi / 4))
    >>> float(np.abs(W).max()) < 1e-15, int(np.linalg.matrix_rank(C))
    (True, 6)
    """
    R = np.asarray(R, dtype=float)
    W = np.einsum("...ij,...ik->...jk", R, R)[..., _ROWS, _COLS] - _IDENTITY6  # R^T R
    return W, (R[..., None, :, :] @ _ORTHOGONALITY).reshape(R.shape[:-2] + (6, 9))


_ROWS, _COLS = np.array(_PAIRS).T
_IDENTITY6 = (_ROWS == _COLS).astype(float)
# d (col_j . col_k) / d R[i, l] = delta_lj R[i, k] + delta_lk R[i, j] = sum_m R[i, m] S[m, l]
# with S = e_k e_j^T + e_j e_k^T: one constant (6, 3, 3) factor per condition
_ORTHOGONALITY = np.zeros((6, 3, 3))
for _row, (_j, _k) in enumerate(_PAIRS):
    _ORTHOGONALITY[_row, _k, _j] += 1.0
    _ORTHOGONALITY[_row, _j, _k] += 1.0


def cross(a, b):
    """``a x b`` along the last axis (..., 3), broadcast; the formula of :func:`numpy.cross` (equal to the
    last bit) with a third of its overhead, for the small arrays of the orientation steps.

    Examples
    --------
    >>> cross(np.array([1.0, 0, 0]), np.array([0.0, 1, 0])).tolist()
    [0.0, 0.0, 1.0]
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a[..., _NEXT] * b[..., _AFTER] - a[..., _AFTER] * b[..., _NEXT]


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])


def exp_so3(rotvec):
    """Rodrigues' formula: rotation matrices (..., 3, 3) of rotation vectors (..., 3) (axis times angle, rad).

    ``R = I + sin(a)/a K + (1 - cos a)/a^2 K^2`` with ``K`` the cross-product
    matrix of ``rotvec`` and ``a = |rotvec|``; below ``a = 1e-8`` the
    coefficients' Taylor series (``1 - a^2/6``, ``1/2 - a^2/24``), exact at 0.

    Examples
    --------
    >>> np.round(exp_so3([0, 0, np.pi / 2]), 12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    theta = _real(rotvec, "rotvec")
    angle = np.linalg.norm(theta, axis=-1)[..., None, None]
    K = np.zeros(theta.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -theta[..., 2], theta[..., 1], -theta[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R):
    """Rotation vectors (..., 3) (axis times angle in [0, pi], rad) of rotation matrices; inverse of :func:`exp_so3`.

    Through the unit quaternion (:func:`to_quaternion`), accurate for every
    angle; at exactly pi the sign of the axis is arbitrary.

    Examples
    --------
    >>> np.round(log_so3(exp_so3([0.1, -0.2, 0.3])), 12) + 0.0
    array([ 0.1, -0.2,  0.3])
    """
    q = to_quaternion(R)
    v = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2 * np.arctan2(v, q[..., 0])
    scale = np.where(v > 0, angle / np.where(v > 0, v, 1.0), 2.0 / q[..., 0])
    return q[..., 1:] * scale[..., None]


def from_quaternion(q):
    """Rotation matrices (..., 3, 3) of unit quaternions ``q = (w, x, y, z)`` (..., 4) (Hamilton, scalar first).

    Examples
    --------
    >>> np.round(from_quaternion([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]), 12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    w, x, y, z = np.moveaxis(_real(q, "q"), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1).reshape(
        np.shape(q)[:-1] + (3, 3))


def to_quaternion(R):
    """Unit quaternions ``(w, x, y, z)`` (..., 4), ``w >= 0``, of rotation matrices (..., 3, 3).

    From the largest of ``4 w^2, 4 x^2, 4 y^2, 4 z^2`` (Shepperd 1978):
    accurate for every angle. Inverse of :func:`from_quaternion`.

    Examples
    --------
    >>> np.round(to_quaternion(from_quaternion([0.5, 0.5, -0.5, 0.5])), 12) + 0.0
    array([ 0.5,  0.5, -0.5,  0.5])
    """
    R = _real(R, "R")
    t = np.trace(R, axis1=-2, axis2=-1)
    d = np.diagonal(R, axis1=-2, axis2=-1)
    s = R - np.swapaxes(R, -1, -2)  # (2,1): 4 w x, (0,2): 4 w y, (1,0): 4 w z
    a = R + np.swapaxes(R, -1, -2)  # (0,1): 4 x y, (0,2): 4 x z, (1,2): 4 y z
    rows = np.stack([
        np.stack([1 + t, s[..., 2, 1], s[..., 0, 2], s[..., 1, 0]], axis=-1),  # 4 w q
        np.stack([s[..., 2, 1], 1 + 2 * d[..., 0] - t, a[..., 0, 1], a[..., 0, 2]], axis=-1),  # 4 x q
        np.stack([s[..., 0, 2], a[..., 0, 1], 1 + 2 * d[..., 1] - t, a[..., 1, 2]], axis=-1),  # 4 y q
        np.stack([s[..., 1, 0], a[..., 0, 2], a[..., 1, 2], 1 + 2 * d[..., 2] - t], axis=-1),  # 4 z q
    ], axis=-2)
    pick = np.argmax(np.stack([t, d[..., 0], d[..., 1], d[..., 2]], axis=-1), axis=-1)
    q = np.take_along_axis(rows, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def _real(value, name):
    """``value`` as a float array; InputError for complex or non-numeric input (numpy would drop the
    imaginary part or fail with its own message)."""
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":
        raise InputError(f"{name} must be an array of real numbers, got dtype {a.dtype}")
    return a.astype(float)


def _check_rotation(R, name, tol=1e-6):
    R = _real(R, name)
    if R.shape[-2:] != (3, 3):
        raise InputError(f"{name} must have shape (..., 3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{name} contains NaN or infinite values")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    if np.any(err > tol) or np.any(np.linalg.det(R) < 0):
        raise InputError(f"{name} is not a rotation matrix (R^T R != I or det R < 0)")
    return R
