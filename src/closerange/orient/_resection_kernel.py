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
and explains. Cached on disk (``cache=True``): a new process loads it
(about half a second with numba's import) instead of compiling it (about 40
s on this project's 2-core machine; the helpers called from one place are
inlined, as numba optimises every compiled function again with all it calls).
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["resection"]

_EPS = np.finfo(float).eps


def _jit(function):
    """A helper of the compiled loop: no Python wrapper to compile (it is called from compiled code only)."""
    return numba.njit(cache=True, error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)(function)


def _once(function):
    """A helper called from one place: inlined there (numba optimises each compiled function again with all it
    calls, so a shallower call tree compiles faster)."""
    return numba.njit(inline="always", error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True)(function)



@_jit
def _lu_solve(M, B):
    """Solve M X = B (in place on copies) by Gaussian elimination with partial pivoting; (X, ok)."""
    n = M.shape[0]
    A = M.copy()
    X = B.copy()
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if not A[p, k] != 0.0:  # zero or NaN pivot
            return X, False
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
            for j in range(X.shape[1]):
                X[k, j], X[p, j] = X[p, j], X[k, j]
        for i in range(k + 1, n):
            m = A[i, k] / A[k, k]
            if m != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= m * A[k, j]
                for j in range(X.shape[1]):
                    X[i, j] -= m * X[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(X.shape[1]):
            s = X[k, j]
            for i in range(k + 1, n):
                s -= A[k, i] * X[i, j]
            X[k, j] = s / A[k, k]
    return X, True


@_jit
def _det3(M):
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]) - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


@_jit
def _orthonormalize(M):
    """Nearest rotation to M with det M > 0: its orthogonal polar factor, by Newton's iteration with
    determinant scaling (Higham 1986); NaN where det M <= 0 (the numpy path decides there)."""
    X = M.copy()
    Y = np.empty((3, 3))
    for _ in range(30):
        det = _det3(X)
        if not det > 0:
            return np.full((3, 3), np.nan)
        gamma = det ** (-1.0 / 3.0)
        for i in range(3):  # Y = X^-T = cofactors / det
            for j in range(3):
                i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
                Y[i, j] = (X[i1, j1] * X[i2, j2] - X[i1, j2] * X[i2, j1]) / det
        change = 0.0
        for i in range(3):
            for j in range(3):
                new = 0.5 * (gamma * X[i, j] + Y[i, j] / gamma)
                change += (new - X[i, j]) ** 2
                X[i, j] = new
        if change <= 1e-30:
            break
    return X


@_jit
def _inverse_iteration(G, shift, v, tolerance, steps):
    """The eigenvector of the symmetric positive semi-definite G nearest to 0 by inverse iteration on
    G + shift I (Cholesky) from v, until the unit vector moves by at most ``tolerance`` (``steps`` at most);
    (Rayleigh quotient, vector)."""
    n = G.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = G[j, j] + shift
        for k in range(j):
            s -= L[j, k] ** 2
        if not s > 0:
            return np.nan, v
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            t = G[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    y = np.empty(n)
    w = np.empty(n)
    for _ in range(steps):
        for i in range(n):  # w = (L L^T)^-1 v, normalised, with the sign of v
            s = v[i]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k, i] * w[k]
            w[i] = s / L[i, i]
        norm, dot = 0.0, 0.0
        for i in range(n):
            norm += w[i] * w[i]
            dot += w[i] * v[i]
        norm = np.sqrt(norm) if dot >= 0 else -np.sqrt(norm)
        change = 0.0
        for i in range(n):
            w[i] /= norm
            change += (w[i] - v[i]) ** 2
            v[i] = w[i]
        if change <= tolerance * tolerance:
            break
    quotient = 0.0
    for i in range(n):
        for k in range(n):
            quotient += v[i] * G[i, k] * v[k]
    return quotient, v


@_once
def _smallest(G):
    """The two smallest eigenvalues of the Gram matrix G, the eigenvector of the smallest and the largest
    eigenvalue: what :func:`closerange.orient.dlt.homogeneous_dlt` takes from ``eigh``. The smallest pair to
    convergence; the other two, which only enter the tests of a determined DLT (factors 10 and 1e-8 in the
    singular values), to about 1 % (at most ten steps of inverse and of power iteration; an estimate from
    above)."""
    n = G.shape[0]
    trace = 0.0
    for i in range(n):
        trace += G[i, i]
    v = np.empty(n)
    for i in range(n):
        v[i] = 1.0 + 0.1 * i
    v /= np.sqrt(np.sum(v * v))
    shift = 1e-14 * trace
    first, v = _inverse_iteration(G, shift, v, 1e-15, 60)
    deflated = G.copy()  # v moves to the top of the spectrum
    other = np.empty(n)
    for i in range(n):
        other[i] = 1.0 - 0.1 * i
        for k in range(n):
            deflated[i, k] += trace * v[i] * v[k]
    other -= np.sum(other * v) * v
    second, _ = _inverse_iteration(deflated, shift, other / np.sqrt(np.sum(other * other)), 1e-2, 10)
    u = np.ones(n) / np.sqrt(n)
    w = np.empty(n)
    largest = 0.0
    for _ in range(10):
        previous, largest = largest, 0.0
        for i in range(n):
            w[i] = 0.0
            for k in range(n):
                w[i] += G[i, k] * u[k]
            largest += u[i] * w[i]
        norm = np.sqrt(np.sum(w * w))
        for i in range(n):
            u[i] = w[i] / norm
        if abs(largest - previous) <= 1e-2 * largest:
            break
    return first, second, largest, v


@_jit
def _null_vector(source, target):
    """Hartley-conditioned linear DLT (target, 1) ~ P (source, 1) from the Gram matrix of the design matrix:
    P (3, d + 1) with the conditioning undone, and the largest and two smallest singular values."""
    n, d = source.shape
    k = d + 1
    ms, mt = np.zeros(d), np.zeros(2)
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
        ss += np.sqrt(a)
        st += np.sqrt(b)
    ss = np.sqrt(d) / (ss / n)
    st = np.sqrt(2.0) / (st / n)
    G = np.zeros((3 * k, 3 * k))
    row = np.zeros(3 * k)
    for i in range(n):
        for a in range(2):
            t = (target[i, a] - mt[a]) * st
            row[:] = 0.0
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
    first, second, largest, null = _smallest(G)
    sv = np.sqrt(np.maximum(np.array([largest, second, first]), 0.0))  # the largest, the two smallest
    P = np.empty((3, k))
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
    return P, sv


@_once
def _start_dlt(rays, X, determined_ratio, resolved):
    P, sv = _null_vector(X, rays)
    P[2] *= -1.0
    if _det3(P[:, :3]) < 0:
        P *= -1.0
    R = _orthonormalize(P[:, :3]).T
    null = np.empty(4)
    minor = np.empty((3, 3))
    for j in range(4):
        for c in range(3):
            minor[:, c] = P[:, c + (c >= j)]
        null[j] = (-1.0 if j % 2 else 1.0) * _det3(minor)
    center = null[:3] / null[3]
    ok = sv[-2] > determined_ratio * sv[-1] and sv[-2] > resolved * sv[0]
    return R, center, ok


@_once
def _start_homography(rays, X, Vt):
    n = X.shape[0]
    mean = np.zeros(3)
    for i in range(n):
        for j in range(3):
            mean[j] += X[i, j] / n
    E = np.empty((3, 3))
    E[:, 0], E[:, 1], E[:, 2] = Vt[0], Vt[1], _cross(Vt[0], Vt[1])
    plane = np.zeros((n, 2))
    for i in range(n):
        for a in range(2):
            for j in range(3):
                plane[i, a] += (X[i, j] - mean[j]) * E[j, a]
    H, _ = _null_vector(plane, rays)
    H[2] *= -1.0
    total = 0.0
    for i in range(n):
        for a in range(3):
            r = rays[i, a] if a < 2 else -1.0
            total += r * (H[a, 0] * plane[i, 0] + H[a, 1] * plane[i, 1] + H[a, 2])
    if total < 0:
        H *= -1.0
    h1, h2, h3 = H[:, 0].copy(), H[:, 1].copy(), H[:, 2].copy()
    s = 0.5 * (np.sqrt(np.sum(h1**2)) + np.sqrt(np.sum(h2**2)))
    M = np.empty((3, 3))
    M[:, 0], M[:, 1], M[:, 2] = h1 / s, h2 / s, _cross(h1, h2) / s**2
    R = _mul3(E, _orthonormalize(M).T)
    center = mean.copy()
    for i in range(3):
        for j in range(3):
            center[i] -= R[i, j] * h3[j] / s
    return R, center


@_jit
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@_jit
def _mul3(A, B):
    C = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                C[i, j] += A[i, k] * B[k, j]
    return C


@_once
def _linearize(x, observed, X, w, f, pp, N, g, l):
    """The model's misclosures l (2n,), N = A^T P A and g = A^T P l (ResectionModel, eqs. 1, 5); the largest depth."""
    N[:] = 0.0
    g[:] = 0.0
    A = np.zeros(12)
    D = np.empty(3)
    u = np.empty(3)
    deepest = -np.inf
    for i in range(X.shape[0]):
        for j in range(3):
            D[j] = X[i, j] - x[j]
        for k in range(3):
            u[k] = D[0] * x[3 + k] + D[1] * x[6 + k] + D[2] * x[9 + k]  # u = R^T D
        zbar = u[2]
        deepest = max(deepest, zbar)
        for a in range(2):
            reduced = u[a] * (-f / zbar)
            # coef = f e_a + reduced e_2; d/d centre_j = sum_k coef_k R[j, k] / zbar; d/d R[j, k] = -D_j coef_k / zbar
            for j in range(3):
                A[j] = (f / zbar) * x[3 + 3 * j + a] + (reduced / zbar) * x[3 + 3 * j + 2]
                A[3 + 3 * j + a] = (D[j] / -zbar) * f
                A[3 + 3 * j + 1 - a] = 0.0
                A[3 + 3 * j + 2] = (D[j] / -zbar) * reduced
            la = observed[i, a] - (reduced + pp[a])
            l[2 * i + a] = la
            p = w[i, a]
            for r in range(12):
                par = p * A[r]
                g[r] += par * la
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


_PAIR_J = np.array([0, 1, 2, 0, 0, 1])  # the orthogonality conditions col_j . col_k (rotation.orthogonality)
_PAIR_K = np.array([0, 1, 2, 1, 2, 2])


@_jit
def _bordered(N, g, x, inverse):
    """One equilibrated bordered solve with the six orthogonality conditions (lsq._solve): (dx, Q, bad)."""
    C = np.zeros((6, 12))
    W = np.empty(6)
    for r in range(6):
        j, k = _PAIR_J[r], _PAIR_K[r]
        W[r] = -1.0 if j == k else 0.0
        for i in range(3):
            W[r] += x[3 + 3 * i + j] * x[3 + 3 * i + k]
            C[r, 3 + 3 * i + j] += x[3 + 3 * i + k]
            C[r, 3 + 3 * i + k] += x[3 + 3 * i + j]
    floor = 0.0
    for i in range(12):
        floor = max(floor, abs(N[i, i]))
    floor *= 1e-12
    s = np.empty(18)
    for i in range(12):
        diag = abs(N[i, i])
        s[i] = 1.0 / np.sqrt(diag if diag > floor else (floor if floor > 0 else 1.0))
    for r in range(6):
        e = 0.0
        for i in range(12):
            e += (C[r, i] * s[i]) ** 2
        e = np.sqrt(e)
        s[12 + r] = 1.0 / (e if e > 0 else 1.0)
    M = np.zeros((18, 18))
    M[:12, :12] = N
    M[12:, :12] = C
    M[:12, 12:] = C.T
    rhs = np.empty((18, 1))
    rhs[:12, 0] = g
    rhs[12:, 0] = -W
    for i in range(18):
        rhs[i, 0] *= s[i]
        for j in range(18):
            M[i, j] *= s[i] * s[j]
    Q = np.full((12, 12), np.nan)
    if inverse:
        Minv, ok = _lu_solve(M, np.eye(18))
        sol = Minv @ rhs
        if ok:
            ok = 1.0 / (_norm1(M) * _norm1(Minv)) >= 1e3 * _EPS
    else:
        sol, ok = _lu_solve(M, rhs)
    for i in range(18):
        ok = ok and np.isfinite(sol[i, 0])
    dx = np.zeros(12)
    if ok:
        dx = sol[:12, 0] * s[:12]
        if inverse:
            for i in range(12):
                for j in range(12):
                    Q[i, j] = Minv[i, j] * s[i] * s[j]
    return dx, Q, not ok


@_once
def _adjust(x0, observed, X, w, f, pp, max_iterations, tol, v, Q):
    """The engine's iteration (lsq.adjust) for one problem; fills v (2n,) and Q; returns
    (x, vtpv, iterations, converged, last, singular, deepest)."""
    x = x0.copy()
    N = np.empty((12, 12))
    g = np.empty(12)
    l = np.empty(2 * X.shape[0])
    iterations, converged, singular, last = 0, False, False, np.nan
    deepest = 0.0
    for it in range(max_iterations + 1):
        deepest = _linearize(x, observed, X, w, f, pp, N, g, l)
        if it == max_iterations or converged or singular:
            break
        dx, _, bad = _bordered(N, g, x, False)
        step = np.sqrt(np.sum(dx * dx))
        if bad or not np.isfinite(step):
            singular = True
            break
        x += dx
        last = step
        iterations += 1
        converged = step <= tol * (np.sqrt(np.sum(x * x)) + tol)
    _, Qx, bad = _bordered(N, g, x, True)
    singular = singular or bad
    Q[:] = Qx
    vtpv = 0.0
    for i in range(X.shape[0]):
        for a in range(2):
            v[2 * i + a] = -l[2 * i + a]
            vtpv += w[i, a] * l[2 * i + a] ** 2
    return x, vtpv, iterations, converged and not singular, last, singular, deepest


@_once
def _misfit(x, observed, X, w, f, pp):
    """(v^T P v of the start, all points in front)."""
    total, front = 0.0, True
    u = np.empty(3)
    for i in range(X.shape[0]):
        for k in range(3):
            u[k] = ((X[i, 0] - x[0]) * x[3 + k] + (X[i, 1] - x[1]) * x[6 + k]) + (X[i, 2] - x[2]) * x[9 + k]
        front = front and u[2] < 0
        for a in range(2):
            r = observed[i, a] - (u[a] * (-f / u[2]) + pp[a])
            total += w[i, a] * r * r
    return total, front


@_jit
def _pack(x, R, center):
    """x = (centre, R row-major)."""
    for i in range(3):
        x[i] = center[i]
        for j in range(3):
            x[3 + 3 * i + j] = R[i, j]


@_once
def _problem(observed, X, w, f, pp, sv, Vt, constants, max_iterations, tol, v, Q, x_out):
    """One problem: (status, start slot, vtpv, iterations, converged, last); status 1 = solved, 0 = left to numpy."""
    planar_thickness, determined_ratio, resolved, prune = constants
    n = X.shape[0]
    rays = np.empty((n, 2))  # ray directions (x, y, -1) of the corrected image coordinates
    for i in range(n):
        for a in range(2):
            rays[i, a] = (observed[i, a] - pp[a]) / f
    if n < 6:  # P3P: the numpy path
        return 0, -1, np.nan, 0, False, np.nan
    starts = np.full((2, 12), np.nan)
    if sv[2] > 1e-12 * sv[0]:  # coplanar to rounding: the DLT is not determined (and pruned where it passed)
        R, center, ok = _start_dlt(rays, X, determined_ratio, resolved)
        if ok:
            _pack(starts[0], R, center)
    if sv[2] < planar_thickness * sv[0]:
        R, center = _start_homography(rays, X, Vt)
        _pack(starts[1], R, center)
    misfit = np.full(2, np.inf)
    front = np.zeros(2, dtype=np.bool_)
    for k in range(2):
        if np.isfinite(starts[k]).all():
            misfit[k], front[k] = _misfit(starts[k], observed, X, w, f, pp)
            if not np.isfinite(misfit[k]):
                misfit[k] = np.inf
    if not front.any():
        return 0, -1, np.nan, 0, False, np.nan  # P3P needed: the numpy path
    best_all, best_front = min(misfit[0], misfit[1]), np.inf
    for k in range(2):
        if front[k]:
            best_front = min(best_front, misfit[k])
    chosen, key_front, key_converged, key_score = -1, 2, 2, np.inf
    vk = np.empty_like(v)
    Qk = np.empty_like(Q)
    result = (np.nan, 0, False, np.nan)
    for k in range(2):
        computed = np.isfinite(misfit[k])
        if not (computed and (misfit[k] <= prune * best_all or (front[k] and misfit[k] <= prune * best_front))):
            continue
        x, vtpv, iterations, converged, last, singular, deepest = _adjust(
            starts[k], observed, X, w, f, pp, max_iterations, tol, vk, Qk)
        in_front = 0 if deepest < 0 and not singular else 1
        rank = 0 if converged else 1
        score = vtpv if np.isfinite(vtpv) and not singular else np.inf
        if (in_front, rank) < (key_front, key_converged) or (
                (in_front, rank) == (key_front, key_converged) and score < key_score):
            key_front, key_converged, key_score, chosen = in_front, rank, score, k
            v[:], Q[:], x_out[:] = vk, Qk, x
            result = (vtpv, iterations, converged, last)
    if chosen < 0 or key_front != 0:  # failed or behind: the numpy path explains
        return 0, -1, np.nan, 0, False, np.nan
    return 1, chosen, result[0], result[1], result[2], result[3]


@numba.njit(cache=True, error_model="numpy")
def _loop(observed, X, w, cameras, shapes, settings):
    m, n = X.shape[:2]
    status = np.zeros(m, dtype=np.int64)
    slot = np.full(m, -1, dtype=np.int64)
    x = np.full((m, 12), np.nan)
    v = np.full((m, 2 * n), np.nan)
    Q = np.full((m, 12, 12), np.nan)
    vtpv, last = np.full(m, np.nan), np.full(m, np.nan)
    iterations = np.zeros(m, dtype=np.int64)
    converged = np.zeros(m, dtype=np.bool_)
    constants = (settings[0], settings[1], settings[2], settings[3])
    max_iterations, tol = int(settings[4]), settings[5]
    for p in range(m):
        status[p], slot[p], vtpv[p], iterations[p], converged[p], last[p] = _problem(
            observed[p], X[p], w[p], cameras[p, 0], cameras[p, 1:], shapes[p, :3], shapes[p, 3:].reshape(3, 3),
            constants, max_iterations, tol, v[p], Q[p], x[p])
    return status, slot, x, v, Q, vtpv, iterations, converged, last


def resection(observed, object_points, weights, f, pp, sv, Vt, constants, options):
    """The compiled resection of a flat batch: ``observed`` (m, n, 2) corrected image
    coordinates, ``object_points`` (m, n, 3), ``weights`` (m, n, 2), ``f`` (m,), ``pp`` (m, 2), the singular
    values (m, 3) and vectors (m, 3, 3) of the centred object points, the thresholds ``constants``
    (planar thickness, DLT determined ratio and resolution, pruning factor) and the engine's options.
    Returns status (m,) (1 solved, 0 left to the numpy path), the start slot, x (m, 12), residuals
    (m, 2n), cofactor (m, 12, 12), vtpv, iterations, converged and last |dx|."""
    def c(a):  # one specialisation: writable, C-contiguous float64
        return np.require(a, dtype=float, requirements=("C", "W"))

    m = len(object_points)
    cameras = np.empty((m, 3))  # packed: numba's dispatch costs per argument
    cameras[:, 0], cameras[:, 1:] = f, pp
    shapes = np.empty((m, 12))
    shapes[:, :3], shapes[:, 3:] = sv, np.reshape(Vt, (m, 9))
    settings = np.array(tuple(constants) + (options.max_iterations, options.step_tolerance), dtype=float)
    return _loop(c(observed), c(object_points), c(weights), cameras, shapes, settings)
