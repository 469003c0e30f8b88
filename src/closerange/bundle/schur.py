"""The Schur complement: elimination of the points, the reduced system, its solution, back-substitution.

The point blocks ``V_i`` are 3 x 3 and block diagonal.
With ``E_o = J_c,o^T W_o J_p,o`` (q x 3) and ``T_o = E_o V_i^-1`` the reduced
matrix over the outer unknowns is ``S = U - sum_i sum_{o, o' in i} T_o
E_o'^T`` (Triggs et al. 2000, sec. 6.1). It is accumulated in blocks, never
with a Python loop over observations or points: observations with the same
outer columns (an image) form a group, and ``U - T_o E_o^T`` is summed per
group (``np.bincount`` on the group index, :func:`_accumulate`); the
unordered pairs of observations of the same point (``o < o'``, point by
point) are summed per pair of groups (a pair of images), ``T_o E_o'^T`` as
batched matrix products over chunks of pairs (:func:`_pair_products`), and
that sum enters ``S`` with its transpose. The blocks then go into a dense
``S`` or a sparse one. With inner constraints the multipliers ``k`` join the
outer unknowns, coupled to the points through ``G_points``.

On a single problem with numba installed, compiled kernels
(:mod:`._schur_kernels`, :func:`compiled_kernels`) do the same sums point by
point into the dense ``S``; the sparse path sums its pairs with their
``pair_products``.

The reduced system is solved densely (Cholesky, :func:`_cholesky_solve`; LU
when bordered) when it is small or dense, and as a scipy.sparse matrix when
it is large and sparse: CHOLMOD (scikit-sparse) where it is installed, else
SuperLU (:func:`scipy.sparse.linalg.splu`), which is exact too but slower
(``Options.linear_solver``: ``"auto"``, ``"dense"``, ``"sparse"``). Every
system is equilibrated (Jacobi scaling) first. scipy is imported only where
it is used (large dense systems, the sparse path), so that a small problem
does not pay for its import.
"""
from __future__ import annotations

import importlib.util

import numpy as np

from .. import lsq
from ..exceptions import DatumDefectError, InputError
from .defects import _raise_defect

_CHUNK = 1 << 22  # values per chunk of pair products (32 MB)
_FLAT = 1 << 22  # values up to which _accumulate sums with one bincount (beyond: one per column, less memory)
_TRIANGLE = 64  # rows per block of the triangular solves
#: unknowns from which the dense Cholesky factorisation is scipy's (LAPACK potrf, 2-5 times faster than numpy's
#: binding above a few hundred unknowns, measured); below, numpy's, so that a small problem does not import scipy
SCIPY_CHOLESKY_FROM = 400
#: observations from which the compiled kernels pay for numba's start in a new process (its import and the first
#: call of the cached kernels, 1-1.5 s on the benchmark machine): ``closerange bal``, which solves one problem in
#: a new process, takes the numpy path below
NUMBA_FROM = 25_000


def sparse_cholesky_available():
    """True if CHOLMOD (scikit-sparse) solves the sparse reduced systems, False if SuperLU does."""
    return _cholmod() is not None


def _cholmod():
    """scikit-sparse's CHOLMOD factorisation and its error, or None where it is not installed (imported on
    every call: once imported, a look-up in ``sys.modules``)."""
    try:
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, cholesky
    except ImportError:  # pragma: no cover - depends on the machine
        return None
    return cholesky, CholmodNotPositiveDefiniteError


def kept(store, name, shape):
    """The array ``store[name]`` of ``shape`` (float, its values left as they are), made where it is missing or
    has another shape: the compiled path's arrays kept from one iteration to the next, since each fresh page
    costs a page fault (a third of a new process's solve on ladybug, measured)."""
    array = store.get(name)
    if array is None or array.shape != shape:
        array = store[name] = np.empty(shape)
    return array


def compiled_kernels(net):
    """:mod:`._schur_kernels` for this problem, or None for the numpy path (:func:`use_compiled`)."""
    if not use_compiled(net.options.kernel, net.B):
        return None
    from . import _schur_kernels
    return _schur_kernels


def use_compiled(kernel, B):
    """Whether ``Options.kernel`` asks for the compiled kernels on B problems: ``"auto"`` on a single problem
    where numba is installed, ``"numba"`` on every single problem (an error without numba), ``"numpy"`` and
    batches never."""
    if kernel == "numpy" or B > 1:
        return False
    if importlib.util.find_spec("numba") is None:
        if kernel == "numba":
            raise InputError("kernel='numba' needs numba installed (pip install numba)")
        return False
    return True


def load_libraries(net):
    """Import the scipy modules this solve will call (the sparse path, scipy's Cholesky, numba's kernels,
    whose start imports scipy's BLAS): the solver limits the BLAS threads on entry, and threadpoolctl limits
    only the libraries loaded by then."""
    if net.sparse:
        import scipy.sparse.linalg  # noqa: F401
    elif net.kernels is not None or (net.B == 1 and net.datum is None and net.P >= SCIPY_CHOLESKY_FROM):
        import scipy.linalg  # noqa: F401


def reduce_points(net, system, lam, fictitious=True):
    """Reduced (bordered) system, right-hand side and the pieces for back-substitution: ``(S, r, D_inv, T,
    H)`` with ``T_o = E_o V_i^-1`` for every observation (the covariance needs them); by the compiled kernel
    where the network has them and its reduced system is dense."""
    if net.kernels is not None and not net.sparse:
        S, r, D_inv, H = _reduce_compiled(net, system, lam, fictitious)
        return S, r, D_inv, system.E @ D_inv[:, net.pt], H
    N_pp = system.N_pp
    P = net.P
    if np.any(lam > 0):
        N_pp = N_pp + _diag(lam[:, None, None] * np.diagonal(N_pp, axis1=-2, axis2=-1))
    prior = net.camera_prior if fictitious else 0.0
    D_inv = _inverse_points(N_pp, net)
    T = system.E @ D_inv[:, net.pt]  # E_o V_i^-1, (B, k, q, 3)
    per_group = _accumulate(net.group, (T @ system.b_p[:, net.pt, :, None])[..., 0], len(net.group_cols), net.kept)
    r_c = system.b_c - _accumulate(net.group_cols, per_group, P + 1)[:, :P]
    H, border = _border(net, system, D_inv)
    S = _bordered(_reduced_matrix(net, system, T, lam[:, None] * system.U_diag + prior), border)
    r = r_c if border is None else np.concatenate([r_c, border[2]], axis=1)
    return S, r, D_inv, T, H


def _reduce_compiled(net, system, lam, fictitious=True):
    """:func:`reduce_points` by the compiled kernel (one problem, dense), without T: ``(S, r, D_inv, H)``; S is
    a view of the network's kept reduced matrix (overwritten by the next reduction)."""
    P = net.P
    c = np.ascontiguousarray
    args = (c(system.U[0]), net.group_cols, net.group, c(system.E[0]), c(system.N_pp[0]), float(lam[0]),
            c(system.b_p[0]), c(system.b_c[0]), net.point_order, net.point_starts, net.point_sequence, net.point_free)
    S = kept(net.workspace, "S", (P + 1, P + 1))  # the reduced matrix and its blocks
    S.fill(0.0)
    g, q = net.group_cols.shape
    runs = net.group_base is not None
    blocks = kept(net.workspace, "blocks", (g, g, q, q) if runs else (0, 0, 0, 0))
    blocks.fill(0.0)
    base = net.group_base if runs else np.zeros(0, dtype=net.group_cols.dtype)
    S, r, D_inv, bad = net.kernels.reduce(*args, base, S, blocks)
    if bad >= 0:
        _undetermined(net, 0, bad)
    S, r_c, D_inv = S[None, :P, :P], r[None, :P], D_inv[None]
    if system.outer is not None:
        S += _outer_blocks(net, system.outer[2])[:, :P, :P]
    S[:, np.arange(P), np.arange(P)] += lam[:, None] * system.U_diag + (net.camera_prior if fictitious else 0.0)
    H, border = _border(net, system, D_inv)
    r = r_c if border is None else np.concatenate([r_c, border[2]], axis=1)
    return _bordered(S, border), r, D_inv, H


def _border(net, system, D_inv):
    """With inner constraints: ``H = V^-1 G_p`` and the border of the reduced system ``(S_ck, S_kk, r_k)``;
    else (None, None)."""
    if system.G_p is None:
        return None, None
    B, P = net.B, net.P
    H = D_inv @ system.G_p  # V_i^-1 G_i, (B, n, 3, d)
    d = H.shape[-1]
    if net.kernels is not None:
        c = np.ascontiguousarray
        coupled = net.kernels.border(c(system.E[0]), c(H[0]), net.cols, net.pt, P + 1)[None]
    else:
        coupled = _accumulate(net.cols[:, :, None] * d + np.arange(d), system.E @ H[:, net.pt],
                              (P + 1) * d).reshape(B, P + 1, d)
    S_ck = system.G_c - coupled[:, :P]
    S_kk = -(np.swapaxes(system.G_p, -1, -2) @ H).sum(axis=1)
    r_k = -(np.swapaxes(H, -1, -2) @ system.b_p[..., None])[..., 0].sum(axis=1)
    return H, (S_ck, S_kk, r_k)


def solve_step(net, system, lam):
    """The corrections ``(d_cam (B, P), d_pt (B, n, 3))`` of one (damped) step."""
    if net.kernels is not None and not net.sparse:
        S, r, D_inv, H = _reduce_compiled(net, system, lam)
    else:
        S, r, D_inv, _, H = reduce_points(net, system, lam)
    z = _solve_reduced(S, r, net)
    return back_substitute(net, system, z, D_inv, H)


def back_substitute(net, system, z, D_inv, H):
    P = net.P
    d_cam = z[:, :P]
    padded = np.concatenate([d_cam, np.zeros((net.B, 1))], axis=1)
    if net.kernels is not None:
        coupling = net.kernels.coupling(np.ascontiguousarray(system.E[0]), padded[0], net.cols, net.pt, net.n)[None]
    else:
        coupling = _accumulate(net.pt, (np.swapaxes(system.E, -1, -2) @ padded[:, net.cols, None])[..., 0], net.n,
                               net.kept)
    rhs = system.b_p - coupling
    if H is not None:
        rhs = rhs - (system.G_p @ z[:, None, P:, None])[..., 0]
    d_pt = (D_inv @ rhs[..., None])[..., 0]
    return d_cam, np.where(net.free[None], d_pt, 0.0)


# --------------------------------------------------------------------------
# blocks
# --------------------------------------------------------------------------
def _accumulate(index, values, size, kept=None):
    """Sum ``values`` (B, *index.shape, ...) into (B, size, ...) at ``index`` (the same for every problem), in
    the order of the values (one ``np.bincount``; column by column when that index would be large). ``kept``:
    a dict in which the flat index is kept for the next sums over the same ``index`` (the solver's structure)."""
    B = values.shape[0]
    tail = values.shape[1 + index.ndim:]
    width = int(np.prod(tail))
    flat = np.asarray(index, dtype=np.int64).reshape(-1)
    vals = values.reshape(B, flat.size, width)
    if B * flat.size * width > _FLAT and width > 1:
        out = np.empty((B, size, width))
        for b in range(B):  # a loop over problems and columns, each sum over every observation at once
            for c in range(width):
                out[b, :, c] = np.bincount(flat, vals[b, :, c], minlength=size)
        return out.reshape((B, size) + tail)
    key = (id(index), B, width)
    if kept is not None and key in kept and kept[key][0] is index:
        target = kept[key][1]
    else:
        target = (flat[:, None] * width + np.arange(width)).reshape(-1)
        if B > 1:
            target = (np.arange(B)[:, None] * (size * width) + target[None]).reshape(-1)
        if kept is not None:
            kept[key] = (index, target)
    return np.bincount(target, vals.reshape(-1), minlength=B * size * width).reshape((B, size) + tail)


def _diag(d):
    """Diagonal matrices (..., p, p) from (..., p)."""
    return d[..., :, None] * np.eye(d.shape[-1])


def _inverse_points(N_pp, net):
    """Batched inverse of the 3 x 3 point blocks, naming an undetermined point."""
    det = np.linalg.det(N_pp)
    scale = np.prod(np.diagonal(N_pp, axis1=-2, axis2=-1), axis=-1)
    bad = ~(np.abs(det) > 1e-12 * np.abs(scale))
    if bad.any():
        b, i = np.argwhere(bad)[0]
        _undetermined(net, int(b), int(i))
    return np.linalg.inv(N_pp)


def _undetermined(net, b, i):
    """The error of point i of problem b whose block cannot be inverted (``label("point", i)``: the user's id,
    where the model knows it)."""
    label = getattr(net.model, "label", None)
    where = lsq.in_problem(b, net.batch) if net.B > 1 else ""
    name = label("point", i) if label is not None else str(i)
    raise DatumDefectError(f"bundle: the coordinates of point {name} are not determined (its rays are "
                           f"parallel or it lies on a camera's principal plane){where}")


def _pair_products(net, T, E):
    """Sum of T_o E_o'^T over the pairs of each pair group (B, groups, q, q): the numpy path
    (:mod:`._schur_kernels` has the compiled one)."""
    B, q = net.B, net.q
    chunk = max(1, _CHUNK // (B * q * q))
    out = np.zeros((B, net.n_pair_groups, q, q))
    whole = len(net.pair_first) <= chunk  # (then the flat index of the sums is kept)
    for start in range(0, len(net.pair_first), chunk):  # a loop over chunks of pairs, for memory
        part = slice(start, start + chunk)
        values = T[:, net.pair_first[part]] @ np.swapaxes(E[:, net.pair_second[part]], -1, -2)  # (B, c, q, q)
        out += _accumulate(net.pair_group if whole else net.pair_group[part], values, net.n_pair_groups, net.kept)
    return out


def _pair_blocks(net, T, E):
    if net.kernels is not None:
        c = np.ascontiguousarray
        return net.kernels.pair_products(c(T[0]), c(np.swapaxes(E[0], -1, -2)), net.pair_first, net.pair_second,
                                         net.pair_group, net.n_pair_groups)[None]
    return _pair_products(net, T, E)


def _reduced_blocks(net, system, T):
    """The reduced matrix as blocks: per group (U - sum_o T_o E_o^T) and per pair group -(sum T E'^T)."""
    own = system.U - _accumulate(net.group, T @ np.swapaxes(system.E, -1, -2), len(net.group_cols), net.kept)
    pairs = _pair_blocks(net, T, system.E) if len(net.pair_first) else None
    return own, pairs


def _outer_blocks(net, blocks):
    """The observations of the outer unknowns' ``J^T W J`` blocks in a dense (B, P + 1, P + 1)."""
    P1, cols = net.P + 1, net.outer_columns
    return _accumulate(cols[:, :, None] * P1 + cols[:, None, :], blocks, P1 * P1).reshape(-1, P1, P1)


def _reduced_matrix(net, system, T, diag_add):
    """The reduced matrix: dense (B, P, P) or a scipy.sparse matrix (B = 1), without the border;
    ``diag_add`` (B, P): damping and fictitious observations on the diagonal."""
    B, P, P1 = net.B, net.P, net.P + 1
    own, pairs = _reduced_blocks(net, system, T)
    if net.sparse:
        return _sparse_reduced(net, own, pairs, diag_add, system.outer)
    target = net.group_cols[:, :, None] * P1 + net.group_cols[:, None, :]
    S = _accumulate(target, own, P1 * P1).reshape(B, P1, P1)
    if system.outer is not None:
        S += _outer_blocks(net, system.outer[2])
    if pairs is not None:
        A = _accumulate(net.pair_group_first[:, :, None] * P1 + net.pair_group_second[:, None, :], pairs,
                        P1 * P1).reshape(B, P1, P1)
        S -= A + np.swapaxes(A, -1, -2)
    S = S[:, :P, :P]
    idx = np.arange(P)
    S[:, idx, idx] += diag_add
    return S


def _bordered(S, border):
    """The reduced matrix bordered by the inner constraints (dense, or scipy.sparse for B = 1)."""
    if border is None:
        return S
    S_ck, S_kk, _ = border
    if not isinstance(S, np.ndarray):
        import scipy.sparse
        return scipy.sparse.bmat([[S, scipy.sparse.csr_matrix(S_ck[0])],
                                  [scipy.sparse.csr_matrix(S_ck[0].T), scipy.sparse.csr_matrix(S_kk[0])]]).tocsc()
    B, P, d = S.shape[0], S.shape[-1], S_kk.shape[-1]
    M = np.zeros((B, P + d, P + d))
    M[:, :P, :P] = S
    M[:, :P, P:] = S_ck
    M[:, P:, :P] = np.swapaxes(S_ck, -1, -2)
    M[:, P:, P:] = S_kk
    return M


def _sparse_reduced(net, own, pairs, diag_add, outer):
    """The reduced matrix as scipy.sparse (CSC), from the blocks (duplicates summed)."""
    import scipy.sparse

    P = net.P

    def coo(cols_a, cols_b, blocks):
        rows = np.broadcast_to(cols_a[:, :, None], blocks.shape[1:]).reshape(-1)
        columns = np.broadcast_to(cols_b[:, None, :], blocks.shape[1:]).reshape(-1)
        inside = (rows < P) & (columns < P)
        return scipy.sparse.csr_matrix((blocks[0].reshape(-1)[inside], (rows[inside], columns[inside])),
                                       shape=(P, P))

    S = coo(net.group_cols, net.group_cols, own)
    if outer is not None:
        S = S + coo(net.outer_columns, net.outer_columns, outer[2])
    if pairs is not None:
        A = coo(net.pair_group_first, net.pair_group_second, pairs)
        S = S - A - A.T
    return (S + scipy.sparse.diags(diag_add[0])).tocsc()


# --------------------------------------------------------------------------
# solving the reduced system
# --------------------------------------------------------------------------
def _use_sparse(options, net):
    if options.linear_solver == "dense":
        return False
    if options.linear_solver == "sparse":
        if net.B > 1:
            raise InputError("linear_solver='sparse' solves one problem at a time, not a batch")
        return True
    if net.B > 1 or net.P <= options.dense_limit:
        return False
    # large: sparse when the reduced matrix is sparse (few pairs of images share points)
    filled = (len(net.group_cols) + 2 * net.n_pair_groups) * net.q**2
    return filled < 0.1 * net.P**2


def _solver_name(net):
    if net.sparse:
        return "sparse Cholesky (CHOLMOD)" if _cholmod() is not None and net.datum is None else "sparse LU (SuperLU)"
    return "dense Cholesky" if net.datum is None else "dense LU (bordered)"


def _equilibrate(S, out=None):
    """``D S D`` (into ``out`` if given) and the diagonal d of D, ``1 / sqrt(|S_ii|)``."""
    d = np.sqrt(np.abs(np.diagonal(S, axis1=-2, axis2=-1)))
    d = 1.0 / np.where(d > 0, d, 1.0)
    M = np.multiply(S, d[:, :, None], out=out)
    M *= d[:, None, :]
    return M, d


def _cholesky_solve(M, b):
    """Solve ``M z = b`` for a symmetric positive definite ``M`` (its lower triangle is read; scipy's path
    factorises it in place): Cholesky (LAPACK: scipy's from :data:`SCIPY_CHOLESKY_FROM` unknowns, else
    numpy's, then the two triangular systems in blocks of :data:`_TRIANGLE` rows). Raises
    ``np.linalg.LinAlgError`` when M is not positive definite."""
    if len(b) >= SCIPY_CHOLESKY_FROM:
        import scipy.linalg
        # M^T in Fortran order is M's memory: its upper triangle is M's lower one, factorised without a copy
        factor = scipy.linalg.cho_factor(M.T, lower=False, overwrite_a=True, check_finite=False)
        return scipy.linalg.cho_solve(factor, b, check_finite=False)
    L = np.linalg.cholesky(M)
    n = len(b)
    y, z = np.empty(n), np.empty(n)
    starts = range(0, n, _TRIANGLE)
    for i in starts:  # L y = b, a loop over blocks of rows
        j = min(i + _TRIANGLE, n)
        y[i:j] = np.linalg.solve(L[i:j, i:j], b[i:j] - L[i:j, :i] @ y[:i])
    for i in reversed(starts):  # L^T z = y
        j = min(i + _TRIANGLE, n)
        z[i:j] = np.linalg.solve(L[i:j, i:j].T, y[i:j] - L[j:, i:j].T @ z[j:])
    return z


def _solve_reduced(S, r, net):
    """Solve the reduced (bordered) system: dense batched, or sparse (B = 1)."""
    if net.sparse:
        return _solve_sparse(S, r, net)
    M, d = _equilibrate(S, kept(net.workspace, "M", S.shape) if net.kernels is not None else None)
    rhs = r * d
    try:
        if net.datum is None and net.B == 1:
            try:
                z = _cholesky_solve(M[0], rhs[0])[None]  # (M overwritten)
            except np.linalg.LinAlgError:  # not positive definite (a defect): LU names it below
                M, d = _equilibrate(S)
                z = np.linalg.solve(M, rhs[..., None])[..., 0]
        else:
            z = np.linalg.solve(M, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        _raise_defect(M, net)
    if not np.isfinite(z).all():
        _raise_defect(M, net)
    return z * d


def _solve_sparse(S, r, net):
    import scipy.sparse
    import scipy.sparse.linalg

    d = np.sqrt(np.abs(S.diagonal()))
    d = 1.0 / np.where(d > 0, d, 1.0)
    D = scipy.sparse.diags(d)
    M = (D @ S @ D).tocsc()
    rhs = r[0] * d
    z = None
    cholmod = _cholmod()
    if cholmod is not None and net.datum is None:
        factor, not_positive_definite = cholmod
        try:
            z = factor(M)(rhs)
        except not_positive_definite:
            z = None
    if z is None:
        try:
            z = scipy.sparse.linalg.splu(M).solve(rhs)
        except RuntimeError:  # exactly singular
            _raise_defect(M.toarray()[None] if M.shape[0] <= 3000 else np.full((1, 1, 1), np.nan), net)
    if not np.isfinite(z).all():
        _raise_defect(M.toarray()[None] if M.shape[0] <= 3000 else np.full((1, 1, 1), np.nan), net)
    return (z * d)[None]


def _inverse_reduced(S, net):
    if net.sparse:
        S = S.toarray()[None]
    M, d = _equilibrate(S)
    try:
        Minv = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        _raise_defect(M, net)
    rcond = 1.0 / (np.abs(M).sum(axis=-2).max(axis=-1) * np.abs(Minv).sum(axis=-2).max(axis=-1))
    if not np.isfinite(Minv).all() or np.any(rcond < 1e3 * np.finfo(float).eps):
        _raise_defect(M, net)
    return Minv * d[:, :, None] * d[:, None, :]
