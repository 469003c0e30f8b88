"""The numba kernel of space resection (imported by :mod:`._kernels` on first use, as numba is slow to import).

:func:`resection` runs, problem by problem in one compiled loop, what
:func:`closerange.orient.resection.resection` does with array operations for
the problems that need neither P3P nor an error message: the normalised
linear DLT on the calibrated rays (n >= 6; the null vector from the Gram
matrix, as :func:`closerange.orient.dlt.homogeneous_dlt` with ``gram=True``
takes it, here by inverse iteration), the plane-induced homography for
(nearly) planar points, the pruning of the starts by their misfit, and the
conditioned refinement of the kept starts by the engine's iteration
(:func:`closerange.lsq.adjust`: Jacobi-equilibrated bordered normal
equations, the same convergence test, the cofactor matrix and the
singularity test from the inverse) with the model of
:class:`~closerange.orient.resection.ResectionModel`. It is the array path's
twin, as the bundle's :mod:`closerange.bundle._schur_kernels` are (the tests check
that both give the same numbers); a problem it does not finish (fewer than
six points, no start in front, singular equations, a point behind the
camera in the result) is marked and left to the array path, which decides
and explains.

The problem's checks come first: identical object points, and the shape of
the points (their scatter matrix by Jacobi rotations, as
:func:`closerange._util.checks.spread` gives it; collinear or nearly
collinear sets, where the scatter cannot resolve it, are left to the array
path).

Cached on disk (``cache=True``): a new process loads it (about 0.7 s with
numba's import). Written for a short first compilation (14-21 s on this
project's shared 2-core machine instead of 40-90 s): scalar loops over preallocated
arrays, ``math`` for scalars, a shallow call tree (numba optimises and
generates each compiled function again with everything it calls), no
helper inlined (numba copies the inlined code's IR), and every helper
compiled for one signature only (C-contiguous float64 arrays, no integer or
boolean constant as an argument: each compiles a specialisation of its
own). The inner loops run along rows (the back substitution too).
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["resection"]

_EPS = float(np.finfo(float).eps)
_NAN = math.nan


def _jit(function):
    """A helper of the compiled loop: no Python wrapper to compile (it is called from compiled code only)."""
    return numba.njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)(function)


@_jit
def _lu_solve(A, X):
    """Solve A Y = X in place (A becomes its LU factors, X becomes Y) by Gaussian elimination with partial
    pivoting; False at a zero or NaN pivot."""
    n, r = A.shape[0], X.shape[1]
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if not A[p, k] != 0.0:  # zero or NaN pivot
            return False
        if p != k:
            for j in range(n):
                t = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = t
            for j in range(r):
                t = X[k, j]
                X[k, j] = X[p, j]
                X[p, j] = t
        for i in range(k + 1, n):
            m = A[i, k] / A[k, k]
            if m != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= m * A[k, j]
                for j in range(r):
                    X[i, j] -= m * X[k, j]
    for k in range(n - 1, -1, -1):  # row by row: the inner loops run along the rows of X
        for i in range(k + 1, n):
            a = A[k, i]
            for j in range(r):
                X[k, j] -= a * X[i, j]
        d = 1.0 / A[k, k]
        for j in range(r):
            X[k, j] *= d
    return True


@_jit
def _det3(M):
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]) - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


@_jit
def _orthonormalize(M, X):
    """X = the nearest rotation to M (3, 3) with det M > 0: its orthogonal polar factor, by Newton's iteration
    with determinant scaling (Higham 1986); NaN where det M <= 0 (the numpy path decides there)."""
    Y = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            X[i, j] = M[i, j]
    for _ in range(30):
        det = _det3(X)
        if not det > 0:
            for i in range(3):
                for j in range(3):
                    X[i, j] = _NAN
            return
        gamma = det ** (-1.0 / 3.0)
        inverse = 1.0 / det
        for i in range(3):  # Y = X^-T = cofactors / det
            for j in range(3):
                i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
                Y[i, j] = (X[i1, j1] * X[i2, j2] - X[i1, j2] * X[i2, j1]) * inverse
        change = 0.0
        for i in range(3):
            for j in range(3):
                new = 0.5 * (gamma * X[i, j] + Y[i, j] / gamma)
                change += (new - X[i, j]) ** 2
                X[i, j] = new
        if change <= 1e-30:
            return


@_jit
def _unit(v, sign):
    """v divided in place by its norm, taken negative unless ``sign`` >= 0."""
    norm = 0.0
    for i in range(v.shape[0]):
        norm += v[i] * v[i]
    norm = math.sqrt(norm)
    if not sign >= 0:
        norm = -norm
    for i in range(v.shape[0]):
        v[i] /= norm
    return norm


@_jit
def _cholesky(G, shift, L):
    """G + shift I = L L^T into the lower triangle of L; False where G + shift I is not positive definite."""
    n = G.shape[0]
    for j in range(n):
        s = G[j, j] + shift
        for k in range(j):
            s -= L[j, k] ** 2
        if not s > 0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = G[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t * (1.0 / L[j, j])
    return True


@_jit
def _inverse_iteration(G, shift, v, tolerance, steps):
    """The eigenvector of the symmetric positive semi-definite G nearest to 0 by inverse iteration on
    G + shift I (Cholesky) from the unit vector v (in place), until it moves by at most ``tolerance``
    (``steps`` at most, a float: an integer constant would compile a specialisation of its own); its Rayleigh
    quotient (NaN if the Cholesky factorisation fails)."""
    n = G.shape[0]
    L = np.zeros((n, n))
    if not _cholesky(G, shift, L):
        return _NAN
    y = np.empty(n)
    w = np.empty(n)
    inverse = np.empty(n)  # 1 / diag L: products instead of divisions in the solves
    for i in range(n):
        inverse[i] = 1.0 / L[i, i]
    for _ in range(int(steps)):
        for i in range(n):  # w = (L L^T)^-1 v, normalised, with the sign of v
            s = v[i]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s * inverse[i]
        for k in range(n):
            w[k] = y[k]
        for k in range(n - 1, -1, -1):  # L^T w = y column by column: the inner loop along the rows of L
            w[k] *= inverse[k]
            for i in range(k):
                w[i] -= L[k, i] * w[k]
        dot = 0.0
        for i in range(n):
            dot += w[i] * v[i]
        _unit(w, dot)
        change = 0.0
        for i in range(n):
            change += (w[i] - v[i]) ** 2
            v[i] = w[i]
        if change <= tolerance * tolerance:
            break
    quotient = 0.0
    for i in range(n):
        for k in range(n):
            quotient += v[i] * G[i, k] * v[k]
    return quotient


@_jit
def _smallest(G, v, ratio, resolved):
    """The eigenvector of the smallest eigenvalue of the Gram matrix G into v (to convergence), and whether the
    linear DLT is determined as :func:`closerange.orient.resection.resection` decides it from ``eigh``: its
    second smallest singular value above ``ratio`` times the smallest and ``resolved`` times the largest, i.e.
    G less (ratio^2 lambda_1 or resolved^2 lambda_max) I positive definite once v is moved to the top of the
    spectrum (a Cholesky factorisation). For lambda_max its bound the trace (at most 12 times it): that part of
    the test is at the level of rounding, where points coplanar to rounding leave a DLT that the misfit prunes
    anyway. ``ratio = 0``: no test (True)."""
    n = G.shape[0]
    trace = 0.0
    for i in range(n):
        trace += G[i, i]
    for i in range(n):
        v[i] = 1.0 + 0.1 * i
    _unit(v, 1.0)
    # twelve steps: where the DLT is determined (the two smallest eigenvalues 100 times apart), each step gains
    # a factor 100 and three or four suffice; with a null space of two dimensions (planar points) it never converges
    first = _inverse_iteration(G, 1e-14 * trace, v, 1e-15, 12.0)
    if not ratio > 0:
        return True
    if not first == first:  # the Cholesky factorisation failed
        return False
    threshold = max(ratio * ratio * max(first, 0.0), resolved * resolved * trace)
    deflated = np.empty((n, n))  # v moves to the top of the spectrum
    for i in range(n):
        for k in range(n):
            deflated[i, k] = G[i, k] + trace * v[i] * v[k]
    return _cholesky(deflated, -threshold, np.zeros((n, n)))


@_jit
def _null_vector(source, target, P, ratio, resolved):
    """Hartley-conditioned linear DLT (target, 1) ~ P (source, 1) from the Gram matrix of the design matrix:
    P (3, d + 1) with the conditioning undone; whether it is determined (:func:`_smallest`)."""
    n, d = source.shape
    k = d + 1
    ms, mt = np.zeros(3), np.zeros(2)
    for i in range(n):
        for j in range(d):
            ms[j] += source[i, j] / n
        for j in range(2):
            mt[j] += target[i, j] / n
    ss, st = 0.0, 0.0
    for i in range(n):
        a, b = 0.0, 0.0
        for j in range(d):
            a += (source[i, j] - ms[j]) ** 2
        for j in range(2):
            b += (target[i, j] - mt[j]) ** 2
        ss += math.sqrt(a)
        st += math.sqrt(b)
    ss = math.sqrt(d) / (ss / n)
    st = math.sqrt(2.0) / (st / n)
    G = np.zeros((3 * k, 3 * k))
    row = np.zeros(3 * k)
    for i in range(n):
        for a in range(2):
            t = (target[i, a] - mt[a]) * st
            for p in range(3 * k):
                row[p] = 0.0
            for j in range(k):
                h = (source[i, j] - ms[j]) * ss if j < d else 1.0
                row[a * k + j] = h
                row[2 * k + j] = -t * h
            for p in range(3 * k):
                if row[p] != 0.0:
                    for q in range(p, 3 * k):
                        G[p, q] += row[p] * row[q]
    for p in range(3 * k):
        for q in range(p):
            G[p, q] = G[q, p]
    null = np.empty(3 * k)
    determined = _smallest(G, null, ratio, resolved)
    for j in range(k):  # undo the target's conditioning, then times Ts = [[ss I, -ss ms], [0, 1]]
        for a in range(2):
            P[a, j] = null[a * k + j] / st + mt[a] * null[2 * k + j]
        P[2, j] = null[2 * k + j]
    for a in range(3):
        shift = 0.0
        for j in range(d):
            shift += P[a, j] * ms[j]
            P[a, j] *= ss
        P[a, d] -= ss * shift
    return determined


@_jit
def _dlt_pose(P, x):
    """The pose of the DLT P (3, 4) on the rays (x, y, -1) into x (centre, R row-major)."""
    M = np.empty((3, 3))
    for j in range(3):
        for i in range(3):
            M[i, j] = P[i, j] if i < 2 else -P[i, j]
    sign = -1.0 if _det3(M) < 0 else 1.0
    for i in range(3):
        for j in range(4):
            P[i, j] *= -sign if i == 2 else sign
            if j < 3:
                M[i, j] = P[i, j]
    T = np.empty((3, 3))
    _orthonormalize(M, T)
    null = np.empty(4)
    for j in range(4):  # the centre: the null vector of P from its cofactors
        for c in range(3):
            for i in range(3):
                M[i, c] = P[i, c + (c >= j)]
        null[j] = (-1.0 if j % 2 else 1.0) * _det3(M)
    for i in range(3):
        x[i] = null[i] / null[3]
        for j in range(3):
            x[3 + 3 * i + j] = T[j, i]  # R = T^T


@_jit
def _plane(X, shape, E, mean, plane):
    """The best fitting plane of the object points: its axes E (3, 3) as columns (the right singular vectors in
    ``shape`` and their cross product), the centroid, and the points' coordinates (n, 2) in it."""
    n = X.shape[0]
    for j in range(3):
        mean[j] = 0.0
        E[j, 0], E[j, 1] = shape[3 + j], shape[6 + j]
    for i in range(n):
        for j in range(3):
            mean[j] += X[i, j] / n
    E[0, 2] = E[1, 0] * E[2, 1] - E[2, 0] * E[1, 1]
    E[1, 2] = E[2, 0] * E[0, 1] - E[0, 0] * E[2, 1]
    E[2, 2] = E[0, 0] * E[1, 1] - E[1, 0] * E[0, 1]
    for i in range(n):
        for c in range(2):
            plane[i, c] = 0.0
            for j in range(3):
                plane[i, c] += (X[i, j] - mean[j]) * E[j, c]


@_jit
def _homography_pose(H, rays, plane, E, mean, x):
    """The pose of the plane-induced homography H (3, 3), (u, v, 1) -> the rays (x, y, 1), into x."""
    n = rays.shape[0]
    total = 0.0
    for i in range(n):
        for c in range(3):
            r = rays[i, c] if c < 2 else -1.0
            total += r * ((-H[c, 0] if c == 2 else H[c, 0]) * plane[i, 0]
                          + (-H[c, 1] if c == 2 else H[c, 1]) * plane[i, 1] + (-H[c, 2] if c == 2 else H[c, 2]))
    sign = -1.0 if total < 0 else 1.0
    for j in range(3):  # the third ray component is -1; positive depth factors
        for i in range(3):
            H[i, j] *= -sign if i == 2 else sign
    norm1, norm2 = 0.0, 0.0
    for i in range(3):
        norm1 += H[i, 0] ** 2
        norm2 += H[i, 1] ** 2
    s = 0.5 * (math.sqrt(norm1) + math.sqrt(norm2))
    M = np.empty((3, 3))
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        M[i, 0], M[i, 1] = H[i, 0] / s, H[i, 1] / s
        M[i, 2] = (H[i1, 0] * H[i2, 1] - H[i2, 0] * H[i1, 1]) / s**2
    T = np.empty((3, 3))
    _orthonormalize(M, T)
    for i in range(3):  # R = E T^T, centre = mean - R h3 / s
        for j in range(3):
            r = 0.0
            for k in range(3):
                r += E[i, k] * T[j, k]
            x[3 + 3 * i + j] = r
    for i in range(3):
        c = mean[i]
        for j in range(3):
            c -= x[3 + 3 * i + j] * H[j, 2] / s
        x[i] = c


@_jit
def _linearize(x, observed, X, w, f, x0, y0, N, g, l):
    """The model's misclosures l (2n,), N = A^T P A and g = A^T P l (ResectionModel, eqs. 1, 5); the largest depth."""
    for r in range(12):
        g[r] = 0.0
        for c in range(12):
            N[r, c] = 0.0
    A = np.zeros(12)
    D = np.empty(3)
    u = np.empty(3)
    deepest = -math.inf
    for i in range(X.shape[0]):
        for j in range(3):
            D[j] = X[i, j] - x[j]
        for k in range(3):
            u[k] = D[0] * x[3 + k] + D[1] * x[6 + k] + D[2] * x[9 + k]  # u = R^T D
        zbar = u[2]
        deepest = max(deepest, zbar)
        iz = 1.0 / zbar  # products instead of divisions
        for a in range(2):
            reduced = u[a] * (-f * iz)
            # coef = f e_a + reduced e_2; d/d centre_j = sum_k coef_k R[j, k] / zbar; d/d R[j, k] = -D_j coef_k / zbar
            for j in range(3):
                A[j] = (f * iz) * x[3 + 3 * j + a] + (reduced * iz) * x[3 + 3 * j + 2]
                A[3 + 3 * j + a] = -(D[j] * iz) * f
                A[3 + 3 * j + 1 - a] = 0.0
                A[3 + 3 * j + 2] = -(D[j] * iz) * reduced
            la = observed[i, a] - (reduced + (x0 if a == 0 else y0))
            l[2 * i + a] = la
            p = w[i, a]
            for r in range(12):
                par = p * A[r]
                g[r] += par * la
                if r < 3 or (r - 3) % 3 != 1 - a:  # d/dR[j, 1 - a] = 0: three of the rows are zero
                    for c in range(r, 12):
                        N[r, c] += par * A[c]
    for r in range(12):
        for c in range(r):
            N[r, c] = N[c, r]
    return deepest


@_jit
def _norm1(M):
    """The 1-norm (largest absolute column sum)."""
    best = 0.0
    for j in range(M.shape[1]):
        total = 0.0
        for i in range(M.shape[0]):
            total += abs(M[i, j])
        best = max(best, total)
    return best


@_jit
def _bordered(N, g, x, inverse, dx, Q):
    """One equilibrated bordered solve with the six orthogonality conditions (lsq._solve): dx (12,) and, with
    ``inverse``, the cofactor matrix Q (12, 12) (NaN where singular); whether the system is singular."""
    M = np.zeros((18, 18))
    rhs = np.empty((18, 1))
    for r in range(6):  # the conditions col_j . col_k of rotation.orthogonality: (0 0) (1 1) (2 2) (0 1) (0 2) (1 2)
        j = r if r < 3 else (0 if r < 5 else 1)
        k = r if r < 3 else (1 if r == 3 else 2)
        W = -1.0 if j == k else 0.0
        for i in range(3):
            W += x[3 + 3 * i + j] * x[3 + 3 * i + k]
            M[12 + r, 3 + 3 * i + j] += x[3 + 3 * i + k]
            M[12 + r, 3 + 3 * i + k] += x[3 + 3 * i + j]
        rhs[12 + r, 0] = -W
    floor = 0.0
    for i in range(12):
        floor = max(floor, abs(N[i, i]))
    floor *= 1e-12
    s = np.empty(18)
    for i in range(12):
        diag = abs(N[i, i])
        s[i] = 1.0 / math.sqrt(diag if diag > floor else (floor if floor > 0 else 1.0))
        rhs[i, 0] = g[i]
        for j in range(12):
            M[i, j] = N[i, j]
    for r in range(6):
        e = 0.0
        for i in range(12):
            e += (M[12 + r, i] * s[i]) ** 2
            M[i, 12 + r] = M[12 + r, i]
        e = math.sqrt(e)
        s[12 + r] = 1.0 / (e if e > 0 else 1.0)
    for i in range(18):
        rhs[i, 0] *= s[i]
        for j in range(18):
            M[i, j] *= s[i] * s[j]
    for i in range(12):
        dx[i] = 0.0
        for j in range(12):
            Q[i, j] = _NAN
    Minv = np.zeros((18, 18))
    sol = np.zeros(18)
    if inverse:
        norm = _norm1(M)
        for i in range(18):
            Minv[i, i] = 1.0
        ok = _lu_solve(M, Minv)
        if ok:
            ok = 1.0 / (norm * _norm1(Minv)) >= 1e3 * _EPS
        for i in range(18):
            for j in range(18):
                sol[i] += Minv[i, j] * rhs[j, 0]
    else:
        ok = _lu_solve(M, rhs)
        for i in range(18):
            sol[i] = rhs[i, 0]
    for i in range(18):
        ok = ok and math.isfinite(sol[i])
    if ok:
        for i in range(12):
            dx[i] = sol[i] * s[i]
            if inverse:
                for j in range(12):
                    Q[i, j] = Minv[i, j] * s[i] * s[j]
    return not ok


@_jit
def _adjust(observed, X, w, f, x0, y0, max_iterations, tol, x, v, Q):
    """The engine's iteration (lsq.adjust) for one problem from x (in place); fills v (2n,) and Q; returns
    (vtpv, iterations, converged, last, singular, deepest)."""
    N = np.empty((12, 12))
    g = np.empty(12)
    dx = np.empty(12)
    l = np.empty(2 * X.shape[0])
    iterations, converged, singular, last = 0, False, False, _NAN
    deepest = 0.0
    for it in range(max_iterations + 1):
        if not singular:  # a failed step leaves x: its linearisation is the last
            deepest = _linearize(x, observed, X, w, f, x0, y0, N, g, l)
        final = it == max_iterations or converged or singular
        bad = _bordered(N, g, x, final, dx, Q)  # the last solve gives the cofactor matrix
        if final:
            singular = singular or bad
            break
        step, size = 0.0, 0.0
        for i in range(12):
            step += dx[i] * dx[i]
        step = math.sqrt(step)
        if bad or not math.isfinite(step):
            singular = True
            continue
        for i in range(12):
            x[i] += dx[i]
            size += x[i] * x[i]
        last = step
        iterations += 1
        converged = step <= tol * (math.sqrt(size) + tol)
    vtpv = 0.0
    for i in range(X.shape[0]):
        for a in range(2):
            v[2 * i + a] = -l[2 * i + a]
            vtpv += w[i, a] * l[2 * i + a] ** 2
    return vtpv, iterations, converged and not singular, last, singular, deepest


@_jit
def _misfit(x, observed, X, w, f, x0, y0):
    """v^T P v of the start x (infinite where not finite), and whether every point is in front."""
    total, front = 0.0, True
    u = np.empty(3)
    for i in range(X.shape[0]):
        for k in range(3):
            u[k] = ((X[i, 0] - x[0]) * x[3 + k] + (X[i, 1] - x[1]) * x[6 + k]) + (X[i, 2] - x[2]) * x[9 + k]
        front = front and u[2] < 0
        for a in range(2):
            r = observed[i, a] - (u[a] * (-f / u[2]) + (x0 if a == 0 else y0))
            total += w[i, a] * r * r
    return (total if math.isfinite(total) else math.inf), front


@_jit
def _finite(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@_jit
def _shape(X, shape):
    """The singular values (descending) and right singular vectors (rows) of the centred object points X (n, 3),
    as :func:`closerange._util.checks.spread` gives them, from their scatter matrix by cyclic Jacobi rotations,
    into shape (12,); False where two points are identical or the points are (nearly) collinear, where the scatter
    cannot resolve the second singular value (the numpy path explains, or takes the SVD)."""
    n = X.shape[0]
    for i in range(n):
        for j in range(i):
            if X[i, 0] == X[j, 0] and X[i, 1] == X[j, 1] and X[i, 2] == X[j, 2]:
                return False
    mean = np.zeros(3)
    S = np.zeros((3, 3))
    V = np.zeros((3, 3))
    for i in range(n):
        for j in range(3):
            mean[j] += X[i, j] / n
    for i in range(n):
        for a in range(3):
            for b in range(3):
                S[a, b] += (X[i, a] - mean[a]) * (X[i, b] - mean[b])
    for a in range(3):
        V[a, a] = 1.0
    for _ in range(20):
        off = S[0, 1] ** 2 + S[0, 2] ** 2 + S[1, 2] ** 2
        if not off > 1e-36 * (S[0, 0] ** 2 + S[1, 1] ** 2 + S[2, 2] ** 2):
            break
        for r in range(3):  # the pairs (0 1) (0 2) (1 2): S = J^T S J, V = V J zeroes S[p, q]
            p, q = (0, 0, 1)[r], (1, 2, 2)[r]
            if S[p, q] == 0.0:
                continue
            theta = (S[q, q] - S[p, p]) / (2.0 * S[p, q])
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):
                a, b = S[k, p], S[k, q]
                S[k, p], S[k, q] = c * a - s * b, s * a + c * b
            for k in range(3):
                a, b = S[p, k], S[q, k]
                S[p, k], S[q, k] = c * a - s * b, s * a + c * b
            for k in range(3):
                a, b = V[k, p], V[k, q]
                V[k, p], V[k, q] = c * a - s * b, s * a + c * b
    order = np.empty(3, dtype=np.int64)
    for a in range(3):  # descending eigenvalues
        order[a] = a
    for a in range(3):
        for b in range(2 - a):
            if S[order[b], order[b]] < S[order[b + 1], order[b + 1]]:
                order[b], order[b + 1] = order[b + 1], order[b]
    if not S[order[1], order[1]] > 1e-12 * S[order[0], order[0]]:
        return False
    for a in range(3):
        value = S[order[a], order[a]]
        shape[a] = math.sqrt(value) if value > 0 else 0.0
        for k in range(3):
            shape[3 + 3 * a + k] = V[k, order[a]]
    return True


@_jit
def _select(observed, X, w, camera, settings, starts, misfit, front, vk, Qk, xk, v, Q, x):
    """Refine the starts (2, 12) whose misfit is within the pruning factor of the best (or of the best in front),
    keep the refined one in front, converged, with the smallest v^T P v into v, Q, x; (status, start slot, vtpv,
    iterations, converged, last |dx|), status 1 = solved, 0 = left to the numpy path (failed or behind)."""
    prune, max_iterations, tol = settings[3], int(settings[4]), settings[5]
    best_all, best_front = min(misfit[0], misfit[1]), math.inf
    for k in range(2):
        if front[k]:
            best_front = min(best_front, misfit[k])
    chosen, key_front, key_rank, key_score = -1, 2, 2, math.inf
    vtpv_kept, iterations_kept, converged_kept, last_kept = _NAN, 0, False, _NAN
    for k in range(2):
        kept = misfit[k] <= prune * best_all or (front[k] and misfit[k] <= prune * best_front)
        if not (misfit[k] < math.inf and kept):
            continue
        for i in range(12):
            xk[i] = starts[k, i]
        vtpv, iterations, converged, last, singular, deepest = _adjust(
            observed, X, w, camera[0], camera[1], camera[2], max_iterations, tol, xk, vk, Qk)
        in_front = 0 if deepest < 0 and not singular else 1
        rank = 0 if converged else 1
        score = vtpv if math.isfinite(vtpv) and not singular else math.inf
        if in_front < key_front or (in_front == key_front and (rank < key_rank or (
                rank == key_rank and score < key_score))):
            key_front, key_rank, key_score, chosen = in_front, rank, score, k
            for i in range(v.shape[0]):
                v[i] = vk[i]
            for i in range(12):
                x[i] = xk[i]
                for j in range(12):
                    Q[i, j] = Qk[i, j]
            vtpv_kept, iterations_kept, converged_kept, last_kept = vtpv, iterations, converged, last
    if chosen < 0 or key_front != 0:
        return 0, -1, _NAN, 0, False, _NAN
    return 1, chosen, vtpv_kept, iterations_kept, converged_kept, last_kept


@numba.njit(cache=True, error_model="numpy")
def _loop(observed, X, w, cameras, settings):
    """Every problem: the shape of its object points (:func:`_shape`), its starts (DLT where the points are not
    coplanar to rounding, homography where they are nearly planar), their misfits, then :func:`_select`."""
    m, n = X.shape[0], X.shape[1]
    status, slot, iterations = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    converged = np.zeros(m, dtype=np.bool_)
    x, v, Q = np.full((m, 12), _NAN), np.full((m, 2 * n), _NAN), np.full((m, 12, 12), _NAN)
    vtpv, last = np.full(m, _NAN), np.full(m, _NAN)
    rays, plane = np.empty((n, 2)), np.empty((n, 2))  # ray directions (x, y, -1) of the corrected image points
    starts, misfit, front = np.empty((2, 12)), np.empty(2), np.zeros(2, dtype=np.bool_)
    P, H, E, mean, shape = np.empty((3, 4)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(12)
    vk, Qk, xk = np.empty(2 * n), np.empty((12, 12)), np.empty(12)
    planar_thickness, determined_ratio, resolved = settings[0], settings[1], settings[2]
    for p in range(m if n >= 6 else 0):  # fewer points: P3P, the numpy path
        f, x0, y0 = cameras[p, 0], cameras[p, 1], cameras[p, 2]
        for i in range(n):
            rays[i, 0] = (observed[p, i, 0] - x0) / f
            rays[i, 1] = (observed[p, i, 1] - y0) / f
        if not _shape(X[p], shape):
            continue
        for i in range(12):
            starts[0, i], starts[1, i] = _NAN, _NAN
        if shape[2] > 1e-12 * shape[0]:  # not coplanar to rounding (where the DLT is not determined)
            if _null_vector(X[p], rays, P, determined_ratio, resolved):
                _dlt_pose(P, starts[0])
        if shape[2] < planar_thickness * shape[0]:
            _plane(X[p], shape, E, mean, plane)
            _null_vector(plane, rays, H, 0.0, 0.0)
            _homography_pose(H, rays, plane, E, mean, starts[1])
        for k in range(2):
            misfit[k], front[k] = math.inf, False
            if _finite(starts[k]):
                misfit[k], front[k] = _misfit(starts[k], observed[p], X[p], w[p], f, x0, y0)
        if front[0] or front[1]:  # else P3P is needed: the numpy path
            status[p], slot[p], vtpv[p], iterations[p], converged[p], last[p] = _select(
                observed[p], X[p], w[p], cameras[p], settings, starts, misfit, front, vk, Qk, xk, v[p], Q[p], x[p])
    return status, slot, x, v, Q, vtpv, iterations, converged, last


def resection(observed, object_points, weights, cameras, constants, options):
    """The compiled resection of a flat batch: ``observed`` (m, n, 2) corrected image coordinates,
    ``object_points`` (m, n, 3), ``weights`` (m, n, 2), ``cameras`` (m, 3) = (f, x0, y0) of each problem, the
    thresholds ``constants`` (planar thickness, DLT determined ratio and resolution, pruning factor) and the
    engine's options. Returns status (m,) (1 solved, 0 left to the numpy path), the start slot, x (m, 12),
    residuals (m, 2n), cofactor (m, 12, 12), vtpv, iterations, converged and last |dx| (NaN and 0 where the
    numpy path takes over)."""
    def c(a):  # one specialisation: writable, C-contiguous float64
        return a if a.dtype == float and a.flags.c_contiguous and a.flags.writeable else np.array(a, float, order="C")

    settings = np.array((*constants, options.max_iterations, options.step_tolerance), dtype=float)
    return _loop(c(observed), c(object_points), c(weights), cameras, settings)
