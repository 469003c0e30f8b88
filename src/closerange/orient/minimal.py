"""Minimal and closed-form solvers, batched: every solution of a problem, no approximate values.

Public, as PoseLib's minimal solvers are: the starts of :mod:`.relative`, :mod:`.resection` and
:mod:`.absolute` (and of :func:`closerange.pipeline.orient_network`'s checks) are built from them, and a
user with an estimator of their own (RANSAC, say) may call them directly.

* :func:`five_point_essential`: the essential matrices of five (or more)
  correspondences (Nister 2004; the Groebner-basis / action-matrix solution of
  Stewenius, Engels and Nister 2006), up to ten real solutions;
* :func:`p3p`: the perspective-three-point problem by Grunert's quartic
  (Haralick et al. 1994), up to four poses, each polished on the three laws
  of cosines (as Lambda Twist does, Persson and Nordberg 2018);
* :func:`umeyama`: the similarity (or rotation and translation, Kabsch) that
  carries one point set onto another, weighted; also the best reflection;
* :func:`ranked_distinct`, :func:`per_problem`: the bookkeeping of several
  solutions per problem, shared by the steps that return ``.alternatives``.

Every problem of a batch is solved by array operations (one batched
eigen-decomposition or SVD each), without Python loops over problems or points.
"""
from __future__ import annotations

import itertools

import numpy as np


__all__ = ["five_point_essential", "p3p", "umeyama", "ranked_distinct", "per_problem"]

#: a root (eigenvalue) whose imaginary part exceeds this fraction of its modulus (plus 1) is complex
COMPLEX_TOLERANCE = 1e-6
#: a P3P solution is real when the three sides follow from its distances to this relative amount
P3P_CONSISTENT = 1e-6
#: Gauss-Newton steps that polish the three distances of each P3P solution
P3P_STEPS = 3

# ---------------------------------------------------------------- the 5-point monomials
# Polynomials in (x, y, z) of degree <= 3 are written homogeneously in (x, y, z, w = 1):
# a cubic monomial is a sorted triple of variable indices 0..3 (3 = w). The ten triples
# without w are the cubic monomials, eliminated; the ten with w (degree <= 2 in x, y, z)
# are the basis of the quotient ring in which the action matrix works.
_TRIPLES = list(itertools.combinations_with_replacement(range(4), 3))
_CUBIC = [t for t in _TRIPLES if 3 not in t]
_BASIS = [t for t in _TRIPLES if 3 in t]
_ORDER = _CUBIC + _BASIS
_INDEX = {t: i for i, t in enumerate(_ORDER)}
#: (64, 20): the coefficient tensor T[a, b, c] of a product of three linear forms -> monomials
_GATHER = np.zeros((64, 20))
for _a, _b, _c in itertools.product(range(4), repeat=3):
    _GATHER[16 * _a + 4 * _b + _c, _INDEX[tuple(sorted((_a, _b, _c)))]] = 1.0
#: multiplication by the linear form l = x + L_Y y + L_Z z (generic: distinct eigenvalues)
_L = np.array([1.0, 0.5773502691896258, 0.3090169943749474])


def _action_rows():
    """For each basis monomial b and each variable v in (x, y, z): the index of v * b in _ORDER."""
    rows = np.zeros((3, 10), dtype=int)
    for v in range(3):
        for k, t in enumerate(_BASIS):
            s = list(t)
            s.remove(3)  # one factor w = 1 becomes v
            rows[v, k] = _INDEX[tuple(sorted(s + [v]))]
    return rows


_ACTION = _action_rows()
_X, _Y, _Z, _ONE = (_BASIS.index(t) for t in ((0, 3, 3), (1, 3, 3), (2, 3, 3), (3, 3, 3)))


def _cubic_system(basis):
    """The ten cubic equations (..., 10, 20) of ``E = x X + y Y + z Z + W`` (Nister 2004, eqs. 2-3).

    ``basis`` (..., 4, 9): rows X, Y, Z, W. The equations are ``det E = 0`` and the nine of
    ``2 E E^T E - trace(E E^T) E = 0``, as coefficients of the monomials in ``_ORDER``.
    """
    e = np.moveaxis(basis, -2, -1).reshape(basis.shape[:-2] + (3, 3, 4))  # e[i, j, variable]
    batch = e.shape[:-3]
    # det E: row 0 against the cross products of the columns of rows 1 and 2, every pair of variables
    cross = np.cross(e[..., 1, :, :, None], e[..., 2, :, None, :], axis=-3)  # (..., 3, 4, 4)
    det = np.swapaxes(e[..., 0, :, :], -1, -2) @ cross.reshape(batch + (3, 16))  # [a, (b, c)]
    # E E^T E: (E E^T)[i, l] = e[i, k, a] e[l, k, b], then times e[l, j, c]
    rows = np.swapaxes(e, -1, -2).reshape(batch + (12, 3))  # [(i, a), k]
    eet = (rows @ np.swapaxes(rows, -1, -2)).reshape(batch + (3, 4, 3, 4))  # [i, a, l, b]
    eet = np.moveaxis(eet, -2, -1).reshape(batch + (48, 3))  # [(i, a, b), l]
    eet_e = (eet @ e.reshape(batch + (3, 12))).reshape(batch + (3, 4, 4, 3, 4))  # [i, a, b, j, c]
    eet_e = np.moveaxis(eet_e, -2, -4)  # [i, j, a, b, c]
    # trace(E E^T) E
    flat = e.reshape(batch + (9, 4))
    trace = np.swapaxes(flat, -1, -2) @ flat  # [a, b]
    trace_e = trace[..., None, None, :, :, None] * e[..., :, :, None, None, :]
    cubic = (2.0 * eet_e - trace_e).reshape(batch + (9, 64))
    return np.concatenate([det.reshape(batch + (1, 64)), cubic], axis=-2) @ _GATHER


def five_point_essential(v1, v2):
    """Essential matrices ``E`` with ``v1^T E v2 = 0`` from five or more correspondences.

    The null space of the linear constraints (four right singular vectors of
    the smallest singular values, so that more than five points enter in the
    least-squares sense) is intersected with the essential variety ``det E =
    0``, ``2 E E^T E - trace(E E^T) E = 0``: ten cubic equations in three
    unknowns. Their ten cubic monomials are eliminated (Gauss-Jordan), which
    leaves the action matrix of multiplication by a generic linear form on the
    ten monomials of degree <= 2; its real eigenvectors are the solutions
    (Stewenius et al. 2006).

    Parameters
    ----------
    v1, v2 : array_like, shape (..., n, 3)
        Image vectors (any scale per point) of the same ``n >= 5`` points in
        the left and right image.

    Returns
    -------
    E : ndarray, shape (..., 10, 3, 3)
        Candidate essential matrices, unit Frobenius norm, NaN in the unused
        slots (complex solutions).
    real : ndarray, shape (..., 10) bool
        Which slots hold a real solution.

    References
    ----------
    D. Nister (2004), An efficient solution to the five-point relative pose
    problem, IEEE PAMI 26(6); H. Stewenius, C. Engels, D. Nister (2006),
    Recent developments on direct relative orientation, ISPRS J. 60(4).

    Examples
    --------
    >>> from closerange.rotation import from_angles
    >>> R, B = from_angles(40, -20, 70, degrees=True), np.array([1.0, 0.2, -0.3])
    >>> X = np.random.default_rng(3).uniform([-2, -2, -8], [2, 2, -4], (5, 3))
    >>> v1, v2 = X, (X - B) @ R  # image vectors up to scale: v1 ~ X, R v2 ~ X - B
    >>> E, real = five_point_essential(v1, v2)
    >>> E_true = np.cross(B, R.T).T / np.linalg.norm(np.cross(B, R.T))  # [B]x R
    >>> best = np.nanmin(np.minimum(np.abs(E - E_true), np.abs(E + E_true)).max(axis=(-2, -1)))
    >>> bool(best < 1e-9), int(real.sum()) >= 1
    (True, True)
    """
    v1, v2 = np.asarray(v1, dtype=float), np.asarray(v2, dtype=float)
    u1 = v1 / np.linalg.norm(v1, axis=-1, keepdims=True)
    u2 = v2 / np.linalg.norm(v2, axis=-1, keepdims=True)
    rows = (u1[..., :, None] * u2[..., None, :]).reshape(u1.shape[:-1] + (9,))
    if rows.shape[-2] < 9:  # the SVD needs the full row space: zero rows add nothing
        rows = np.concatenate([rows, np.zeros(rows.shape[:-2] + (9 - rows.shape[-2], 9))], axis=-2)
    Vt = np.linalg.svd(rows)[2]
    basis = Vt[..., [-2, -3, -4, -1], :]  # X, Y, Z and W = the smallest (never absent from E)
    M = _cubic_system(basis)
    G = _solve_guarded(M[..., :10], M[..., 10:])  # cubic monomials = -G basis monomials
    # action of l = x + L_Y y + L_Z z on the basis monomials: (l b)_k = sum_v L_v (v b)_k
    full = np.concatenate([-G, np.broadcast_to(np.eye(10), G.shape)], axis=-2)  # row of every monomial
    A = sum(_L[v] * full[..., _ACTION[v], :] for v in range(3))
    with np.errstate(all="ignore"):
        good = np.isfinite(A).all(axis=(-2, -1))
        eigenvalues, vectors = np.linalg.eig(np.where(good[..., None, None], A, 0.0))
        real = (np.abs(eigenvalues.imag) <= COMPLEX_TOLERANCE * (1.0 + np.abs(eigenvalues))) & good[..., None]
        xyz = (vectors[..., [_X, _Y, _Z], :] / vectors[..., _ONE:_ONE + 1, :]).real  # (..., 3, 10)
        E = np.einsum("...vk,...vj->...kj", xyz, basis[..., :3, :]) + basis[..., None, 3, :]
        E = E / np.linalg.norm(E, axis=-1, keepdims=True)
    real &= np.isfinite(E).all(axis=-1)
    return np.where(real[..., None, None], E.reshape(E.shape[:-1] + (3, 3)), np.nan), real


def _solve_guarded(M, b):
    """``M^-1 b``, NaN for the problems whose ``M`` is not finite or numerically singular."""
    finite = np.isfinite(M).all(axis=(-2, -1)) & np.isfinite(b).all(axis=(-2, -1))
    M = np.where(finite[..., None, None], M, np.eye(M.shape[-1]))
    sv = np.linalg.svd(M, compute_uv=False)
    bad = ~finite | (sv[..., -1] <= 1e3 * np.finfo(float).eps * sv[..., 0])
    x = np.linalg.solve(np.where(bad[..., None, None], np.eye(M.shape[-1]), M),
                        np.where(finite[..., None, None], b, 0.0))
    return np.where(bad[..., None, None], np.nan, x)


def _solve_quick(M, b):
    """``M^-1 b`` where that succeeds, NaN for non-finite systems; the SVD check only when a matrix
    of the batch is exactly singular (an ill-conditioned step is judged by its caller)."""
    finite = np.isfinite(M).all(axis=(-2, -1)) & np.isfinite(b).all(axis=(-2, -1))
    try:
        x = np.linalg.solve(np.where(finite[..., None, None], M, np.eye(M.shape[-1])),
                            np.where(finite[..., None, None], b, 0.0))
    except np.linalg.LinAlgError:
        return _solve_guarded(M, b)
    return np.where(finite[..., None, None], x, np.nan)


# ---------------------------------------------------------------- P3P


def p3p(rays, object_points):
    """Poses of a camera that sees three object points along three rays (Grunert's quartic).

    Parameters
    ----------
    rays : array_like, shape (..., 3, 3)
        Directions of the three rays in the image frame (any length), e.g. the
        image vectors ``(x - x0, y - y0, -f)``.
    object_points : array_like, shape (..., 3, 3)
        The three object points.

    Returns
    -------
    R : ndarray, shape (..., 4, 3, 3)
        Image -> object rotations, NaN in the slots without a real solution.
    center : ndarray, shape (..., 4, 3)
        Perspective centres; every solution puts the points at positive
        distance along their rays.
    real : ndarray, shape (..., 4) bool
        Which slots come from a real root of the quartic; the others hold the
        pose of the real part of a complex root, an approximation that further
        points may accept or reject.

    Notes
    -----
    The law of cosines in the three triangles (centre, point i, point j)
    gives the distances ``s1, s2, s3`` along the rays; with ``v = s3 / s1``
    they reduce to a quartic in ``v`` (Haralick et al. 1994, Grunert's
    solution), solved by a batched companion-matrix eigen-decomposition in
    ``v`` or ``1 / v``. ``s2`` follows from the triangle (1, 2); the points
    in the image frame and the object points give the pose (:func:`umeyama`).

    References
    ----------
    R. M. Haralick, C. Lee, K. Ottenberg, M. Noelle (1994), Review and
    analysis of solutions of the three point perspective pose estimation
    problem, IJCV 13(3).

    Examples
    --------
    >>> from closerange.rotation import from_angles
    >>> R, C = from_angles(120, -40, 15, degrees=True), np.array([3.0, -1.0, 2.0])
    >>> X = np.array([[0.0, 0, 0], [4, 1, 0], [1, 3, 1]])
    >>> Rs, Cs, real = p3p((X - C) @ R, X)  # rays R^T (X - C) in the image frame
    >>> bool(np.nanmin(np.abs(Rs - R).max(axis=(-2, -1)) + np.abs(Cs - C).max(axis=-1)) < 1e-9)
    True
    """
    j = np.asarray(rays, dtype=float)
    P = np.asarray(object_points, dtype=float)
    j = j / np.linalg.norm(j, axis=-1, keepdims=True)
    a2 = np.sum((P[..., 1, :] - P[..., 2, :]) ** 2, axis=-1)
    b2 = np.sum((P[..., 0, :] - P[..., 2, :]) ** 2, axis=-1)
    c2 = np.sum((P[..., 0, :] - P[..., 1, :]) ** 2, axis=-1)
    ca = np.einsum("...i,...i->...", j[..., 1, :], j[..., 2, :])
    cb = np.einsum("...i,...i->...", j[..., 0, :], j[..., 2, :])
    cg = np.einsum("...i,...i->...", j[..., 0, :], j[..., 1, :])
    q, p = (a2 - c2) / b2, (a2 + c2) / b2
    coefficients = np.stack([
        (q - 1) ** 2 - 4 * c2 / b2 * ca**2,
        4 * (q * (1 - q) * cb - (1 - p) * ca * cg + 2 * c2 / b2 * ca**2 * cb),
        2 * (q**2 - 1 + 2 * q**2 * cb**2 + 2 * (b2 - c2) / b2 * ca**2 - 4 * p * ca * cb * cg
             + 2 * (b2 - a2) / b2 * cg**2),
        4 * (-q * (1 + q) * cb + 2 * a2 / b2 * cg**2 * cb - (1 - p) * ca * cg),
        (1 + q) ** 2 - 4 * a2 / b2 * cg**2,
    ], axis=-1)
    ca, cb, cg, a2, b2, c2, q = (a[..., None] for a in (ca, cb, cg, a2, b2, c2, q))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        v, real = _quartic_roots(coefficients)  # v = s3 / s1, (..., 4)
        v = _polished(coefficients, v)
        # u = s2 / s1 from v (Haralick et al. 1994, Grunert's solution), then s1 from side b
        u = ((q - 1) * v**2 - 2 * q * cb * v + 1 + q) / (2 * (cg - v * ca))
        s1 = np.sqrt(b2 / (1 + v**2 - 2 * v * cb))
        depths = np.stack([s1, u * s1, v * s1], axis=-1)  # (..., 4, 3)
        sides = np.stack([a2, b2, c2], axis=-1)
        cosines = np.stack([ca, cb, cg], axis=-1)
        for _ in range(P3P_STEPS):  # Gauss-Newton on the three laws of cosines, kept where the misfit drops
            misfit, J = _cosine_laws(depths, sides, cosines)
            better = depths - _solve_quick(J, misfit[..., None])[..., 0]
            keep = np.abs(_cosine_laws(better, sides, cosines)[0]).max(axis=-1) < np.abs(misfit).max(axis=-1)
            depths = np.where(keep[..., None], better, depths)
        # relative misfit of every side (a real root of the quartic that lost its accuracy fails)
        misfit = np.abs(_cosine_laws(depths, sides, cosines)[0] / sides).max(axis=-1)
        ok = (depths > 0).all(axis=-1) & np.isfinite(depths).all(axis=-1)
    Q = np.where(ok[..., None, None], depths[..., None] * j[..., None, :, :], np.nan)  # points in the image frame
    _, R, center = umeyama(Q, P[..., None, :, :], scale=False)
    return R, center, real & ok & (misfit <= P3P_CONSISTENT)


def _cosine_laws(depths, sides, cosines):
    """The laws of cosines ``s_j^2 + s_k^2 - 2 s_j s_k cos - side^2`` (..., 3) of the sides opposite
    ray 1, 2, 3 at the distances ``depths`` (..., 3), and their Jacobian (..., 3, 3)."""
    s = depths
    pairs = ((1, 2), (0, 2), (0, 1))
    f = np.stack([s[..., j] ** 2 + s[..., k] ** 2 - 2 * s[..., j] * s[..., k] * cosines[..., i] - sides[..., i]
                  for i, (j, k) in enumerate(pairs)], axis=-1)
    J = np.zeros(f.shape + (3,))
    for i, (j, k) in enumerate(pairs):
        J[..., i, j] = 2 * s[..., j] - 2 * s[..., k] * cosines[..., i]
        J[..., i, k] = 2 * s[..., k] - 2 * s[..., j] * cosines[..., i]
    return f, J


def _polished(coefficients, v, steps=3):
    """Newton steps on the polynomial (..., 5) from its roots ``v`` (..., 4), each kept where it lowers |p|."""
    def value(x):
        return sum(coefficients[..., k, None] * x ** (4 - k) for k in range(5))

    for _ in range(steps):
        slope = sum((4 - k) * coefficients[..., k, None] * v ** (3 - k) for k in range(4))
        w = v - value(v) / slope
        v = np.where(np.isfinite(w) & (np.abs(value(w)) < np.abs(value(v))), w, v)
    return v


def _quartic_roots(coefficients):
    """Real parts of the four roots of a0 v^4 + ... + a4 (..., 5), batched (companion matrices),
    and which roots are real (imaginary part within ``COMPLEX_TOLERANCE``).

    The polynomial is solved in v or in 1/v, whichever has the larger
    leading coefficient, so the companion matrix stays finite."""
    reverse = np.abs(coefficients[..., 0]) < np.abs(coefficients[..., 4])
    c = np.where(reverse[..., None], coefficients[..., ::-1], coefficients)
    companion = np.zeros(c.shape[:-1] + (4, 4))
    companion[..., 0, :] = -c[..., 1:] / c[..., :1]
    companion[..., 1:, :3] = np.eye(3)
    companion[~np.isfinite(companion).all(axis=(-2, -1))] = 0.0
    roots = np.linalg.eigvals(companion)
    real = np.abs(roots.imag) <= COMPLEX_TOLERANCE * (1.0 + np.abs(roots))
    with np.errstate(divide="ignore"):
        return np.where(reverse[..., None], 1.0 / roots.real, roots.real), real


def umeyama(source, target, weights=None, scale=True, reflection=False):
    """The similarity ``target_i = t + s R source_i`` that fits best in least squares, in closed form.

    The weighted centroids are removed and the SVD ``U D V^T`` of the weighted
    cross-covariance of the centred points gives ``R = U S V^T``, with ``S =
    diag(1, 1, +-1)`` chosen so that ``det R = +1`` (or ``-1`` with
    ``reflection``), ``s = trace(D S) / var(source)`` and ``t`` from the centroids.

    Parameters
    ----------
    source, target : array_like, shape (..., n, 3)
        The same points in the two frames (batch dimensions broadcast).
    weights : None or array_like, shape (..., n)
        Non-negative weight of each point; 0 leaves it out; None: all 1.
    scale : bool
        Estimate ``s``; False holds ``s = 1`` (Kabsch: rotation and translation).
    reflection : bool
        The best orthogonal matrix with ``det = -1`` instead of a rotation: how
        well a mirror image of ``source`` fits (a frame of the other handedness).

    Returns
    -------
    scale : ndarray (...,)
    R : ndarray (..., 3, 3)
    translation : ndarray (..., 3)
        NaN where the points of a problem are not finite; no other check (the
        callers validate).

    References
    ----------
    S. Umeyama (1991), Least-squares estimation of transformation parameters
    between two point patterns, IEEE PAMI 13(4), eqs. 38-42 (here weighted);
    W. Kabsch (1976), Acta Cryst. A32.

    Examples
    --------
    An outlier of weight 0 does not count; a mirror image is fitted by a reflection:

    >>> from closerange.rotation import from_angles
    >>> R = from_angles(30, 20, -80, degrees=True)
    >>> source = np.random.default_rng(0).normal(size=(6, 3))
    >>> target = 0.5 * source @ R.T + [10.0, 5.0, -2.0]
    >>> target[0] += 100.0
    >>> s, R_fit, t = umeyama(source, target, weights=[0, 1, 1, 1, 1, 1])
    >>> round(float(s), 12), bool(np.allclose(R_fit, R)), bool(np.allclose(t, [10.0, 5.0, -2.0]))
    (0.5, True, True)
    >>> s, M, t = umeyama(source, source @ np.diag([1.0, 1, -1]), reflection=True)
    >>> round(float(s), 9), np.diagonal(M).round(9).tolist(), bool(np.allclose(M, np.diag([1.0, 1, -1])))
    (1.0, [1.0, 1.0, -1.0], True)
    """
    Q, P = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    w = np.ones(np.broadcast_shapes(Q.shape, P.shape)[:-1]) if weights is None else np.asarray(weights, dtype=float)
    total = w.sum(axis=-1)
    Qm = np.einsum("...n,...ni->...i", w, Q) / total[..., None]
    Pm = np.einsum("...n,...ni->...i", w, P) / total[..., None]
    dQ, dP = Q - Qm[..., None, :], P - Pm[..., None, :]
    cross = np.einsum("...n,...ni,...nj->...ij", w, dP, dQ) / total[..., None, None]
    bad = ~np.isfinite(cross).all(axis=(-2, -1))
    U, D, Vt = np.linalg.svd(np.where(bad[..., None, None], np.eye(3), cross))
    sign = np.where((np.linalg.det(U) * np.linalg.det(Vt) < 0) != reflection, -1.0, 1.0)
    S = np.stack([np.ones_like(sign), np.ones_like(sign), sign], axis=-1)
    R = np.where(bad[..., None, None], np.nan, (U * S[..., None, :]) @ Vt)
    if scale:
        s = (D * S).sum(axis=-1) * total / np.einsum("...n,...ni,...ni->...", w, dQ, dQ)
    else:
        s = np.ones(R.shape[:-2])
    return s, R, Pm - s[..., None] * np.einsum("...ij,...j->...i", R, Qm)


# ---------------------------------------------------------------- several solutions per problem


def ranked_distinct(x, problem, count, usable, score, tolerance):
    """Per problem, the usable solutions by increasing ``score``, each distinct one once.

    ``x`` (k, u) solutions of the problems ``problem`` (k,) in ``range(count)``;
    ``usable`` (k,) bool; ``score`` (k,) or a tuple of such keys, the first the most
    significant; ``tolerance`` (k, u) or broadcastable: a solution within it (every
    unknown) of a better one is the same solution. Returns indices into ``x``, (count, K)
    with -1 after the last one.
    """
    keys = tuple(score[::-1]) if isinstance(score, tuple) else (score,)
    order = np.lexsort(keys + (~usable, problem))
    first = np.searchsorted(problem[order], np.arange(count))
    rank = np.arange(len(order)) - first[problem[order]]
    table = np.full((count, max(int(rank.max(initial=-1)) + 1, 1)), -1)
    table[problem[order], rank] = order
    present = table >= 0
    X = np.where(present[..., None], x[table], np.nan)
    tol = np.broadcast_to(tolerance, x.shape)[table]
    keep = present & usable[table]
    same = (np.abs(X[:, :, None] - X[:, None, :]) <= tol[:, :, None]).all(axis=-1)  # [p, later, earlier]
    earlier = np.tril(np.ones(table.shape[1:] * 2, dtype=bool), -1)
    keep &= ~(same & earlier & keep[:, None, :]).any(axis=-1)
    table = np.take_along_axis(table, np.argsort(~keep, axis=1, kind="stable"), axis=1)
    return np.where(np.sort(~keep, axis=1), -1, table)


def per_problem(nested, depth):
    """The per-problem lists of a nested list of batch depth ``depth``, in C order."""
    return [a for item in nested for a in per_problem(item, depth - 1)] if depth else [nested]
