"""Network design: the predicted precision of a planned network, from the normal equations alone (pre-analysis).

Before anyone takes a picture: plan a network (:mod:`closerange.simulate.network`:
rings, convergent pairs, a facade strip, around a box, a facade or given
points), check that the plan can be oriented and adjusted at all
(:func:`plan_problems`), and predict the standard deviation of every object
point and every exterior orientation (:func:`preanalysis`). No noise is
drawn: the image coordinates are the exact projections of the truth, one
metric bundle (:func:`closerange.bundle.metric.metric_bundle`, fixed interior
orientation, the control points fixed) starts at the truth and stops after
its first step (a correction of ~1e-11 of the measurement precision), and
its cofactor matrix, with weights ``1 / sigma^2`` of the planned image
sigma, is the a priori covariance (``sigma0 = 1``). The covariance of a
point is summarised by the semi-axes of its 1-sigma error ellipsoid (square
roots of the eigenvalues); the angles' standard deviations come from the
rotation increments by the angle Jacobian
(:func:`closerange.rotation.angle_covariance`).

A bad plan is named before anything is solved, one sentence per problem
(:class:`PlanError`): a point seen in fewer than 2 images (it cannot be
intersected), an image that sees fewer points than its orientation needs
(:data:`closerange.pipeline.MIN_CONTROL_RESECTION` control points for a
resection, else :data:`closerange.pipeline.MIN_TIE_RESECTION` points; only
points seen in 2 images or more count), a datum the plan cannot fix (fewer
than 3 control points seen in 2 images).

``closerange design`` writes the plan as a project (the exact image
coordinates, for ``closerange adjust`` and ``closerange montecarlo``), the
pre-analysis as ``design.json`` and its HTML report ``design.html``
(:func:`write_design`).
"""
from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bundle.metric import MetricNetwork, metric_bundle
from ..bundle.solver import Control, Observations, Options
from ..camera import Camera
from ..exceptions import InputError
from ..io.project import Project
from ..pipeline import MIN_CONTROL_RESECTION, MIN_TIE_RESECTION, adjust_project
from ..rotation import CONVENTIONS, angle_covariance, angle_names, to_angles
from ..simulate.network import Network, SurveyObject, pairs_network, points_object, ring_network, strip_network

__all__ = ["Preanalysis", "PlanError", "preanalysis", "plan_problems", "plan_network", "load_object",
           "object_from_option", "format_from_option", "write_design", "KINDS", "WORST_POINTS", "GIMBAL_MARGIN"]

#: the networks closerange design plans
KINDS = ("ring", "pairs", "strip")
#: how many of the worst points are named
WORST_POINTS = 10
#: degrees: an image whose secondary angle (omega of phi-omega-kappa, phi of omega-phi-kappa) is closer than this
#: to +-90 is at the convention's gimbal lock, where its first and third angles are not defined
GIMBAL_MARGIN = 1.0
#: the solver's options for the one step at the truth: Gauss-Newton (no damping), the numpy kernel (no JIT
#: compilation) and one BLAS thread (the reduced systems are small: threads cost more than they give)
_OPTIONS = dict(method="gauss-newton", max_iterations=3, step_tolerance=1e-8, kernel="numpy", threads=1)


class PlanError(InputError):
    """A plan that cannot be oriented or adjusted; ``problems`` holds every problem, one sentence each."""

    def __init__(self, name, problems):
        self.problems = tuple(problems)
        if len(self.problems) == 1:
            message = self.problems[0]
        else:
            message = f"plan {name} has {len(self.problems)} problems:\n" + "\n".join(
                f"  - {p}" for p in self.problems)
        super().__init__(message)


# --------------------------------------------------------------------------
# what a plan must satisfy
# --------------------------------------------------------------------------
def _problems(observed, image_ids, point_ids, roles, datum):
    """The problems of a measurement pattern ``observed`` (m, n) (module docstring), one sentence each."""
    rays = observed.sum(axis=0)
    control = roles == "control"
    problems = []
    for k in np.flatnonzero(rays < 2):
        seen = [str(image_ids[j]) for j in np.flatnonzero(observed[:, k])]
        where = f"1 image ({seen[0]})" if seen else "no image"
        problems.append(f"{'control point' if control[k] else 'point'} {point_ids[k]} is seen in {where}: "
                        "a point needs 2 images to be intersected")
    points, controls, weak = _support(observed, roles)
    for j in np.flatnonzero(weak):
        problems.append(f"image {image_ids[j]} sees {points[j]} point(s) ({controls[j]} control) that another "
                        f"image sees too: its orientation needs {MIN_TIE_RESECTION} points, or "
                        f"{MIN_CONTROL_RESECTION} control points for a resection")
    fixing = np.flatnonzero(control & (rays >= 2))
    if datum in ("control", "minimal") and len(fixing) < 3:
        names = f" ({', '.join(str(point_ids[k]) for k in fixing)})" if len(fixing) else ""
        problems.append(f"the datum cannot be fixed: {len(fixing)} control point(s){names} are seen in 2 images or "
                        "more, it needs 3")
    return problems


def _support(observed, roles):
    """The points and the control points (m,) each image sees that another image sees too, and which images
    that leaves too weak to be oriented (m,) bool."""
    usable = observed & (observed.sum(axis=0) >= 2)
    points, controls = usable.sum(axis=1), (usable & (roles == "control")).sum(axis=1)
    return points, controls, (points < MIN_TIE_RESECTION) & (controls < MIN_CONTROL_RESECTION)


def _kept(observed, roles):
    """The images and points that remain when the plan's problems are left out, round after round, until none
    is left; (m,) and (n,) bool."""
    images = np.ones(observed.shape[0], dtype=bool)
    points = np.ones(observed.shape[1], dtype=bool)
    while True:
        seen = observed & images[:, None] & points[None]
        new_images, new_points = images & ~_support(seen, roles)[2], points & (seen.sum(axis=0) >= 2)
        if (new_images == images).all() and (new_points == points).all():
            return images, points
        images, points = new_images, new_points


def _pattern(plan):
    """(observed (m, n), image ids, point ids, roles, datum kind) of a Network or a Project."""
    if isinstance(plan, Network):
        return plan.visibility(), plan.image_ids, plan.point_ids, np.asarray(plan.roles, dtype=str), "control"
    if not isinstance(plan, Project):
        raise InputError(f"the plan must be a closerange.simulate.network.Network or a closerange.io.project.Project, "
                         f"got {type(plan).__name__}")
    table, objects = plan.image_points, plan.object_points
    image_ids = tuple(image.name for image in plan.images)
    point_ids = tuple(dict.fromkeys([str(p) for p in objects.point] + [str(p) for p in table.point]))
    role = dict(zip((str(p) for p in objects.point), (str(r) for r in objects.role)))
    given = dict(zip((str(p) for p in objects.point), np.isfinite(objects.XYZ).all(axis=1)))
    roles = np.array([role.get(p, "tie") if role.get(p) != "control" or given[p] else "tie" for p in point_ids])
    observed = np.zeros((len(image_ids), len(point_ids)), dtype=bool)
    observed[[image_ids.index(str(i)) for i in table.image], [point_ids.index(str(p)) for p in table.point]] = True
    return observed, image_ids, point_ids, roles, plan.datum.kind


def plan_problems(plan):
    """Every reason why ``plan`` cannot be oriented or adjusted, one sentence each (module docstring).

    Parameters
    ----------
    plan : closerange.simulate.network.Network or closerange.io.project.Project
        A network's visibility, or a project's measurements (datum: the
        project's; control points without coordinates do not count).

    Returns
    -------
    list of str
        Empty when the plan is fine.

    Examples
    --------
    >>> from closerange.simulate.network import ring_network
    >>> plan_problems(ring_network(images=12, points=60, seed=1))
    []
    >>> problems = plan_problems(ring_network(images=6, points=30, seed=1, control=3))
    >>> len(problems), problems[0]
    (6, 'point 9 is seen in 1 image (IMG_004): a point needs 2 images to be intersected')
    >>> print(problems[-1].split(":")[0])
    image IMG_003 sees 5 point(s) (1 control) that another image sees too
    """
    return _problems(*_pattern(plan))


# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------
@dataclass
class Preanalysis:
    """Result of :func:`preanalysis`: the a priori precision (``sigma0 = 1``) of a planned network.

    Fields
    ------
    name, object_units : str
    sigma_mm : float or None
        The image-measurement standard deviation (None: it varies, see the project).
    convention : str ; degrees : bool
        The angles of the output (:mod:`closerange.rotation`).
    image_ids : tuple (m,) ; R (m, 3, 3) ; centers (m, 3)
        The images that take part, at the truth (a project: as adjusted).
    eo_cov : (m, 6, 6)
        A priori covariance of (Xs, Ys, Zs, theta) of each image (object
        units and rad; theta the object-frame rotation increment of the bundle).
    angle_std : (m, 3)
        Standard deviations of the angles of ``convention``, in its order, rad.
    image_points : (m,) int
        The points each image measures.
    point_ids : tuple (n,) ; roles (n,) ; points (n, 3) ; rays (n,)
        The points that take part, their roles, coordinates and number of images.
    point_cov : (n, 3, 3)
        A priori covariance of every point (zero for fixed control points).
    problems : tuple of str
        The plan's problems left out (``strict=False``) and images that could
        not be oriented (a project); empty for a fine plan.
    warnings : tuple of str
        The project's and the adjustment's warnings.
    bundle : closerange.bundle.metric.MetricResult
        The adjustment the covariances come from (its ``adjustment``: the
        solver's result).
    time_s : float
        Wall time of the pre-analysis.
    """

    name: str
    object_units: str
    sigma_mm: float | None
    convention: str
    degrees: bool
    image_ids: tuple
    R: np.ndarray
    centers: np.ndarray
    eo_cov: np.ndarray
    angle_std: np.ndarray
    image_points: np.ndarray
    point_ids: tuple
    roles: np.ndarray
    points: np.ndarray
    rays: np.ndarray
    point_cov: np.ndarray
    problems: tuple
    warnings: tuple
    bundle: object
    time_s: float

    @property
    def adjustment(self):
        """The solver's result (:class:`closerange.bundle.solver.BundleResult`)."""
        return self.bundle.adjustment

    @property
    def point_std(self):
        """(n, 3) standard deviations of X, Y, Z."""
        return np.sqrt(np.clip(np.diagonal(self.point_cov, axis1=-2, axis2=-1), 0.0, None))

    @property
    def semi_axes(self):
        """(n, 3) semi-axes of the 1-sigma error ellipsoids, largest first."""
        return np.sqrt(np.clip(np.linalg.eigvalsh(self.point_cov), 0.0, None))[:, ::-1]

    @property
    def center_std(self):
        """(m, 3) standard deviations of the perspective centres."""
        return np.sqrt(np.clip(np.diagonal(self.eo_cov, axis1=-2, axis2=-1)[:, :3], 0.0, None))

    def worst_points(self, count=WORST_POINTS):
        """Ids of the ``count`` points with the largest ellipsoid semi-axis, largest first (fixed points never)."""
        a1 = self.semi_axes[:, 0]
        order = [k for k in np.argsort(-a1, kind="stable") if a1[k] > 0]
        return [self.point_ids[k] for k in order[:count]]

    def statistics(self):
        """The design dict (a JSON-serialisable ``dict``, schema ``"kind": "design"``)."""
        unit = np.degrees if self.degrees else (lambda a: a)
        image_std = np.concatenate([self.center_std, unit(self.angle_std)], axis=1)
        views = self.R @ np.array([0.0, 0.0, -1.0])
        adj = self.adjustment
        return {
            "kind": "design",
            "project": self.name,
            "object_units": self.object_units,
            "sigma_mm": self.sigma_mm,
            "time_s": float(self.time_s),
            "angles": {"convention": self.convention, "unit": "deg" if self.degrees else "rad",
                       "names": list(angle_names(self.convention))},
            "run": {"datum": str(adj.datum), "observations": int(adj.n_observations),
                    "unknowns": int(adj.n_unknowns), "redundancy": int(adj.redundancy),
                    "iterations": int(adj.iterations), "converged": bool(adj.converged),
                    "termination": str(adj.termination)},
            "images": [{"image": str(name), "center": c, "view": v, "points": int(p), "std": s}
                       for name, c, v, p, s in zip(self.image_ids, self.centers.tolist(), views.tolist(),
                                                   self.image_points, image_std.tolist())],
            "points": [{"point": str(p), "role": str(r), "XYZ": x, "std": s, "axes": a, "rays": int(n)}
                       for p, r, x, s, a, n in zip(self.point_ids, self.roles, self.points.tolist(),
                                                   self.point_std.tolist(), self.semi_axes.tolist(), self.rays)],
            "worst_points": [str(p) for p in self.worst_points()],
            "problems": list(self.problems),
            "warnings": list(self.warnings),
        }

    def summary(self):
        """A short report: the plan, the adjustment it comes from, the precision figures, the worst points."""
        roles = list(self.roles)
        units, a1 = self.object_units, self.semi_axes[:, 0]
        angle_unit = "deg" if self.degrees else "rad"
        angles = np.degrees(self.angle_std) if self.degrees else self.angle_std
        free = a1 > 0
        sigma = "varying" if self.sigma_mm is None else f"{self.sigma_mm:g} mm"
        adj = self.adjustment.statistics()
        lines = [
            f"pre-analysis of {self.name}: {len(self.image_ids)} images, {len(roles)} points "
            f"({roles.count('control')} control, {roles.count('check')} check, {roles.count('tie')} tie); "
            f"image sigma {sigma}; a priori precision (sigma0 = 1), no noise drawn",
            f"  {adj['title']}",
            f"  {'observations / unknowns':<34}{adj['observations']} / {adj['unknowns']}, redundancy "
            f"{adj['redundancy']}, datum {adj['datum']}",
            f"  {'iterations':<34}{adj['iterations']}: {adj['termination']}",
        ]
        if free.any():
            worst = self.worst_points()
            std = np.median(self.point_std[free], axis=0)
            lines += [
                f"  {'points, median std X Y Z':<34}" + " ".join(f"{v:.3g}" for v in std) + f" {units}",
                f"  {'largest semi-axis, median / max':<34}{np.median(a1[free]):.3g} / {a1.max():.3g} {units} "
                f"(point {worst[0]})",
                f"  {'worst points (largest semi-axis)':<34}" + ", ".join(
                    f"{p} {a1[self.point_ids.index(p)]:.3g}" for p in worst),
            ]
        lines += [
            f"  {'centres, median std X Y Z':<34}" + " ".join(
                f"{v:.3g}" for v in np.median(self.center_std, axis=0)) + f" {units}",
            f"  {'angles, median std':<34}" + " ".join(
                f"{n} {v:.3g}" for n, v in zip(angle_names(self.convention), np.median(angles, axis=0)))
            + f" {angle_unit} ({self.convention})",
        ]
        lines += [f"  problem: {p}" for p in self.problems] + [f"  warning: {w}" for w in self.warnings]
        lines.append(f"  {'time':<34}{self.time_s:.3g} s")
        return "\n".join(lines)


# --------------------------------------------------------------------------
# the pre-analysis
# --------------------------------------------------------------------------
def preanalysis(plan, sigma=None, strict=True, convention=None, degrees=None, options=None):
    """The predicted precision of every point and orientation of a plan, from the normal equations alone.

    Parameters
    ----------
    plan : closerange.simulate.network.Network or closerange.io.project.Project
        A network: its truth gives the exact image coordinates of every
        visible point, and the bundle starts at the truth (fixed interior
        orientation, control points fixed). A project (e.g. written by
        ``closerange design``): adjusted as ``closerange adjust`` does
        (:func:`closerange.pipeline.adjust_project`, no approximate values,
        the project's datum, self-calibration and sigmas), the precision
        taken at its solution; with exact measurements that is the truth.
    sigma : float or array_like (n,), optional
        Image-measurement standard deviation, mm, for all points or per
        object point (a network's points, a project's ``object_points`` then
        measured ones); default the network's ``sigma_mm`` or the project's.
    strict : bool
        Raise :class:`PlanError` on a bad plan (default); False leaves the
        points and images at fault out (round after round, until the rest is
        fine) and lists them in ``problems``.
    convention : str, optional ; degrees : bool, optional
        Angles of the output; default the project's; for a network, in
        degrees, ``"phi-omega-kappa"`` unless an image is within
        :data:`GIMBAL_MARGIN` of its gimbal lock (omega = +-90 degrees: a
        camera looking along +-Y, as in a facade strip) and
        ``"omega-phi-kappa"`` keeps every image farther from its own. Images
        at the gimbal lock of the output convention are named in ``warnings``
        (their first and third angles, and those angles' standard deviations,
        are not defined).
    options : closerange.bundle.solver.Options, optional
        For the bundle of a network (default: Gauss-Newton, 3 iterations at
        most, the numpy kernel, one BLAS thread).

    Returns
    -------
    Preanalysis

    Raises
    ------
    PlanError (an InputError)
        Listing every problem of the plan (:func:`plan_problems`); with
        ``strict=False`` only when the datum cannot be fixed or nothing is left.
    InputError
        A bad ``sigma``, convention or plan.

    References
    ----------
    Lu Jue, eqs. 1 and 5 (collinearity and its derivatives); C. S. Fraser
    (1984), Network design considerations for non-topographic
    photogrammetry.

    Examples
    --------
    >>> from closerange.simulate.network import ring_network
    >>> result = preanalysis(ring_network(images=12, points=60, seed=1))
    >>> result.point_std.shape, int(result.bundle.iterations), bool(result.bundle.converged)
    ((64, 3), 1, True)
    >>> figures = result.statistics()
    >>> figures["kind"], len(figures["worst_points"]), figures["problems"]
    ('design', 10, [])
    """
    start = time.perf_counter()
    observed, image_ids, point_ids, roles, datum = _pattern(plan)
    problems = _problems(observed, image_ids, point_ids, roles, datum)
    if problems and strict:
        raise PlanError(getattr(plan, "name", "plan"), problems)
    images, points = _kept(observed, roles)
    rest = _problems(observed[images][:, points], [i for i, k in zip(image_ids, images) if k],
                     [p for p, k in zip(point_ids, points) if k], roles[points], datum)
    if rest or not images.any():
        raise PlanError(getattr(plan, "name", "plan"), problems + rest if rest else
                        problems + ["no image is left when the problems are left out"])
    if isinstance(plan, Network):
        convention = _convention_for(plan.R[images]) if convention is None else convention
        degrees = True if degrees is None else degrees
        sigma_mm = plan.sigma_mm if sigma is None else sigma
        return _network_preanalysis(plan, images, points, _point_sigma(sigma_mm, len(point_ids)), problems,
                                    convention, degrees, options, start)
    convention = plan.angle_convention if convention is None else convention
    degrees = plan.degrees if degrees is None else degrees
    return _project_preanalysis(plan, images, points, image_ids, point_ids, sigma, problems, convention, degrees,
                                start)


def _point_sigma(sigma, n):
    s = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)) if np.ndim(sigma) in (0, 1) else None
    if s is None or s.shape != (n,) or not (np.isfinite(s) & (s > 0)).all():
        raise InputError(f"sigma must be a positive number of mm or one per point ({n}), got {sigma!r}")
    return s


def _check_convention(convention):
    if convention not in CONVENTIONS:
        raise InputError(f"unknown angle convention {convention!r}; use one of {sorted(CONVENTIONS)}")


def _network_preanalysis(net, images, points, sigma, problems, convention, degrees, options, start):
    _check_convention(convention)
    R, C, X = net.R[images], net.centers[images], net.points[points]
    seen = net.visibility()[images][:, points]
    j, k = np.nonzero(seen)
    xy = net.camera.project(R, C, X)[j, k]  # exact: no noise
    sigma = sigma[points]
    control = np.flatnonzero(net.roles[points] == "control")
    network = MetricNetwork(Observations(j, k, xy, np.repeat(sigma[k, None], 2, axis=1)), (0,) * len(R),
                            (net.camera,), control=Control(control, X[control]))
    bundle = metric_bundle(network, R, C, X, Options(**_OPTIONS) if options is None else options)
    uniform = float(sigma[0]) if np.all(sigma == sigma[0]) else None
    return _result(net.name, "m", uniform, convention, degrees, [i for i, s in zip(net.image_ids, images) if s],
                   [p for p, s in zip(net.point_ids, points) if s], net.roles[points], bundle, seen.sum(axis=1),
                   seen.sum(axis=0), problems, (), start)


def _project_preanalysis(project, images, points, image_ids, point_ids, sigma, problems, convention, degrees,
                         start):
    _check_convention(convention)
    table = project.image_points
    image_index = np.array([image_ids.index(str(i)) for i in table.image], dtype=np.int64)
    point_index = np.array([point_ids.index(str(p)) for p in table.point], dtype=np.int64)
    keep = images[image_index] & points[point_index]
    table_sigma = table.sigma if sigma is None else np.repeat(
        _point_sigma(sigma, len(point_ids))[point_index, None], 2, axis=1)
    used = dataclasses.replace(table, image=table.image[keep], point=table.point[keep], xy=table.xy[keep],
                               sigma=table_sigma[keep], line=None if table.line is None else table.line[keep])
    result = adjust_project(dataclasses.replace(project, image_points=used))
    figures = result.statistics()
    counts = {i.image: i.points for i in figures.images}
    point = {p.point: p for p in figures.points}
    sigmas = np.unique(used.sigma)
    problems = list(problems) + [f"image {f['image']} could not be oriented: {f['reason']}"
                                 for f in figures.failed_images]
    return _result(project.name, project.object_units, float(sigmas[0]) if len(sigmas) == 1 else None, convention,
                   degrees, result.images, result.points, [point[p].role for p in result.points], result.bundle,
                   [counts[i] for i in result.images], [point[p].rays for p in result.points], problems,
                   list(figures.warnings), start)


def _result(name, units, sigma_mm, convention, degrees, image_ids, point_ids, roles, bundle, image_points, rays,
            problems, warnings, start):
    """The Preanalysis of an adjustment's cofactors (a priori: the weights are 1 / sigma^2)."""
    m = len(image_ids)
    eo = 6 * np.arange(m)[:, None] + np.arange(6)
    eo_cov = bundle.cofactor[eo[:, :, None], eo[:, None, :]]
    return Preanalysis(name=name, object_units=units, sigma_mm=sigma_mm, convention=convention, degrees=degrees,
                       image_ids=tuple(image_ids), R=bundle.R, centers=bundle.centers, eo_cov=eo_cov,
                       angle_std=np.sqrt(np.diagonal(angle_covariance(bundle.R, eo_cov[:, 3:, 3:], convention),
                                                     axis1=-2, axis2=-1)), image_points=np.asarray(image_points),
                       point_ids=tuple(point_ids), roles=np.asarray(roles, dtype=str), points=bundle.points,
                       rays=np.asarray(rays), point_cov=bundle.adjustment.point_cofactor, problems=tuple(problems),
                       warnings=tuple(warnings) + _gimbal_warning(bundle.R, image_ids, convention), bundle=bundle,
                       time_s=time.perf_counter() - start)


def _gimbal_margin(R, convention):
    """(m,) degrees between each image's secondary angle and +-90 (its gimbal lock) in ``convention``."""
    return 90.0 - np.abs(to_angles(R, convention, degrees=True)[..., 1])  # the middle angle


def _convention_for(R):
    """phi-omega-kappa, unless an image is at its gimbal lock and omega-phi-kappa keeps every image farther."""
    primary, other = (_gimbal_margin(R, c).min() for c in ("phi-omega-kappa", "omega-phi-kappa"))
    return "omega-phi-kappa" if primary < GIMBAL_MARGIN and other > primary else "phi-omega-kappa"


def _gimbal_warning(R, image_ids, convention):
    locked = np.flatnonzero(_gimbal_margin(R, convention) < GIMBAL_MARGIN)
    if not len(locked):
        return ()
    angle = angle_names(convention)[1]
    return (f"image(s) {', '.join(str(image_ids[j]) for j in locked)} are within {GIMBAL_MARGIN:g} degree of the "
            f"gimbal lock of {convention} ({angle} = +-90 degrees): their other two angles and those angles' "
            "standard deviations are not defined",)


# --------------------------------------------------------------------------
# closerange design
# --------------------------------------------------------------------------
def load_object(path):
    """An object given as points in a CSV file.

    The header names the columns: ``X, Y, Z`` (required), ``point`` (ids;
    default 1 ... n), ``role`` (``control | check | tie``; default: chosen
    as :func:`closerange.simulate.network.points_object` does) and ``nX, nY,
    nZ`` (outward surface normals; default: seen from every side).

    Returns
    -------
    closerange.simulate.network.SurveyObject

    Raises
    ------
    InputError
        Naming the file and line: a missing column, a number that is not
        one, an unknown role.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = pathlib.Path(folder) / "object.csv"
    ...     _ = path.write_text("point,X,Y,Z,role\\nA,0,0,0,control\\nB,1,0,0,control\\nC,0,1,0,control\\n"
    ...                         "D,0,0,1,tie\\n")
    ...     obj = load_object(path)
    >>> obj.point_ids, obj.roles.tolist()
    (('A', 'B', 'C', 'D'), ['control', 'control', 'control', 'tie'])
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as error:
        raise InputError(f"object file {path}: {error.strerror or error}") from None
    reader = csv.DictReader(text.splitlines())
    columns = [c.strip() for c in reader.fieldnames or ()]
    missing = [c for c in ("X", "Y", "Z") if c not in columns]
    if missing:
        raise InputError(f"object file {path} line 1: the header lacks the column(s) {', '.join(missing)}")
    normals = all(c in columns for c in ("nX", "nY", "nZ"))
    rows = list(reader)
    if not rows:
        raise InputError(f"object file {path} has no points")
    values = {c: [] for c in ("X", "Y", "Z", "nX", "nY", "nZ")}
    for line, row in enumerate(rows, 2):
        row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
        for c in values:
            if c in row and (c in "XYZ" or normals):
                try:
                    values[c].append(float(row[c]))
                except ValueError:
                    raise InputError(f"object file {path} line {line}: {c} = {row[c]!r} is not a number") from None
    ids = [(r.get("point") or "").strip() for r in rows] if "point" in columns else None
    roles = [(r.get("role") or "").strip() for r in rows] if "role" in columns else None
    for line, role in enumerate(roles or (), 2):
        if role not in ("control", "check", "tie"):
            raise InputError(f"object file {path} line {line}: role {role!r} is not control, check or tie")
    XYZ = np.column_stack([values["X"], values["Y"], values["Z"]])
    N = np.column_stack([values["nX"], values["nY"], values["nZ"]]) if normals else None
    return points_object(XYZ, normals=N, roles=roles, point_ids=ids)


def object_from_option(text):
    """``closerange design --object``: a box ``"WxDxH"`` (three lengths, e.g. ``"10x6x4"``) or a CSV file of
    points (:func:`load_object`).

    Examples
    --------
    >>> object_from_option("10x6x4.5")
    (10.0, 6.0, 4.5)
    """
    parts = str(text).lower().split("x")
    try:
        size = tuple(float(p) for p in parts)
    except ValueError:
        size = None
    if size is not None and len(size) == 3:
        return size
    if Path(text).is_file():
        return load_object(text)
    raise InputError(f"--object {text!r} is neither a box WxDxH (e.g. 10x6x4) nor a CSV file of points")


def format_from_option(text):
    """``closerange design --format``: the image format ``"WxH"`` in mm.

    Examples
    --------
    >>> format_from_option("36x24")
    (36.0, 24.0)
    """
    try:
        width, height = (float(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"--format {text!r} is not an image format WxH in mm (e.g. 36x24)") from None
    if not (width > 0 and height > 0 and np.isfinite(width) and np.isfinite(height)):
        raise InputError(f"--format {text!r}: width and height must be positive")
    return width, height


def plan_network(kind="ring", images=None, rings=None, points=None, f=24.0, camera_format=(36.0, 24.0),
                 sigma_mm=0.002, survey_object=None, seed=0):
    """The network ``closerange design`` plans (the defaults of each kind where an argument is None).

    Parameters
    ----------
    kind : {"ring", "pairs", "strip"}
        :func:`~closerange.simulate.network.ring_network`,
        :func:`~closerange.simulate.network.pairs_network` (``images / 2``
        pairs), :func:`~closerange.simulate.network.strip_network`.
    images : int ; rings : int
        Images in all; rings (ring, pairs) or rows (strip).
    points : int
        Random points on the box or facade (not with given points).
    f : float ; camera_format : (width, height)
        The camera, mm.
    sigma_mm : float
    survey_object : (3,) box size, (n, 3) points or SurveyObject, optional
        Default: a 10 x 6 x 4 box (ring, pairs), a 20 m wide, 8 m high facade (strip).
    seed : int

    Returns
    -------
    closerange.simulate.network.Network

    Examples
    --------
    >>> net = plan_network("pairs", images=8, points=50)
    >>> net.name, len(net.image_ids)
    ('pairs4', 8)
    """
    if kind not in KINDS:
        raise InputError(f"unknown network kind {kind!r}; use one of {', '.join(KINDS)}")
    common = dict(camera=Camera(float(f)), camera_format=tuple(camera_format), sigma_mm=sigma_mm, seed=seed)
    if survey_object is not None and not isinstance(survey_object, SurveyObject) and np.shape(survey_object) == (3,):
        common["size"] = tuple(float(v) for v in survey_object)
    elif survey_object is not None:
        common["object_points"] = survey_object
    if points is not None:
        common["points"] = points
    if kind == "ring":
        return ring_network(**common, **({} if images is None else {"images": images}),
                            **({} if rings is None else {"rings": rings}))
    if kind == "pairs":
        if images is not None and (not isinstance(images, int) or images < 2 or images % 2):
            raise InputError(f"a network of convergent pairs needs an even number of images, got {images!r}")
        return pairs_network(**common, **({} if images is None else {"pairs": images // 2}),
                             **({} if rings is None else {"rings": rings}))
    return strip_network(**common, **({} if images is None else {"images": images}),
                         **({} if rings is None else {"rows": rings}))


def write_design(network, analysis, directory):
    """Write a plan: the project (exact image coordinates), ``design.json`` and ``design.html``.

    Parameters
    ----------
    network : closerange.simulate.network.Network
    analysis : Preanalysis
        Of ``network`` (:func:`preanalysis`).
    directory : str or Path
        Created if needed; every file is written atomically.

    Returns
    -------
    list of Path
        The project directory, ``design.json``, ``design.html``.
    """
    from ..io.files import write_json_atomic
    from ..io.project import write_project
    from ..report.analysis import write_design_report

    directory = Path(directory)
    figures = analysis.statistics()
    project = dataclasses.replace(network.project(noise_mm=0.0), angle_convention=analysis.convention,
                                  degrees=analysis.degrees)
    project = write_project(project, directory)
    return [project, write_json_atomic(directory / "design.json", figures),
            write_design_report(figures, directory / "design.html")]
