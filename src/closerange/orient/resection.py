"""Space resection without approximate values (Lu Jue, section 2).

The exterior orientation of one image from known object points is solved in
three parts, kept apart so that each can be tested alone (DESIGN.md):

1. :func:`resection_start`, closed-form starts that return candidate poses
   for any rotation, in six slots (:data:`START_SLOTS`):

   * **DLT** (n >= 6): the normalised linear DLT on the calibrated image
     rays. It uses every point, is linear with one solution and exact for
     noise-free data; ``det > 0`` of the 3 x 4 matrix puts the points in
     front. Used where it is determined: its two smallest singular values
     must differ by a factor 10 (and the second must be resolved, above
     1e-8 of the largest), which fails for coplanar points (a
     four-dimensional null space) and for a plane plus one point (two).
   * **homography** (planar or nearly planar points, thickness ``s3 / s1 <
     0.05`` from the singular values of the centred object points, n >= 4):
     the plane-induced homography from the best fitting plane to the rays,
     decomposed into a pose. It is exact for a plane and errs by the order
     of the thickness for a nearly planar set, well inside the convergence
     basin. (For nearly planar sets both the DLT and the homography are
     computed; their misfits decide which is refined.)
   * **P3P** (n = 3 to 5, and wherever neither start above puts every point
     in front, e.g. a plane plus one point): Grunert's quartic (Haralick et
     al. 1994) on the most spread triple of object points, up to four
     candidates; the other points decide between them. It is used for all
     sets of four or five points, planar or not, because a homography from
     four or five nearly collinear points is fragile.

   Three points (n = 3) give only the P3P candidates: up to four exact
   solutions with no redundancy to choose among them. Each one in front of
   the camera is refined and returned, the one with the smallest ``v^T P
   v`` as the result, the others in ``.alternatives``.
   Every linear solve is Hartley-conditioned (centroid to the origin, mean
   distance sqrt(2) or sqrt(3)) and the conditioning is undone.

2. :class:`ResectionModel`, the paper's adjustment with conditions for the
   engine :func:`closerange.lsq.adjust`: 12 unknowns ``(Xs, Ys, Zs, a1 ...
   c3)``, two collinearity observation equations per point (eqs. 1, 4, 5)
   and six orthogonality conditions (eqs. 3, 6).

3. :func:`resection` chains them. The candidates whose start misfit
   ``v^T P v`` is within 100 times the problem's best, or within 100 times
   the best of those with every point in front, are refined on the engine
   in one batched call; this drops the wrong P3P solutions and approximate
   starts where an exact one exists. The refined candidate with the smallest ``v^T P v`` and all
   points in front is kept. A candidate whose normal equations turn singular
   (a start that diverged) is flagged by the engine and dropped.

The six orthogonality conditions are those of
:func:`closerange.rotation.orthogonality`, the independent elements of
``R^T R = I``: eq. 3 as printed loses rank at some rotations (e.g. kappa =
45 degrees).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .. import lsq, rotation
from ..camera import Camera, collinearity
from ..exceptions import DatumDefectError, DegenerateGeometryError, InputError
from .._util.checks import points, spread
from . import _kernels
from .minimal import p3p, per_problem, ranked_distinct
from .dlt import homogeneous_dlt

__all__ = [
    "resection", "resection_start", "ResectionModel", "Orientation", "StartCandidates",
    "START_SLOTS",
]

NAMES = ("Xs", "Ys", "Zs", "a1", "a2", "a3", "b1", "b2", "b3", "c1", "c2", "c3")
MIN_POINTS = 3
#: two solutions of three points are the same when R agrees to this and the centre to this times
#: the object size (two real P3P solutions can be close, near the danger cylinder)
SAME_SOLUTION = 1e-8
#: ... and a solution fits them exactly when its RMS image residual is within this fraction of f
EXACT_FIT = 1e-9
#: a P3P start of three points is exact when its RMS image residual is within this fraction of f
EXACT_START = 1e-3
PLANAR_THICKNESS = 0.05  # s3 / s1 of the centred object points below which the homography start is used
_COLLINEAR = 1e-10  # s2 / s1 below which the object points are collinear
_DLT_DETERMINED = 10.0  # the DLT is determined when its two smallest singular values differ by this factor ...
_DLT_RESOLVED = 1e-8  # ... and the second smallest exceeds this fraction of the largest
_PRUNE = 100.0  # candidates whose start misfit exceeds this factor times the best one are not refined
_DEFAULTS = lsq.Options()  # made once: a single call should not pay for its construction and checks
START_SLOTS = ("dlt", "homography", "p3p", "p3p", "p3p", "p3p")
_START_NAMES = {
    "dlt": "normalised linear DLT on the calibrated rays",
    "homography": "plane-induced homography",
    "p3p": "P3P (Grunert) on the most spread triple",
}
# the upper triangle of R^T R, in the order of eq. 3: three norms, then the products


# --------------------------------------------------------------------------
# the model for the engine (eqs. 1-6)
# --------------------------------------------------------------------------
class ResectionModel:
    """Space resection for :func:`closerange.lsq.adjust` (Lu Jue eqs. 1-6).

    Unknowns ``(Xs, Ys, Zs, a1 ... c3)``: the perspective centre (object
    units) and the nine elements of the image-to-object rotation. Per point
    two observation equations, the collinearity equations (eq. 1) linearised
    with the Jacobian of eq. 5 (:func:`closerange.camera.collinearity`),
    point by point, x then y; six orthogonality conditions
    (:func:`closerange.rotation.orthogonality`). The observations are the measured
    image coordinates corrected for distortion (photogrammetric model).
    No input validation: :func:`resection` validates.

    Parameters
    ----------
    camera : Camera
    image_points : array_like, shape (..., n, 2)
        Measured image coordinates (mm).
    object_points : array_like, shape (..., n, 3)
        Object points (m).
    weights : array_like, shape (..., n, 2), optional
        Weights ``1 / sigma^2`` of the image coordinates; None for unit weights.
    """

    title = "Space resection (Lu Jue sec. 2: collinearity, 9 rotation elements, 6 orthogonality conditions)"
    names = NAMES

    def __init__(self, camera, image_points, object_points, weights=None):
        self.camera = camera
        self.observed = camera.corrected(image_points)
        self.object_points = np.asarray(object_points, dtype=float)
        self.weights = None if weights is None else np.asarray(weights, dtype=float)

    def computed(self, x):
        """Image coordinates (..., n, 2) and depths (..., n) at the unknowns ``x`` (..., 12)."""
        xy = self.camera.project(_matrix(x), x[..., :3], self.object_points)
        return xy, _depth(_matrix(x), x[..., :3], self.object_points)

    def linearize(self, x):
        xy, d_center, d_R, _ = collinearity(self.camera, _matrix(x), x[..., :3], self.object_points)
        l = self.observed - xy
        A = np.concatenate([d_center, d_R], axis=-1)
        shape = l.shape[:-2] + (2 * l.shape[-2],)
        p = None if self.weights is None else np.broadcast_to(self.weights, l.shape).reshape(shape)
        return l.reshape(shape), A.reshape(shape + (12,)), p

    def conditions(self, x):
        W, C = rotation.orthogonality(_matrix(x))
        return W, np.concatenate([np.zeros(x.shape[:-1] + (6, 3)), C], axis=-1)


def _matrix(x):
    return x[..., 3:].reshape(x.shape[:-1] + (3, 3))


def _depth(R, center, object_points):
    """u_z (..., n) of the object points (..., n, 3): negative in front of the camera."""
    with np.errstate(invalid="ignore"):
        return ((object_points - center[..., None, :]) @ R[..., :, 2:])[..., 0]


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------
@dataclass
class Orientation(lsq.Estimate):
    """Exterior orientation of one image (or a batch, leading dims ``...``).

    Attributes
    ----------
    R : (..., 3, 3)
        Image -> object rotation (the estimated nine elements).
    center : (..., 3)
        Perspective centre ``(Xs, Ys, Zs)``, object units (m).
    sigma0 : (...)
        A posteriori standard deviation of unit weight (mm with unit weights,
        dimensionless when ``sigma`` was given).
    cov : (..., 12, 12)
        A posteriori covariance ``sigma0^2 Q`` of ``(Xs, Ys, Zs, a1 ... c3)``.
    cofactor : (..., 12, 12)
        Q; the a priori covariance when ``sigma`` was given.
    residuals : (..., n, 2)
        ``v`` = computed - observed image coordinates (mm).
    iterations, converged, termination : (...)
        From the engine.
    start : (...)
        The closed-form start of the kept solution: ``"dlt"``,
        ``"homography"`` or ``"p3p"``.
    adjustment : closerange.lsq.Adjustment
        The engine's result for the kept candidate.
    alternatives : list
        With three points, the other P3P solutions with every point in front
        of the camera, as ``(R, center)`` tuples (empty with four points and
        more); for a batch, nested lists with the batch shape.
    """

    R: np.ndarray
    center: np.ndarray
    start: np.ndarray
    alternatives: list

    def angles(self, convention="phi-omega-kappa", degrees=False):
        """The angles of ``R`` in the convention's order, shape (..., 3); see :mod:`closerange.rotation`."""
        return rotation.to_angles(self.R, convention, degrees)

    def eo_cov(self, convention="phi-omega-kappa", a_priori=False):
        """Covariance (..., 6, 6) of ``(Xs, Ys, Zs)`` and the angles (the convention's order) in m and rad.

        Propagated from the covariance of the twelve unknowns with
        :func:`closerange.rotation.angles_jacobian`. ``a_priori=True`` uses
        the cofactor matrix Q (the a priori covariance when ``sigma`` was
        given) instead of ``sigma0^2 Q``.
        """
        Q = self.cofactor if a_priori else self.cov
        J = np.zeros(np.shape(self.R)[:-2] + (6, 12))
        J[..., :3, :3] = np.eye(3)
        J[..., 3:, 3:] = rotation.angles_jacobian(self.R, convention)
        return J @ Q @ np.swapaxes(J, -1, -2)

    def summary(self, convention="phi-omega-kappa"):
        """The engine's summary, the start used and, for one image, the
        exterior orientation with a posteriori standard deviations."""
        lines = [self.adjustment.summary()]
        start = np.asarray(self.start)
        if start.ndim == 0:
            lines.append(f"  start: {_START_NAMES[str(start)]}")
            values = np.concatenate([self.center, self.angles(convention, degrees=True)])
            std = np.sqrt(np.clip(np.diagonal(self.eo_cov(convention)), 0.0, None))
            std[3:] = np.degrees(std[3:])
            lines.append(f"  exterior orientation ({convention}), a posteriori std")
            labels = ("Xs [m]", "Ys [m]", "Zs [m]") + tuple(f"{a} [deg]" for a in rotation.angle_names(convention))
            lines += [f"    {label:<14}{value:>16.6f} +- {s:.3g}" for label, value, s in zip(labels, values, std)]
            if self.alternatives:
                lines.append(f"  three points: no redundancy, and {len(self.alternatives)} other solution(s) also put "
                             "every point in front of the camera, in .alternatives; add a point to decide:")
                for R, center in self.alternatives:
                    lines.append("    centre " + "  ".join(f"{c:.6f}" for c in center) + f"   {convention} (deg) "
                                 + "  ".join(f"{a:.6f}" for a in rotation.to_angles(R, convention, degrees=True)))
        else:
            names, counts = np.unique(start, return_counts=True)
            lines.append("  starts: " + ", ".join(f"{name} {count}" for name, count in zip(names, counts)))
            many = sum(1 for a in per_problem(self.alternatives, start.ndim) if a)
            if np.shape(self.residuals)[-2] == MIN_POINTS:
                lines.append(f"  three points: {many} of {start.size} problems have other solutions in .alternatives")
        return "\n".join(lines)


# --------------------------------------------------------------------------
# the public functions
# --------------------------------------------------------------------------
def resection(xy, XYZ, camera, sigma=None, options=None):
    """Space resection: exterior orientation from known object points, for any rotation.

    Lu Jue's adjustment with conditions (section 2), started in closed form
    (:func:`resection_start`; the module docstring says which start is used
    when and why), so no approximate values are needed. The promising
    candidates are refined on the engine :func:`closerange.lsq.adjust` in
    one batched call; the one with the smallest ``v^T P v`` that has all
    points in front of the camera is kept, and ``start`` names its origin.
    Residuals and ``v^T P v`` refer to the distortion-corrected image
    coordinates (photogrammetric model).

    Parameters
    ----------
    xy : array_like, shape (..., n, 2)
        Measured image coordinates (mm; x right, y up), n >= 3.
    XYZ : array_like, shape (..., n, 3)
        Object points (m). Leading batch dimensions of ``xy``, ``XYZ`` and
        ``sigma`` broadcast; a single problem needs none.
    camera : Camera
        Interior orientation; distortion corrects the measured points. One
        camera per problem when its parameters are arrays (``camera.shape``
        broadcasts with the batch dimensions).
    sigma : float or array_like, shape (..., n) or (..., n, 2), optional
        Standard deviation of the image coordinates (mm), per problem, point
        or coordinate. None: unit weights, ``sigma0`` in mm.
    options : closerange.lsq.Options, optional
        Iteration control for the engine, and ``kernel``: the compiled twin of
        this function's array code (numba; ``"auto"`` takes it wherever numba
        is installed, ``"numpy"`` never), the same numbers to about 1e-12 (the
        start or the iteration count may differ where two starts reach the
        same minimum). The first call of a process loads it (0.5-0.7 s).

    Returns
    -------
    Orientation
        ``R`` (..., 3, 3), ``center`` (..., 3), ``sigma0``, ``cov`` and
        ``cofactor`` (..., 12, 12) over ``(Xs, Ys, Zs, a1 ... c3)``,
        ``residuals`` (..., n, 2), ``iterations``, ``converged``,
        ``termination``, ``start``, ``adjustment``; methods ``angles``,
        ``eo_cov``, ``summary``.

    Raises
    ------
    InputError
        Wrong shapes, NaN or infinite values, fewer than three points, sigma
        not positive, identical object points, bad ``camera``/``options``.
    DegenerateGeometryError
        All object points collinear; points behind the camera in the best
        solution (the message names them).
    DatumDefectError
        If the refinement of every start of a problem meets singular normal
        equations (too few points in too narrow a field, for instance).

    References
    ----------
    Lu Jue, Research on close-range photogrammetry with big rotation angle,
    eqs. 1-6. R. M. Haralick et al. (1994), Review and analysis of solutions
    of the three point perspective pose estimation problem, IJCV 13(3).
    R. Hartley (1997), In defense of the eight-point algorithm, PAMI 19(6).

    Examples
    --------
    Image 1 of Lu Jue's case study (f = 50 mm, centre (18, 5, 12) m,
    phi = -30 degrees), noise-free:

    >>> import closerange
    >>> from closerange.orient.resection import resection
    >>> camera = closerange.Camera(50.0)
    >>> R = closerange.rotation.from_angles(-30, 0, 0, degrees=True)
    >>> XYZ = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [0, 0, 10],
    ...                 [10, 0, 10], [10, 10, 10], [0, 10, 10], [5, 5, 11.0]])
    >>> xy = camera.project(R, [18.0, 5.0, 12.0], XYZ)
    >>> eo = resection(xy, XYZ, camera)
    >>> eo.center.round(6) + 0.0, str(eo.start)
    (array([18.,  5., 12.]), 'dlt')
    >>> eo.angles(degrees=True).round(6) + 0.0
    array([-30.,   0.,   0.])
    """
    options = _DEFAULTS if options is None else lsq.checked_options(options)
    image_points, object_points, weights, batch, camera, XYZ = _prepare(xy, XYZ, camera, sigma)
    m = len(image_points)
    solved, refined, slot, alternatives = _compiled(image_points, object_points, weights, camera, options)
    if not solved.all():
        rest = np.flatnonzero(~solved)
        shape = _object_shape(XYZ, batch)  # identical or collinear object points: the error names them
        part = _resection_numpy(image_points[rest], object_points[rest], None if weights is None else weights[rest],
                                camera.take(rest), (shape[0][rest], shape[1][rest]), options, rest, batch)
        if rest.size == m:
            refined, slot, alternatives = part
        else:
            refined = _merged(refined, part[0], rest)
            slot[rest] = part[1]
            for i, a in zip(rest, part[2]):
                alternatives[i] = a
    adjustment = _kept(refined, batch)
    x = adjustment.x
    if len(batch) > 1:
        nested = np.empty(m, dtype=object)
        nested[:] = alternatives
        alternatives = nested.reshape(batch).tolist()
    return Orientation(
        R=_matrix(x), center=x[..., :3], sigma0=adjustment.sigma0, cov=adjustment.cov,
        cofactor=adjustment.cofactor, residuals=adjustment.residuals.reshape(batch + image_points.shape[1:]),
        iterations=adjustment.iterations, converged=adjustment.converged, termination=lsq.deferred(lambda: adjustment.termination),
        start=np.array(START_SLOTS)[slot].reshape(batch)[()], adjustment=adjustment,
        alternatives=alternatives if batch else alternatives[0],
    )


def _compiled(image_points, object_points, weights, camera, options):
    """The problems the numba kernel (:mod:`._kernels`) solves, when it runs: (solved (m,), the engine's result
    (m, ...) of the kept candidates, their start slots (m,), the alternatives (empty lists)). The kernel checks
    the object points itself (identical, collinear) and leaves such problems to the array path, which explains."""
    m, n = image_points.shape[:2]
    if n < 6 or not _kernels.wanted(options.kernel):
        return np.zeros(m, dtype=bool), None, None, None
    w = np.ones(image_points.shape) if weights is None else weights
    cameras = np.empty((m, 3))  # (f, x0, y0) of each problem
    cameras[:, 0], cameras[:, 1], cameras[:, 2] = camera.f, camera.x0, camera.y0
    status, slot, x, v, Q, vtpv, iterations, converged, last = _kernels.resection(
        camera.corrected(image_points), object_points, w, cameras,
        (PLANAR_THICKNESS, _DLT_DETERMINED, _DLT_RESOLVED, _PRUNE), options)
    w = w.reshape(m, -1)
    n_observations = np.full(m, 2 * n) if weights is None else np.count_nonzero(w > 0, axis=-1)
    r, sigma0 = lsq.redundancy_sigma0(vtpv, n_observations, len(NAMES), 6)
    refined = lsq.Adjustment(
        title=ResectionModel.title, names=NAMES, x=x, residuals=v, weights=w, vtpv=vtpv, n_observations=n_observations,
        n_unknowns=len(NAMES), n_conditions=6, redundancy=r, sigma0=sigma0, cofactor=Q, iterations=iterations,
        converged=converged, last_correction=last, singular=np.zeros(m, dtype=bool), options=options)
    return status == 1, refined, slot, [[] for _ in range(m)]


def _merged(refined, part, rest):
    """``refined`` with the problems ``rest`` replaced by those of ``part``."""
    def merge(name):
        value = np.array(getattr(refined, name))
        value[rest] = getattr(part, name)
        return value

    return dataclasses.replace(refined, **{name: merge(name) for name in _PER_PROBLEM})


def _resection_numpy(image_points, object_points, weights, camera, shape, options, index, batch):
    """The array path of :func:`resection` for the flat problems ``index`` of ``batch``: (the engine's result of
    the kept candidate of each problem, its start slot, the alternatives of each problem)."""
    start = _start(image_points, object_points, camera, shape)
    minimal = image_points.shape[1] == MIN_POINTS
    # three points: every exact P3P solution in front is refined; else prune by the misfit
    refine = _worth_refining(start, camera, image_points, object_points, weights, minimal)
    count = refine.sum(axis=1)
    if not count.all():
        bad = index[np.flatnonzero(count == 0)[0]]
        raise DegenerateGeometryError(f"resection: no closed-form start could be computed{lsq.in_problem(bad, batch)}")
    problem, slot = np.nonzero(refine)
    x0 = np.concatenate([start.center[problem, slot], start.R[problem, slot].reshape(-1, 9)], axis=-1)
    one = len(problem) == len(image_points)  # one candidate per problem: no selection, no copies
    data = ((camera, image_points, object_points, weights) if one else
            (camera.take(problem), image_points[problem], object_points[problem],
             None if weights is None else weights[problem]))
    refined = _refine(data, x0, options)
    # three points: a solution that fits exactly counts even where the normal equations turned
    # singular (two P3P solutions about to merge, near the danger cylinder)
    exact = False
    if minimal:
        with np.errstate(invalid="ignore"):
            exact = np.sqrt(np.mean(refined.residuals**2, axis=-1)) <= EXACT_FIT * data[0].f
    failed = refined.singular & ~exact
    depth = _depth(_matrix(refined.x), refined.x[:, :3], data[2])
    if one and not minimal:
        best = problem
    else:
        in_front = (depth < 0).all(axis=-1) & ~failed
        score = np.where(failed | ~np.isfinite(refined.vtpv), np.inf, refined.vtpv)
        rank = np.where(refined.converged, 0, 1)
        # per problem the candidate with all points in front, converged, and the smallest v^T P v
        order = np.lexsort((score, rank, ~in_front, problem))
        best = order[np.unique(problem[order], return_index=True)[1]]
    if failed[best].any():
        bad = index[np.flatnonzero(failed[best])[0]]
        raise DatumDefectError(f"resection{lsq.in_problem(bad, batch)}: every closed-form start failed to refine "
                               "(singular normal equations): check for gross errors in the points")
    behind = depth[best] >= 0
    if behind.any():
        bad = int(np.flatnonzero(behind.any(axis=1))[0])
        error = DegenerateGeometryError(
            f"resection: the object points of rows {np.flatnonzero(behind[bad]).tolist()} lie behind the camera in "
            f"the best solution{lsq.in_problem(index[bad], batch)}; check the point numbering and the image axes "
            "(x right, y up)")
        error.rows = np.flatnonzero(behind[bad])  # for a caller that names them by its own ids
        raise error
    alternatives = [[] for _ in range(len(image_points))]
    if minimal:  # every other distinct exact solution in front
        size = np.linalg.norm(object_points - object_points.mean(axis=1, keepdims=True), axis=-1).max(axis=-1)
        tolerance = SAME_SOLUTION * np.concatenate([np.repeat(size[problem, None], 3, axis=1),
                                                    np.ones((len(problem), 9))], axis=1)
        ranked = ranked_distinct(refined.x, problem, len(image_points), in_front & (refined.converged | exact),
                                 (rank, score), tolerance)
        for p, k in zip(*np.nonzero(ranked >= 0)):  # at most four solutions per problem
            if ranked[p, k] != best[p]:
                alternatives[p].append((_matrix(refined.x[ranked[p, k]]), refined.x[ranked[p, k], :3]))
    kept = refined if one else dataclasses.replace(
        refined, **{name: getattr(refined, name)[best] for name in _PER_PROBLEM})
    return kept, slot[best], alternatives


def _kept(refined, batch):
    """The engine's result of the flat batch shaped by ``batch``."""
    def pick(name):
        value = getattr(refined, name)
        return value.reshape(batch + value.shape[1:]) if batch else value[0]

    return dataclasses.replace(refined, **{name: pick(name) for name in _PER_PROBLEM})


def _worth_refining(start, camera, image_points, object_points, weights, minimal):
    """Candidates (m, k) to refine: those with a start misfit v^T P v within
    _PRUNE times the problem's best, and within _PRUNE times the best of the
    candidates with every point in front. This drops the wrong P3P solutions
    that the further points reject, and approximate starts where an exact one
    exists. With three points (``minimal``) the candidates in front whose RMS
    image residual is within ``EXACT_START`` of the focal length: every real
    solution is exact, the real parts of complex roots of the quartic are not."""
    problem, slot = np.nonzero(start.valid)
    one = len(problem) == len(image_points)
    observed = camera.corrected(image_points)
    observed = observed if one else observed[problem]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        l = observed - (camera if one else camera.take(problem)).project(
            start.R[problem, slot], start.center[problem, slot], object_points if one else object_points[problem])
        misfit = np.full(start.valid.shape, np.inf)
        w = weights if weights is None or one else weights[problem]
        misfit[problem, slot] = np.sum(l * l if weights is None else w * l * l, axis=(-2, -1))
        if minimal:
            rms = np.full(start.valid.shape, np.inf)
            rms[problem, slot] = np.sqrt(np.mean(l * l, axis=(-2, -1)))
            f = camera.f if np.ndim(camera.f) == 0 else camera.f[:, None]
            return start.in_front & (rms <= EXACT_START * f)
    computed = np.isfinite(misfit)
    keep = np.zeros_like(computed)
    for group in (computed, computed & start.in_front):
        best = np.min(np.where(group, misfit, np.inf), axis=1, keepdims=True)
        keep |= group & (misfit <= _PRUNE * best)
    return keep


def _refine(data, x0, options):
    """Refine the candidates x0 (c, 12) in one engine call; a candidate whose
    normal equations turn singular (a wrong start that diverged) is flagged in
    ``singular`` and the others go on."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # a diverging start
        return lsq.adjust(ResectionModel(*data), x0, options, raise_singular=False)


@dataclass
class StartCandidates:
    """Closed-form candidate poses of :func:`resection_start`.

    Six slots per problem, in the order of :data:`START_SLOTS`: the DLT, the
    homography, four P3P solutions. ``R`` (..., 6, 3, 3) and ``center``
    (..., 6, 3) hold the candidates (NaN where a start was not used or has
    no solution); ``valid`` (..., 6) marks the computed ones, ``in_front``
    (..., 6) those with every point in front of the camera; ``method`` (6,)
    names the start of each slot.
    """

    R: np.ndarray
    center: np.ndarray
    valid: np.ndarray
    in_front: np.ndarray
    method: np.ndarray


def resection_start(xy, XYZ, camera):
    """Closed-form candidate poses for space resection, without approximate values.

    Which start is used when (DLT, homography, P3P) and why is in the module
    docstring. Arguments as for :func:`resection`; validation is the same.

    Returns
    -------
    StartCandidates
        ``R`` (..., 6, 3, 3), ``center`` (..., 6, 3), ``valid`` and
        ``in_front`` (..., 6), ``method`` (6,).

    Examples
    --------
    Four coplanar points on the plane X = 0, seen by a camera looking along +X
    (phi = 90 degrees):

    >>> import closerange
    >>> from closerange.orient.resection import resection_start
    >>> camera = closerange.Camera(20.0)
    >>> R = closerange.rotation.from_angles(90, 0, 0, degrees=True)
    >>> XYZ = np.array([[0, 0, 0], [0, 4, 0], [0, 4, 3], [0, 1, 3.0]])
    >>> start = resection_start(camera.project(R, [-10.0, 2, 1], XYZ), XYZ, camera)
    >>> start.valid.tolist()  # no DLT for four points, P3P as well
    [False, True, True, True, True, True]
    >>> str(start.method[1]), start.center[1].round(9) + 0.0
    ('homography', array([-10.,   2.,   1.]))
    """
    image_points, object_points, _, batch, camera, XYZ = _prepare(xy, XYZ, camera, None)
    start = _start(image_points, object_points, camera, _object_shape(XYZ, batch))
    return dataclasses.replace(start, **{
        name: np.reshape(getattr(start, name), batch + np.shape(getattr(start, name))[1:])
        for name in ("R", "center", "valid", "in_front")
    })


# --------------------------------------------------------------------------
# closed-form starts (flat batch: image (m, n, 2), object (m, n, 3))
# --------------------------------------------------------------------------
def _start(image_points, object_points, camera, shape):
    """StartCandidates of the flat batch: R (m, 6, 3, 3), center (m, 6, 3), ...; ``shape`` = the singular
    values (m, 3) and right singular vectors (m, 3, 3) of the centred object points."""
    m_count, n = image_points.shape[:2]
    vectors = camera.image_vectors(image_points)
    rays = vectors[..., :2] / -vectors[..., 2:]  # ray direction (x, y, -1)
    sv, Vt = shape
    planar = sv[:, 2] < PLANAR_THICKNESS * sv[:, 0]
    R = np.full((m_count, len(START_SLOTS), 3, 3), np.nan)
    center = np.full((m_count, len(START_SLOTS), 3), np.nan)
    if n >= 6:
        R[:, 0], center[:, 0], determined = _start_dlt(rays, object_points)
        R[~determined, 0] = np.nan  # coplanar points, a plane plus one point
    if n >= 4 and planar.any():  # three points are always planar, but a homography needs four
        R[planar, 1], center[planar, 1] = _start_homography(rays[planar], object_points[planar], Vt[planar])
    in_front = np.zeros((m_count, len(START_SLOTS)), dtype=bool)
    in_front[:, :2] = _in_front(R[:, :2], center[:, :2], object_points)
    use_p3p = (n < 6) | ~in_front[:, :2].any(axis=1)
    if use_p3p.any():
        R[use_p3p, 2:], center[use_p3p, 2:], real = _start_p3p(rays[use_p3p], object_points[use_p3p])
        if n == MIN_POINTS:  # no further point to accept the real part of a complex root
            R[use_p3p, 2:] = np.where(real[..., None, None], R[use_p3p, 2:], np.nan)
        in_front[use_p3p, 2:] = _in_front(R[use_p3p, 2:], center[use_p3p, 2:], object_points[use_p3p])
    valid = np.isfinite(R).all(axis=(-2, -1)) & np.isfinite(center).all(axis=-1)
    return StartCandidates(R=R, center=center, valid=valid, in_front=valid & in_front,
                           method=np.array(START_SLOTS))


def _in_front(R, center, object_points):
    """All points in front (depth u_z < 0) of each candidate (m, k)."""
    return (_depth(R, center, object_points[:, None]) < 0).all(axis=-1)


def _start_dlt(rays, object_points):
    """Linear DLT on the calibrated rays (x, y, -1) ~ R^T (X - C)."""
    P, sv = homogeneous_dlt(object_points, rays, gram=True)
    P[:, 2] *= -1.0  # third ray component is -1
    P *= np.sign(np.linalg.det(P[:, :, :3]))[:, None, None]  # P = s [R^T | -R^T C] with s > 0
    R = np.swapaxes(rotation.orthonormalize(P[:, :, :3], strict=False), -1, -2)
    # the centre is the null vector of P: cofactors, finite even where P[:, :3] is singular
    null = np.linalg.det(P[:, :, _MINORS].transpose(0, 2, 1, 3)) * _MINOR_SIGNS
    with np.errstate(divide="ignore", invalid="ignore"):
        center = null[:, :3] / null[:, 3:]
    determined = (sv[:, -2] > _DLT_DETERMINED * sv[:, -1]) & (sv[:, -2] > _DLT_RESOLVED * sv[:, 0])
    return R, center, determined


_MINORS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])  # the columns of P without column j
_MINOR_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])


def _start_homography(rays, object_points, Vt):
    """Plane-induced homography (x, y, -1) ~ s [R^T e1, R^T e2, R^T (Xc - C)] (u, v, 1)."""
    mean = object_points.mean(axis=1)
    E = np.stack([Vt[:, 0], Vt[:, 1], rotation.cross(Vt[:, 0], Vt[:, 1])], axis=-1)  # plane axes as columns
    plane = np.einsum("mni,mij->mnj", object_points - mean[:, None], E[..., :2])
    H, _ = homogeneous_dlt(plane, rays)
    H[:, 2] *= -1.0
    ray3 = np.concatenate([rays, -np.ones(rays.shape[:-1] + (1,))], axis=-1)
    plane3 = np.concatenate([plane, np.ones(plane.shape[:-1] + (1,))], axis=-1)
    H *= np.sign(np.einsum("mni,mij,mnj->m", ray3, H, plane3))[:, None, None]  # positive depth factors
    h1, h2, h3 = H[..., 0], H[..., 1], H[..., 2]
    s = 0.5 * (np.linalg.norm(h1, axis=-1) + np.linalg.norm(h2, axis=-1))[:, None]
    R_image_from_plane = rotation.orthonormalize(np.stack([h1 / s, h2 / s, rotation.cross(h1, h2) / s**2], axis=-1),
                                                 strict=False)
    R = E @ np.swapaxes(R_image_from_plane, -1, -2)
    return R, mean - np.einsum("mij,mj->mi", R, h3 / s)


def _start_p3p(rays, object_points):
    """P3P (:func:`.minimal.p3p`, Grunert's quartic) on the most spread triple: (m, 4) candidates
    ``R``, ``center`` and whether each comes from a real root."""
    idx = _spread_triple(object_points)
    P = np.take_along_axis(object_points, idx[..., None], axis=1)  # (m, 3, 3)
    j = np.concatenate([np.take_along_axis(rays, idx[..., None], axis=1), -np.ones(idx.shape + (1,))], axis=-1)
    return p3p(j, P)


def _spread_triple(object_points):
    """Indices (m, 3) of a well spread triple: far from the centroid, far from it, largest triangle."""
    def farthest(d):
        return np.argmax(np.linalg.norm(d, axis=-1), axis=1)

    rows = np.arange(len(object_points))
    i = farthest(object_points - object_points.mean(axis=1, keepdims=True))
    j = farthest(object_points - object_points[rows, i][:, None])
    k = farthest(rotation.cross(object_points - object_points[rows, i][:, None],
                          (object_points[rows, j] - object_points[rows, i])[:, None]))
    return np.stack([i, j, k], axis=-1)


# --------------------------------------------------------------------------
# validation and selection
# --------------------------------------------------------------------------
def _sigma(sigma, n):
    """sigma as (..., n, 2)-broadcastable array of positive numbers."""
    try:
        s = np.asarray(sigma, dtype=float)
    except (TypeError, ValueError):
        raise InputError("sigma must be a number or an array of numbers") from None
    if s.ndim >= 2 and s.shape[-2:] == (n, 2):
        pass
    elif s.ndim >= 1 and s.shape[-1] == n:
        s = s[..., None]
    elif s.ndim > 0:
        raise InputError(f"sigma must be a scalar or have shape (..., n) or (..., n, 2) with n = {n}, got {s.shape}")
    bad = ~(np.isfinite(s) & (s > 0))
    if bad.any():
        if s.ndim == 0:
            raise InputError(f"sigma must be a positive finite number, got {float(s)!r}")
        at = np.argwhere(bad)[0]
        batch = s.shape[:-2]
        where = lsq.in_problem(int(np.ravel_multi_index(at[:-2], batch)) if batch else 0, batch)
        raise InputError(f"sigma must be positive and finite; point {at[-2]} has {float(s[tuple(at)])!r}{where}")
    return s


def _prepare(xy, XYZ, camera, sigma):
    """Validated, broadcast and flattened (image (m, n, 2), object (m, n, 3), weights (m, n, 2) or None, batch,
    the camera of each problem (:meth:`Camera.flat`), the validated XYZ before broadcasting)."""
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a closerange.Camera, got {type(camera).__name__}")
    xy = points(xy, "xy", 2)
    XYZ = points(XYZ, "XYZ", 3)
    n = xy.shape[-2]
    if XYZ.shape[-2] != n:
        raise InputError(f"xy and XYZ must hold the same number of points, got {n} and {XYZ.shape[-2]}")
    if n < MIN_POINTS:
        raise InputError(f"resection needs at least {MIN_POINTS} points, got {n}")
    s = None if sigma is None else _sigma(sigma, n)
    shapes = [xy.shape[:-2], XYZ.shape[:-2]] + ([] if s is None else [s.shape[:-2]]) + [camera.shape]
    try:
        batch = shapes[0] if shapes.count(shapes[0]) == len(shapes) else np.broadcast_shapes(*shapes)
    except ValueError:
        names = ("xy", "XYZ") + (() if s is None else ("sigma",)) + ("camera",)
        raise InputError("the batch dimensions of " + ", ".join(
            f"{name} {shape}" for name, shape in zip(names, shapes)) + " do not broadcast") from None
    if 0 in batch:
        raise InputError(f"xy and XYZ hold no problem: the batch shape is {batch}")
    flat = batch + (n,)
    image_points = (xy if xy.shape[:-2] == batch else np.broadcast_to(xy, flat + (2,))).reshape(-1, n, 2)
    object_points = (XYZ if XYZ.shape[:-2] == batch else np.broadcast_to(XYZ, flat + (3,))).reshape(-1, n, 3)
    weights = None if s is None else np.broadcast_to(1.0 / s**2, flat + (2,)).reshape(-1, n, 2)
    return image_points, object_points, weights, batch, camera.flat(batch), XYZ


def _object_shape(XYZ, batch):
    """:func:`_check_object_points` of the validated XYZ, for each problem of the flat batch of shape ``batch``
    (the shape of shared object points serves every problem)."""
    shape = _check_object_points(XYZ)
    if XYZ.shape[:-2] != batch:
        repeat = np.broadcast_to(np.arange(int(np.prod(XYZ.shape[:-2]))).reshape(XYZ.shape[:-2]), batch).reshape(-1)
        shape = shape[0][repeat], shape[1][repeat]
    return shape


def _check_object_points(XYZ):
    """Identical points (InputError) and collinear sets (DegenerateGeometryError), per problem of XYZ;
    returns the singular values (k, 3) and right singular vectors (k, 3, 3) of the centred points of
    each of the k problems of XYZ."""
    n = XYZ.shape[-2]
    flat = XYZ.reshape(-1, n, 3)
    order = np.lexsort((flat[..., 2], flat[..., 1], flat[..., 0]), axis=-1)
    ordered = np.take_along_axis(flat, order[..., None], axis=1)
    same = (ordered[:, 1:] == ordered[:, :-1]).all(axis=-1)
    if same.any():
        problem, i = np.argwhere(same)[0]
        p, q = sorted((int(order[problem, i]), int(order[problem, i + 1])))
        raise InputError(f"XYZ: object points {p} and {q} are identical{lsq.in_problem(problem, XYZ.shape[:-2])}; "
                         "give each point once")
    sv, Vt = spread(flat - flat.mean(axis=1, keepdims=True))
    collinear = sv[:, 1] <= _COLLINEAR * sv[:, 0]
    if collinear.any():
        problem = int(np.flatnonzero(collinear)[0])
        raise DegenerateGeometryError(f"XYZ: all object points are collinear{lsq.in_problem(problem, XYZ.shape[:-2])}; "
                                      "the rotation about their line is not determined")
    return sv, Vt


_PER_PROBLEM = ("x", "residuals", "weights", "vtpv", "n_observations", "redundancy", "sigma0", "cofactor",
                "iterations", "converged", "last_correction", "singular")
