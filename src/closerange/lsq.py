"""The one least-squares engine: adjustment with condition equations.

Every step of Lu Jue's chain is one instance of it (eqs. 3-6, 9-12, 18):
observations with diagonal weights ``p``, unknowns ``x``, linearised
observation equations ``v = A dx - l`` (``l`` = observed - computed) and
condition equations among the unknowns ``C dx + W = 0``. Each iteration
solves the bordered normal equations

    [[A^T P A, C^T], [C, 0]] [dx; k] = [A^T P l; -W]

and adds ``dx`` to ``x`` (Gauss-Newton). After the last step the model is
linearised once more, so residuals and statistics belong to the final
estimate:

* residuals ``v = -l`` (computed - observed), ``vtpv = v^T P v``;
* redundancy ``r = n - u + c`` (``n`` counts observations of non-zero weight);
* ``sigma0 = sqrt(vtpv / r)`` (NaN when ``r = 0``);
* the cofactor matrix of the unknowns under the conditions, the ``u x u``
  upper-left block of the inverse bordered matrix; ``cov = sigma0^2 Q``.

The unknowns are equilibrated (``D = diag(N)^-1/2``, diagonals floored at
1e-12 of the largest; condition rows to unit norm) before solving. A singular bordered system raises
:class:`~closerange.exceptions.DatumDefectError` naming the unknowns in its
null space. Non-convergence is not an error: ``converged`` is False,
``termination_type`` (:class:`Termination`) says why and ``termination`` in words, with the measured value
against its threshold; ``last_correction`` gives the last ``|dx|``.

Batches: every array may carry leading batch dimensions ``(...)``; all
problems of a batch iterate together and each stops on its own test (a
converged problem is frozen). Observations with zero weight do not count,
so problems of unequal size can be padded.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np

from ._util.checks import in_problem
from .exceptions import DatumDefectError, InputError

__all__ = ["Options", "Model", "Adjustment", "Estimate", "Termination", "adjust", "redundancy_sigma0", "checked_options",
           "in_problem", "deferred"]


class Termination(Enum):
    """Why an iteration stopped, neutral (as Ceres' ``termination_type`` beside its message): every result
    that iterates carries it as ``termination_type`` (one member, or an object array of them for a batch)
    beside ``termination``, the same in words with the measured value against its threshold."""

    #: a convergence test was met (which one, and by how much: ``termination``)
    CONVERGED = "converged"
    #: ``Options.max_iterations`` steps without convergence
    MAX_ITERATIONS = "max_iterations"
    #: stopped on singular normal equations (:func:`adjust` with ``raise_singular=False``)
    SINGULAR = "singular"
    #: stopped on a step that is not finite (the bundle)
    NOT_FINITE = "not_finite"
    #: no iteration: a closed-form (linear) solution, not refined
    LINEAR = "linear"

    @property
    def converged(self):
        """Whether the result is a solution (converged, or linear by construction)."""
        return self in (Termination.CONVERGED, Termination.LINEAR)



@dataclass(frozen=True)
class Options:
    """How to iterate.

    max_iterations : int
        Gauss-Newton steps at most.
    step_tolerance : float
        Converged when ``|dx| <= step_tolerance * (|x| + step_tolerance)``
        (Euclidean norms, in the unknowns' own units).
    kernel : {"auto", "numpy", "numba"}
        Where a step has a compiled twin of its array code (space resection,
        :mod:`closerange.orient._kernels`): ``"numba"`` uses it (numba must be
        installed), ``"numpy"`` never; ``"auto"`` uses it wherever numba is
        installed (loading the cached kernel costs a new process 0.5-0.7 s,
        compiling it the first time 14-21 s). Both give the same numbers to
        about 1e-12; a single call is some ten times faster on the kernel.
    """

    max_iterations: int = 30
    step_tolerance: float = 1e-10
    kernel: str = "auto"

    def __post_init__(self):
        if not (isinstance(self.max_iterations, (int, np.integer)) and self.max_iterations >= 1):
            raise InputError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")
        if not (np.isfinite(self.step_tolerance) and self.step_tolerance > 0):
            raise InputError(f"step_tolerance must be a positive number, got {self.step_tolerance!r}")
        if self.kernel not in ("auto", "numpy", "numba"):
            raise InputError(f"kernel must be 'auto', 'numpy' or 'numba', got {self.kernel!r}")


def checked_options(options):
    """``options`` itself, or the defaults for None; anything else is an :class:`InputError`."""
    if options is None:
        return Options()
    if not isinstance(options, Options):
        raise InputError(f"options must be a closerange.lsq.Options or None, got {type(options).__name__}")
    return options




class Model(Protocol):
    """What a photogrammetric step gives the engine.

    ``title`` names the step for reports; ``names`` the ``u`` unknowns.
    ``linearize(x)`` returns ``(l, A, p)``: misclosures ``l = observed -
    computed`` ``(..., n)``, the Jacobian ``A = d computed / d x``
    ``(..., n, u)`` and weights ``p`` ``(..., n)`` (or None for unit weights).
    ``conditions(x)`` returns ``(W, C)``, ``(..., c)`` and ``(..., c, u)``,
    or None when there are none.
    """

    title: str
    names: tuple

    def linearize(self, x): ...

    def conditions(self, x): ...


@dataclass
class Adjustment:
    """Result of :func:`adjust`. Arrays carry the batch dimensions of ``x``.

    Fields: ``x`` estimates; ``residuals`` v (computed - observed) and
    ``weights`` p; ``vtpv``; ``n_observations``, ``n_unknowns``,
    ``n_conditions``, ``redundancy``; ``sigma0`` (a posteriori, in the unit
    of ``sqrt(p) v``); ``cofactor`` Q; ``iterations``; ``converged``;
    ``last_correction`` (|dx| of the last step); ``singular`` (problems
    stopped on singular normal equations, with ``raise_singular=False``);
    ``termination_type`` (:class:`Termination`) and ``termination`` (text), made on request.
    """

    title: str
    names: tuple
    x: np.ndarray
    residuals: np.ndarray
    weights: np.ndarray
    vtpv: np.ndarray
    n_observations: np.ndarray
    n_unknowns: int
    n_conditions: int
    redundancy: np.ndarray
    sigma0: np.ndarray
    cofactor: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    last_correction: np.ndarray
    singular: np.ndarray
    options: Options = field(default_factory=Options)

    @property
    def termination_type(self):
        """Why the iteration stopped: :class:`Termination` (an object array of them for a batch)."""
        return np.where(self.singular, Termination.SINGULAR,
                        np.where(self.converged, Termination.CONVERGED, Termination.MAX_ITERATIONS))[()]

    @property
    def termination(self):
        """Why the iteration stopped, as the measured value against its threshold."""
        tol, limit = self.options.step_tolerance, self.options.max_iterations

        def text(kind, last, size):
            if kind is Termination.SINGULAR:
                return "stopped: singular normal equations (a datum defect or a diverged start)"
            if kind is Termination.CONVERGED:
                return f"converged: |dx| = {last:.2g} <= {tol * (size + tol):.2g} = {tol:g} (|x| + {tol:g})"
            return f"not converged after {limit} iterations: last |dx| = {last:.2g}"

        if np.ndim(self.converged) == 0:
            size = float(np.sqrt(self.x @ self.x))
            return text(self.termination_type, float(self.last_correction), size)
        size = np.linalg.norm(self.x, axis=-1)
        return np.vectorize(text, otypes=[object])(self.termination_type, self.last_correction, size)

    @property
    def cov(self):
        """A posteriori covariance ``sigma0^2 Q`` of the unknowns."""
        return np.asarray(self.sigma0)[..., None, None] ** 2 * self.cofactor

    def statistics(self):
        """The figures of :meth:`summary` as a JSON-serialisable dict."""
        one = np.ndim(self.vtpv) == 0
        pick = (lambda a: a.item()) if one else (lambda a: np.asarray(a).tolist())
        return {
            "title": self.title,
            "problems": int(np.size(self.vtpv)),
            "observations": pick(np.asarray(self.n_observations)),
            "unknowns": self.n_unknowns,
            "conditions": self.n_conditions,
            "redundancy": pick(np.asarray(self.redundancy)),
            "vtpv": pick(np.asarray(self.vtpv)),
            "sigma0": pick(np.asarray(self.sigma0)),
            "iterations": pick(np.asarray(self.iterations)),
            "converged": pick(np.asarray(self.converged)),
            "termination": pick(np.asarray(self.termination, dtype=object)),
            "last_correction": pick(np.asarray(self.last_correction)),
            "max_iterations": self.options.max_iterations,
            "step_tolerance": self.options.step_tolerance,
        }

    def summary(self):
        """A short report: sizes, cost, iterations and why it stopped."""
        s = self.statistics()
        lines = [f"{s['title']}", ""]
        if s["problems"] == 1:
            lines += [
                f"  {'observations':<24}{s['observations']:>10d}",
                f"  {'unknowns':<24}{s['unknowns']:>10d}",
                f"  {'conditions':<24}{s['conditions']:>10d}",
                f"  {'redundancy n - u + c':<24}{s['redundancy']:>10d}",
                f"  {'v^T P v':<24}{s['vtpv']:>10.4g}",
                f"  {'sigma0 = sqrt(vTPv / r)':<24}{s['sigma0']:>10.4g}",
                f"  {'iterations':<24}{s['iterations']:>10d}",
                f"  termination: {s['termination']}",
            ]
        else:
            conv = np.asarray(s["converged"])
            it = np.asarray(s["iterations"])
            s0 = np.asarray(s["sigma0"], dtype=float)
            lines += [
                f"  {'problems':<24}{s['problems']:>10d}",
                f"  {'unknowns / conditions':<24}{s['unknowns']:>6d} / {s['conditions']}",
                f"  {'converged':<24}{int(conv.sum()):>10d}",
                f"  {'iterations (max)':<24}{int(it.max()):>10d}",
                f"  {'sigma0 (median)':<24}{np.nanmedian(s0) if np.isfinite(s0).any() else np.nan:>10.4g}",
            ]
        return "\n".join(lines)


class _Deferred:
    """A value computed on first access, from :func:`deferred`."""

    __slots__ = ("compute",)

    def __init__(self, compute):
        self.compute = compute


def deferred(compute):
    """Give a field of an :class:`Estimate` that is made on request (the termination texts of a batch) as the
    zero-argument function ``compute``; the first access computes and keeps it."""
    return _Deferred(compute)


class _OnRequest:
    """Descriptor of a dataclass field that may be given as :func:`deferred` (no default: required)."""

    def __set_name__(self, owner, name):
        self.slot = f"_{name}_value"

    def __get__(self, obj, owner=None):
        if obj is None:
            raise AttributeError(self.slot)  # dataclasses: the field has no default
        value = obj.__dict__[self.slot]
        if isinstance(value, _Deferred):
            value = obj.__dict__[self.slot] = value.compute()
        return value

    def __set__(self, obj, value):
        obj.__dict__[self.slot] = value


@dataclass
class Estimate:
    """What every step's result shares: the engine's figures for the returned unknowns.

    ``sigma0``; ``cov`` (a posteriori) and ``cofactor`` of the unknowns;
    ``residuals`` (computed - observed, shaped by the step); ``iterations``,
    ``converged``, ``termination`` (text, made on first access), ``termination_type``
    (:class:`Termination`; ``LINEAR`` where no adjustment ran); ``adjustment``, the engine's result.
    """

    sigma0: np.ndarray
    cov: np.ndarray
    cofactor: np.ndarray
    residuals: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    termination: object = _OnRequest()
    adjustment: Adjustment | None

    def __getstate__(self):  # pickle (dask) and copy: the deferred fields made first
        self.termination
        return self.__dict__

    @property
    def termination_type(self):
        """Why the iteration stopped (:class:`Termination`): the engine's, ``LINEAR`` for a closed-form solution
        that was not refined (no ``adjustment``)."""
        if self.adjustment is None:
            return np.full(np.shape(self.converged), Termination.LINEAR, dtype=object)[()]
        return self.adjustment.termination_type


def redundancy_sigma0(vtpv, n_observations, n_unknowns, n_conditions):
    """Redundancy ``r = n - u + c`` and ``sigma0 = sqrt(vtpv / r)`` (NaN at r <= 0)."""
    r = np.asarray(n_observations) - n_unknowns + n_conditions
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma0 = np.where(r > 0, np.sqrt(np.asarray(vtpv) / np.maximum(r, 1)), np.nan)
    return r, sigma0


def adjust(model, x0, options=Options(), raise_singular=True):
    """Iterate the adjustment with conditions from ``x0`` (shape ``(..., u)``).

    See the module docstring for the model, the statistics and batching.
    With ``raise_singular=False`` a problem of a batch whose normal equations
    turn singular (e.g. a wrong start that diverged) is stopped and flagged in
    ``singular`` instead, and the others go on.

    Raises
    ------
    DatumDefectError
        If the bordered normal equations are singular (and
        ``raise_singular``); the message names the unknowns (and, in a
        batch, the problem) at fault.

    Examples
    --------
    A straight line ``y = a + b t`` through three points, with the condition
    ``a + b = 1`` (the line passes through (1, 1)):

    >>> class Line:
    ...     title, names = "line", ("a", "b")
    ...     t, y = np.array([0., 1., 2.]), np.array([0.1, 0.9, 2.3])
    ...     def linearize(self, x):
    ...         A = np.stack([np.ones(3), self.t], -1)
    ...         return self.y - A @ x, A, None
    ...     def conditions(self, x):
    ...         return np.array([x[0] + x[1] - 1.0]), np.array([[1.0, 1.0]])
    >>> res = adjust(Line(), np.zeros(2))
    >>> res.x.round(6).tolist(), int(res.redundancy)
    ([-0.1, 1.1], 2)
    """
    x = np.array(x0, dtype=float)
    u = x.shape[-1]
    batch = x.shape[:-1]
    iterations = np.zeros(batch, dtype=int)
    converged = np.zeros(batch, dtype=bool)
    singular = np.zeros(batch, dtype=bool)
    last = np.full(batch, np.nan)
    tol = options.step_tolerance
    with np.errstate(all="ignore"):  # a diverging problem of a batch must not stop the others
        for it in range(options.max_iterations + 1):
            l, A, p, W, C = _linearize(model, x)
            stopped = converged | singular
            if it == options.max_iterations or stopped.all():
                break
            dx, _, bad = _solve(model, A, p, l, W, C, raise_singular)
            step = np.sqrt(np.einsum("...i,...i->...", dx, dx))
            singular |= (bad | ~np.isfinite(step)) & ~converged
            active = ~(converged | singular)
            x += np.where(active[..., None], dx, 0.0)
            last = np.where(active, step, last)
            iterations += active
            converged |= active & (step <= tol * (np.sqrt(np.einsum("...i,...i->...", x, x)) + tol))
        _, Q, bad = _solve(model, A, p, l, W, C, raise_singular, inverse=True)
    singular = singular | bad
    converged = converged & ~singular
    Q = np.broadcast_to(Q, batch + (u, u))  # a Jacobian shared by the batch gives one Q
    w = np.ones_like(l) if p is None else np.broadcast_to(p, l.shape)
    v = -l
    vtpv = np.einsum("...n,...n,...n->...", v, w, v)
    n = np.count_nonzero(w > 0, axis=-1) if p is not None else np.full(batch, l.shape[-1])
    c = 0 if C is None else C.shape[-2]
    r, sigma0 = redundancy_sigma0(vtpv, n, u, c)
    return Adjustment(
        title=model.title, names=tuple(model.names), x=x, residuals=v, weights=w, vtpv=vtpv,
        n_observations=n, n_unknowns=u, n_conditions=c, redundancy=r, sigma0=sigma0,
        cofactor=Q, iterations=iterations, converged=converged, last_correction=last,
        singular=singular if batch else singular[()], options=options,
    )


def _linearize(model, x):
    l, A, p = model.linearize(x)
    cond = model.conditions(x)
    W, C = (None, None) if cond is None else cond
    return l, A, p, W, C


def _solve(model, A, p, l, W, C, raise_singular, inverse=False):
    """One bordered solve, equilibrated; returns (dx, Q or None, singular mask)."""
    ApT = np.swapaxes(A if p is None else A * p[..., None], -1, -2)
    N = ApT @ A  # matmul: an order of magnitude faster than einsum on batches
    g = ApT @ l[..., None]
    u = N.shape[-1]
    # Jacobi scaling; a diagonal below 1e-12 of the largest (rounding noise of
    # an unknown fixed by the conditions alone) is floored, not amplified
    diag = np.abs(np.diagonal(N, axis1=-2, axis2=-1))
    floor = 1e-12 * diag.max(axis=-1, keepdims=True)
    d = 1.0 / np.sqrt(np.where(diag > floor, diag, np.where(floor > 0, floor, 1.0)))
    if C is None:
        M, rhs, s = N * d[..., :, None] * d[..., None, :], g[..., 0] * d, d
    else:
        c = C.shape[-2]
        e = np.sqrt(np.einsum("...ij,...ij,...j->...i", C, C, d * d))  # row norms of C D
        e = 1.0 / np.where(e > 0, e, 1.0)
        M = np.zeros(np.broadcast_shapes(N.shape[:-2], C.shape[:-2]) + (u + c, u + c))
        M[..., :u, :u] = N
        M[..., u:, :u] = C
        M[..., :u, u:] = np.swapaxes(C, -1, -2)
        rhs = np.zeros(np.broadcast_shapes(M.shape[:-2], g.shape[:-2], W.shape[:-1]) + (u + c,))
        rhs[..., :u] = g[..., 0]
        rhs[..., u:] = -W
        s = np.zeros(M.shape[:-1])
        s[..., :u] = d
        s[..., u:] = e
        M *= s[..., :, None]
        M *= s[..., None, :]
        rhs *= s
    bad = np.zeros(M.shape[:-2], dtype=bool)
    for attempt in range(2):  # the second attempt replaces the singular problems by identities
        try:
            with np.errstate(all="ignore"):
                Minv = np.linalg.inv(M) if inverse else None
                sol = Minv @ rhs[..., None] if inverse else np.linalg.solve(M, rhs[..., None])
            sol = sol[..., 0]
            if inverse:
                # reciprocal condition number in the 1-norm, for near-singular systems
                rcond = 1.0 / (np.abs(M).sum(axis=-2).max(axis=-1) * np.abs(Minv).sum(axis=-2).max(axis=-1))
                bad = bad | ~(rcond >= 1e3 * np.finfo(float).eps)
            bad = bad | ~np.isfinite(sol).all(axis=-1)
        except np.linalg.LinAlgError:
            bad = bad | _singular_mask(M)
        if not bad.any():
            break
        if raise_singular:
            _raise_defect(model, M, u)
        if attempt == 1:
            break
        M = np.where(bad[..., None, None], np.eye(M.shape[-1]), M)
        rhs = np.where(bad[..., None], 0.0, rhs)
    dx = (sol * s)[..., :u]
    if bad.any():
        dx = np.where(bad[..., None], 0.0, dx)
    if not inverse:
        return dx, None, bad
    Q = Minv[..., :u, :u] * d[..., :, None] * d[..., None, :]
    return dx, (np.where(bad[..., None, None], np.nan, Q) if bad.any() else Q), bad


def _singular_mask(M):
    """Problems whose matrix is not finite or numerically singular (batched SVD)."""
    finite = np.isfinite(M).all(axis=(-2, -1))
    sv = np.linalg.svd(np.where(finite[..., None, None], M, 0.0), compute_uv=False)
    return ~finite | (sv[..., -1] <= 1e3 * np.finfo(float).eps * sv[..., 0])


def _raise_defect(model, M, u):
    """Name the unknowns spanning the (numerical) null space of the first singular M."""
    bad = np.flatnonzero(_singular_mask(M).reshape(-1))
    where = in_problem(bad[0], M.shape[:-2]) if bad.size else ""
    Mb = M.reshape((-1,) + M.shape[-2:])[bad[0] if bad.size else 0]
    if not np.isfinite(Mb).all():
        raise DatumDefectError(f"{model.title}: the normal equations are singular or not finite{where}")
    vec = np.abs(np.linalg.svd(Mb)[2][-1, :u])
    names = [model.names[i] for i in np.flatnonzero(vec > 0.1 * vec.max())]
    raise DatumDefectError(
        f"{model.title}: the normal equations are singular{where}; "
        f"not determined: {', '.join(names)}"
    )
