"""Compiled (numba) kernels of one problem's iteration: the blocks of the normal equations, the reduced system.

The same sums as the numpy path of :mod:`.normal` and :mod:`.schur` (equal to
rounding, which the tests check), without the per-observation temporaries:

* :func:`normal_blocks`: one pass over the observations, ``J_c^T W J_c`` and
  ``J_c^T W l`` summed per group of observations (an image), ``J_p^T W J_p``
  and ``J_p^T W l`` per point, ``E_o = J_c^T W J_p`` per observation;
* :func:`reduce`: one pass over the points, each
  point's damped block ``V_i`` inverted (closed form, the adjugate),
  ``T_o = E_o V_i^-1`` for its observations and ``U - sum T_o E_o'^T``
  accumulated into the dense reduced matrix (Triggs et al. 2000, sec. 6.1),
  without an index: through contiguous q x q blocks when every image's
  columns are a run (BAL, one state per image), straight otherwise;
* :func:`coupling`: ``sum_o E_o^T dx_c`` per point, for the back-substitution;
* :func:`border`: ``sum_o E_o H_i`` at the outer columns, the inner constraints' border of the reduced
  system;
* :func:`pair_products`: the sparse path's ``sum T_o E_o'^T`` per pair of groups (the pairs point by point,
  so the observations read are close together; splitting them over threads was measured slower on 2
  cores: the loop is bound by memory).

Used on a single problem when numba is installed (``Options.kernel``;
:func:`closerange.bundle.schur.compiled_kernels` says when), into arrays kept from one iteration to the
next (:func:`closerange.bundle.schur.kept`). Compiled once and
cached on disk (``cache=True``); importing this module imports numba.
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["normal_blocks", "reduce", "coupling", "border", "pair_products"]


@numba.njit(cache=True)
def normal_blocks(Jc, Jp, w, l, group, point, U, b_g, N, b_p, E):
    """U (g, q, q), J_c^T W l per group (g, q), N_pp (n, 3, 3), b_p (n, 3), E (k, q, 3) into these arrays (any
    values on entry) from the Jacobians Jc (k, 2, q), Jp (k, 2, 3), the weights w (k, 2) and l = -v (k, 2)."""
    k, q = Jc.shape[0], Jc.shape[2]
    n_groups = U.shape[0]
    U[:] = 0.0
    b_g[:] = 0.0
    N[:] = 0.0
    b_p[:] = 0.0
    for o in range(k):
        g, i = group[o], point[o]
        w0, w1, l0, l1 = w[o, 0], w[o, 1], l[o, 0], l[o, 1]
        for a in range(q):
            x0, x1 = Jc[o, 0, a] * w0, Jc[o, 1, a] * w1
            for b in range(a, q):
                U[g, a, b] += x0 * Jc[o, 0, b] + x1 * Jc[o, 1, b]
            b_g[g, a] += x0 * l0 + x1 * l1
            for c in range(3):
                E[o, a, c] = x0 * Jp[o, 0, c] + x1 * Jp[o, 1, c]
        for c in range(3):
            y0, y1 = Jp[o, 0, c] * w0, Jp[o, 1, c] * w1
            for d in range(3):
                N[i, c, d] += y0 * Jp[o, 0, d] + y1 * Jp[o, 1, d]
            b_p[i, c] += y0 * l0 + y1 * l1
    for g in range(n_groups):  # the lower triangle of the symmetric U
        for a in range(q):
            for b in range(a):
                U[g, a, b] = U[g, b, a]
    return U, b_g, N, b_p, E


@numba.njit(cache=True)
def _damped_inverse(N, lam, V, out):
    """The inverse of the point block ``N`` damped as ``N_ii (1 + lam)`` into out (its adjugate over its
    determinant), V a 3 x 3 buffer; False where the determinant is not above 1e-12 times the diagonal's
    product (the numpy path's test)."""
    for c in range(3):
        for d in range(3):
            V[c, d] = N[c, d]
        V[c, c] += lam * N[c, c]
    c00 = V[1, 1] * V[2, 2] - V[1, 2] * V[2, 1]
    c01 = V[0, 2] * V[2, 1] - V[0, 1] * V[2, 2]
    c02 = V[0, 1] * V[1, 2] - V[0, 2] * V[1, 1]
    det = V[0, 0] * c00 + V[1, 0] * c01 + V[2, 0] * c02
    if not abs(det) > 1e-12 * abs(V[0, 0] * V[1, 1] * V[2, 2]):
        return False
    inv = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = c00 * inv, c01 * inv, c02 * inv
    out[1, 0] = (V[1, 2] * V[2, 0] - V[1, 0] * V[2, 2]) * inv
    out[1, 1] = (V[0, 0] * V[2, 2] - V[0, 2] * V[2, 0]) * inv
    out[1, 2] = (V[0, 2] * V[1, 0] - V[0, 0] * V[1, 2]) * inv
    out[2, 0] = (V[1, 0] * V[2, 1] - V[1, 1] * V[2, 0]) * inv
    out[2, 1] = (V[0, 1] * V[2, 0] - V[0, 0] * V[2, 1]) * inv
    out[2, 2] = (V[0, 0] * V[1, 1] - V[0, 1] * V[1, 0]) * inv
    return True


@numba.njit(cache=True)
def _buffers(N, starts, q, b_c):
    """The arrays of a pass over the points: D (n, 3, 3), the buffers T (most, q, 3), Et (most, 3, q), V (3, 3)
    and the right-hand side r (P + 1,) = (b_c, 0)."""
    n, P = N.shape[0], b_c.shape[0]
    most = 0
    for i in range(n):
        if starts[i + 1] - starts[i] > most:
            most = starts[i + 1] - starts[i]
    r = np.zeros(P + 1)
    for a in range(P):
        r[a] = b_c[a]
    return np.empty((n, 3, 3)), np.empty((most, q, 3)), np.empty((most, 3, q)), np.empty((3, 3)), r


@numba.njit(cache=True)
def _point(i, N, lam, E, b_p, order, starts, point_free, group, group_cols, D, T, Et, V, r):
    """Point i: its damped block inverted into D[i]; if it is free, ``T_j = E_o V^-1`` and ``E_o^T`` of its
    observations into the buffers and ``- T_j b_p`` into r. Returns -1 when its block is singular, else the
    number of its observations to sum (0: a fixed point)."""
    if not _damped_inverse(N[i], lam, V, D[i]):
        return -1
    if not point_free[i]:
        return 0
    Vi, q, count = D[i], E.shape[1], starts[i + 1] - starts[i]
    for j in range(count):
        o = order[starts[i] + j]
        cols = group_cols[group[o]]
        for a in range(q):
            e0, e1, e2 = E[o, a, 0], E[o, a, 1], E[o, a, 2]
            Et[j, 0, a], Et[j, 1, a], Et[j, 2, a] = e0, e1, e2
            t0 = e0 * Vi[0, 0] + e1 * Vi[1, 0] + e2 * Vi[2, 0]
            t1 = e0 * Vi[0, 1] + e1 * Vi[1, 1] + e2 * Vi[2, 1]
            t2 = e0 * Vi[0, 2] + e1 * Vi[1, 2] + e2 * Vi[2, 2]
            T[j, a, 0], T[j, a, 1], T[j, a, 2] = t0, t1, t2
            r[cols[a]] -= t0 * b_p[i, 0] + t1 * b_p[i, 1] + t2 * b_p[i, 2]
    return count


@numba.njit(cache=True)
def reduce(U, group_cols, group, E, N, lam, b_p, b_c, order, starts, sequence, point_free, base, S, blocks):
    """The reduced matrix ``S`` (P + 1, P + 1; the last row and column are the held parameters'), its
    right-hand side ``r`` (P + 1,), the inverse damped point blocks ``D`` (n, 3, 3) and -1, or the index of a
    point whose block is singular (then S, r, D are incomplete).

    ``N`` (n, 3, 3) undamped; ``order``, ``starts``: the observations point by point; ``sequence``: the
    order in which the points are taken (any, the sums are the same to rounding). Each point's
    ``- T_j E_j'^T`` (halved for j = j') goes, when every group's columns are ``base .. base + q - 1``
    (``base`` (g,), BAL: one state per image), to the (g, g, q, q) array ``blocks`` (each pair's q x q block
    contiguous in memory: a reduced matrix larger than the caches is otherwise written row by row, a page
    apart), and ``S = S_half + S_half^T + U`` from it at the end (U symmetric, as :func:`normal_blocks` makes
    it); for any columns (``base`` empty, ``blocks`` unused) straight into ``S``. ``S`` and ``blocks``:
    zeroed arrays to fill (kept from one iteration to the next by the caller)."""
    q = group_cols.shape[1]
    runs = base.shape[0] > 0
    D, T, Et, V, r = _buffers(N, starts, q, b_c)
    for i in sequence:
        count = _point(i, N, lam, E, b_p, order, starts, point_free, group, group_cols, D, T, Et, V, r)
        if count < 0:
            return S, r, D, i
        obs = order[starts[i]:starts[i] + count]
        for j1 in range(count):
            for j2 in range(j1, count):
                half = 0.5 if j1 == j2 else 1.0
                g1, g2 = group[obs[j1]], group[obs[j2]]
                if runs:
                    _subtract(blocks[g1, g2], half, T[j1], Et[j2])
                else:
                    _subtract_at(S, group_cols[g1], group_cols[g2], half, T[j1], Et[j2])
    if runs:
        _assemble_runs(S, blocks, U, base)
    else:
        _assemble_any(S, U, group_cols)
    return S, r, D, -1


@numba.njit(cache=True)
def _subtract(block, half, T, Et):
    """``block -= half T Et`` (q x q, T q x 3, Et 3 x q)."""
    q = T.shape[0]
    e0, e1, e2 = Et[0], Et[1], Et[2]
    for a in range(q):
        t0, t1, t2 = half * T[a, 0], half * T[a, 1], half * T[a, 2]
        row = block[a]
        for b in range(q):
            row[b] -= t0 * e0[b] + t1 * e1[b] + t2 * e2[b]


@numba.njit(cache=True)
def _subtract_at(S, rows, cols, half, T, Et):
    """``S[rows, cols] -= half T Et``."""
    q = T.shape[0]
    e0, e1, e2 = Et[0], Et[1], Et[2]
    for a in range(q):
        t0, t1, t2 = half * T[a, 0], half * T[a, 1], half * T[a, 2]
        row = S[rows[a]]
        for b in range(q):
            row[cols[b]] -= t0 * e0[b] + t1 * e1[b] + t2 * e2[b]


@numba.njit(cache=True)
def _assemble_runs(S, blocks, U, base):
    """``S += blocks + blocks^T + U`` (blockwise: each pair of groups read once)."""
    g, q = U.shape[0], U.shape[1]
    for g1 in range(g):
        r0 = base[g1]
        for g2 in range(g1, g):
            c0, A, At = base[g2], blocks[g1, g2], blocks[g2, g1]
            for a in range(q):
                for b in range(q):
                    s = A[a, b] + At[b, a]
                    if g1 == g2:
                        s += U[g1, a, b]
                    S[r0 + a, c0 + b] += s
                    if g1 != g2:
                        S[c0 + b, r0 + a] += s


@numba.njit(cache=True)
def _assemble_any(S, U, group_cols):
    """``S = S + S^T + U`` for S holding the halved sums at any columns."""
    g, q = group_cols.shape
    for h in range(g):
        for a in range(q):
            row = S[group_cols[h, a]]
            for b in range(q):
                row[group_cols[h, b]] += 0.5 * U[h, a, b]
    for a in range(S.shape[0]):  # S_half + S_half^T
        S[a, a] *= 2.0
        for b in range(a):
            s = S[a, b] + S[b, a]
            S[a, b] = s
            S[b, a] = s


@numba.njit(cache=True)
def coupling(E, d_cam, cols, point, n_points):
    """``sum_o E_o^T d_cam[cols_o]`` per point (n, 3); ``d_cam`` (P + 1,) ends with the held parameters' 0."""
    out = np.zeros((n_points, 3))
    for o in range(E.shape[0]):
        i = point[o]
        for a in range(E.shape[1]):
            d = d_cam[cols[o, a]]
            out[i, 0] += E[o, a, 0] * d
            out[i, 1] += E[o, a, 1] * d
            out[i, 2] += E[o, a, 2] * d
    return out


@numba.njit(cache=True)
def border(E, H, cols, point, size):
    """``sum_o E_o H_i`` (size, d) at the columns ``cols`` (k, q) of each observation, ``H`` (n, 3, d) the
    points' ``V_i^-1 G_i``."""
    d = H.shape[2]
    out = np.zeros((size, d))
    for o in range(E.shape[0]):
        h = H[point[o]]
        for a in range(E.shape[1]):
            row = out[cols[o, a]]
            e0, e1, e2 = E[o, a, 0], E[o, a, 1], E[o, a, 2]
            for t in range(d):
                row[t] += e0 * h[0, t] + e1 * h[1, t] + e2 * h[2, t]
    return out


@numba.njit(cache=True)
def pair_products(T, Et, first, second, group, n_groups):
    """(pair groups, q, q): ``sum T_o E_o'^T`` over the pairs ``(first, second)`` of each pair group, from T
    (k, q, 3) and ``Et`` = E^T (k, 3, q)."""
    q = T.shape[1]
    out = np.zeros((n_groups, q, q))
    for idx in range(first.shape[0]):
        f = first[idx]
        e0, e1, e2 = Et[second[idx], 0], Et[second[idx], 1], Et[second[idx], 2]
        block = out[group[idx]]
        for a in range(q):
            t0, t1, t2 = T[f, a, 0], T[f, a, 1], T[f, a, 2]
            row = block[a]
            for b in range(q):
                row[b] += t0 * e0[b] + t1 * e1[b] + t2 * e2[b]
    return out
