"""The normal equations of a linearisation: the robust loss, Ceres' cost and the blocks of ``N dx = b``.

Every observation type enters here: in :func:`cost_at` (its share of the cost
at a trial state), in :func:`normal_equations` (its blocks of the normal
equations, the :class:`_System`) and, if it counts as observations, in
:func:`counts`. Today: the image points, weighted control points, fictitious
observations of the corrections, observations of the outer unknowns alone
(:class:`.problem.OuterObservations`: priors on the exterior orientation,
distances; their blocks ``J^T W J`` enter the reduced system beside ``U``),
and the inner constraints ``G`` of the datum.

Robust loss (``Options.loss``: ``"huber"`` or ``"cauchy"``, scale
``loss_scale`` in units of the standardised residual ``|sqrt(P) v|`` of an
image point): iteratively reweighted least squares, the weights of each
image point multiplied by ``rho'(s)`` at every linearisation, the cost
``sum rho(s)`` (Ceres' definitions, ``s = |sqrt(P) v|^2``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .schur import _accumulate, _diag, kept


@dataclass
class _System:
    """The linearised normal equations of a flat batch (B problems); in a residual system
    (:func:`residual_system`) the Jacobians and blocks are None."""

    vtpv: np.ndarray  # (B,) v^T P v with the (robust) weights of this linearisation
    cost: np.ndarray  # (B,) Ceres' cost 1/2 sum rho
    v: np.ndarray  # (B, k, 2)
    w: np.ndarray  # (B, k, 2) weights used (robust included)
    Jc: np.ndarray  # (B, k, 2, q)
    Jp: np.ndarray  # (B, k, 2, 3)
    U: np.ndarray  # (B, g, q, q) J_c^T W J_c summed per group of observations (an image)
    U_diag: np.ndarray  # (B, P) diagonal of the assembled U (fictitious included)
    b_c: np.ndarray  # (B, P)
    N_pp: np.ndarray  # (B, n, 3, 3)
    b_p: np.ndarray  # (B, n, 3)
    E: np.ndarray  # (B, k, q, 3) camera-point blocks J_c^T W J_p per observation
    G_c: np.ndarray | None  # (B, P, d)
    G_p: np.ndarray | None  # (B, n, 3, d)
    outer: tuple | None = None  # observations of the outer unknowns: v (B, e, r), J (B, e, r, a), J^T W J (B, e, a, a)


def robust_terms(net, v, w):
    """Ceres' cost terms rho(s) and the IRLS factors rho'(s) per image point, s = |sqrt(P) v|^2."""
    s = np.sum(v * w * v, axis=-1)
    if not net.robust:
        return s, np.ones_like(s)
    c2 = net.options.loss_scale**2
    if net.options.loss == "huber":
        root = np.sqrt(np.maximum(s, 1e-300))
        inlier = s <= c2
        return np.where(inlier, s, 2.0 * np.sqrt(c2) * root - c2), np.where(inlier, 1.0, np.sqrt(c2) / root)
    return c2 * np.log1p(s / c2), 1.0 / (1.0 + s / c2)


def cost_at(net, model, state, X):
    """Ceres' cost 1/2 sum rho (B,) at a trial state."""
    v = model.residuals(state, X[:, net.pt], jacobians=False)
    rho, _ = robust_terms(net, v, net.weights)
    cost = 0.5 * rho.sum(axis=1)
    if len(net.weighted_index):
        cost = cost + 0.5 * _control_share(net, X)[1]
    if net.outer is not None:
        cost = cost + 0.5 * _outer_share(net, net.outer.residuals(state, jacobians=False))
    return cost


def residual_system(net, model, state, X):
    """A :class:`_System` of the residuals alone (no Jacobians, no blocks): what the result reports at the
    final state when the iteration ended on an accepted step (its covariance makes its own system)."""
    v = model.residuals(state, X[:, net.pt], jacobians=False)
    rho, factor = robust_terms(net, v, net.weights)
    w = net.weights * factor[..., None]
    vtpv, cost = np.sum(v * w * v, axis=(1, 2)), 0.5 * rho.sum(axis=1)
    if len(net.weighted_index):
        control = _control_share(net, X)[1]
        vtpv, cost = vtpv + control, cost + 0.5 * control
    outer = None
    if net.outer is not None:
        v_o = net.outer.residuals(state, jacobians=False)
        share = _outer_share(net, v_o)
        vtpv, cost = vtpv + share, cost + 0.5 * share
        outer = (v_o, None, None)
    G_c, G_p = _datum_vectors(net, model, state, X)
    return _System(vtpv, cost, v, w, None, None, None, None, None, None, None, None, G_c, G_p, outer)


def _control_share(net, X):
    """Weighted control points: ``given - X`` (B, c, 3) and their ``v^T P v`` (B,)."""
    d = net.control_XYZ - X[:, net.weighted_index]
    return d, np.sum(d * net.control_weight * d, axis=(1, 2))


def _outer_share(net, v_o):
    """``v^T P v`` (B,) of the observations of the outer unknowns."""
    return np.sum(v_o * net.outer_weights * v_o, axis=(1, 2))


def _datum_vectors(net, model, state, X):
    """The inner constraints' ``G_c`` (B, P, d) and ``G_p`` (B, n, 3, d), normalised, or (None, None)."""
    if net.datum is None:
        return None, None
    G_c, G_p = model.datum_vectors(net.datum, state, X)
    G_p = np.where(net.datum_rows[None, :, :, None], G_p, 0.0)
    G_c = G_c if net.datum.cameras else np.zeros_like(G_c)
    norm = np.sqrt(np.sum(G_p**2, axis=(1, 2)) + np.sum(G_c**2, axis=1))
    norm = np.where(norm > 0, norm, 1.0)
    return G_c / norm[:, None, :], G_p / norm[:, None, None, :]


def _blocks(net, Jc, Jp, w, l):
    """The blocks of the image points: ``U`` (B, g, q, q) and ``J_c^T W l`` (B, g, q) per group, ``N_pp``
    (B, n, 3, 3) and ``b_p`` (B, n, 3) per point, ``E`` (B, k, q, 3) per observation."""
    g = len(net.group_cols)
    if net.kernels is not None:
        c, (k, q), ws = np.ascontiguousarray, Jc.shape[1::2], net.workspace
        out = [kept(ws, name, shape) for name, shape in (("U", (g, q, q)), ("b_g", (g, q)), ("N_pp", (net.n, 3, 3)),
                                                          ("b_p", (net.n, 3)), ("E", (k, q, 3)))]
        net.kernels.normal_blocks(c(Jc[0]), c(Jp[0]), c(w[0]), c(l[0]), net.group, net.pt, *out)
        return tuple(a[None] for a in out)
    JcwT = np.swapaxes(Jc * w[..., None], -1, -2)  # J_c^T W, (B, k, q, 2)
    JpwT = np.swapaxes(Jp * w[..., None], -1, -2)
    U = _accumulate(net.group, JcwT @ Jc, g, net.kept)
    b_g = _accumulate(net.group, (JcwT @ l[..., None])[..., 0], g, net.kept)
    N_pp = _accumulate(net.pt, JpwT @ Jp, net.n, net.kept)
    b_p = _accumulate(net.pt, (JpwT @ l[..., None])[..., 0], net.n, net.kept)
    return U, b_g, N_pp, b_p, JcwT @ Jp


def normal_equations(net, model, state, X, fictitious=True):
    v, Jc, Jp = model.residuals(state, X[:, net.pt])
    rho, factor = robust_terms(net, v, net.weights)
    w = net.weights * factor[..., None]
    P = net.P
    U, b_g, N_pp, b_p, E = _blocks(net, Jc, Jp, w, -v)
    b_c = _accumulate(net.group_cols, b_g, P + 1)[:, :P]
    U_diag = _accumulate(net.group_cols, np.diagonal(U, axis1=-2, axis2=-1), P + 1)[:, :P]
    if not net.free.all():
        E = E * net.free[net.pt][None, :, None, :]
    vtpv = np.sum(v * w * v, axis=(1, 2))
    cost = 0.5 * rho.sum(axis=1)
    if fictitious:
        U_diag = U_diag + net.camera_prior
        N_pp = N_pp + _diag(net.point_prior)
    if len(net.weighted_index):
        d, control = _control_share(net, X)
        N_pp[:, net.weighted_index] += _diag(net.control_weight)
        b_p[:, net.weighted_index] += net.control_weight * d
        vtpv, cost = vtpv + control, cost + 0.5 * control
    if not net.free.all():
        fixed = ~net.free
        N_pp = np.where(fixed[None, :, :, None] | fixed[None, :, None, :], 0.0, N_pp)
        N_pp = N_pp + _diag(np.broadcast_to(fixed, N_pp.shape[:-1]).astype(float))
        b_p = np.where(fixed[None], 0.0, b_p)
    outer = None
    if net.outer is not None:
        v_o, J_o = net.outer.residuals(state)
        JwT = np.swapaxes(J_o * net.outer_weights[..., None], -1, -2)  # (B, e, a, r)
        blocks = JwT @ J_o
        b_c = b_c + _accumulate(net.outer_columns, -(JwT @ v_o[..., None])[..., 0], P + 1)[:, :P]
        U_diag = U_diag + _accumulate(net.outer_columns, np.diagonal(blocks, axis1=-2, axis2=-1), P + 1)[:, :P]
        share = _outer_share(net, v_o)
        vtpv, cost = vtpv + share, cost + 0.5 * share
        outer = (v_o, J_o, blocks)
    G_c, G_p = _datum_vectors(net, model, state, X)
    return _System(vtpv, cost, v, w, Jc, Jp, U, U_diag, b_c, N_pp, b_p, E, G_c, G_p, outer)


def counts(net, system):
    """Observations (B,), unknowns and conditions of the statistics (the convention: :mod:`.solver`)."""
    n_obs = np.count_nonzero(net.weights > 0, axis=(1, 2)) + int(np.count_nonzero(
        net.weighted_axes if len(net.weighted_index) else np.zeros(0)))
    if net.outer is not None:
        n_obs = n_obs + np.count_nonzero(net.outer_weights > 0, axis=(1, 2))
    return n_obs, net.P + int(net.free.sum()), 0 if system.G_p is None else system.G_p.shape[-1]
