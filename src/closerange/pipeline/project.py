"""A project adjusted as ``closerange adjust`` does it (:func:`adjust_project`): load -> index -> orient ->
bundle -> data snooping -> figures; and many projects serially or on dask (:func:`adjust_projects`)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..bundle.datum import projective
from ..bundle.general import DLTCameras
from ..bundle.auxiliary import Distances, ExteriorPriors
from ..bundle.metric import MetricNetwork, metric_bundle
from ..bundle.solver import Control, Observations, Options, solve as solve_blocks
from ..bundle.stats import ALPHA, data_snooping
from ..parallel import run_chunks
from ..rotation import from_angles
from ..exceptions import CloserangeError, InputError
from .general import ProjectiveResult, dlt_parameters
from .network import ImagePoints, NetworkOrientation, _listed, orient_network
from .statistics import ProjectStatistics, project_statistics

__all__ = ["ProjectResult", "adjust_project", "adjust_projects"]


@dataclass
class ProjectResult:
    """Result of :func:`adjust_project`.

    ``orientation`` (:class:`NetworkOrientation`, the approximations),
    ``bundle`` (:class:`closerange.bundle.metric.MetricResult` of the final
    adjustment, after data snooping), ``snooping``
    (:class:`closerange.bundle.stats.Snooping`), ``images`` and ``points``:
    the project's image names and point ids that took part (the bundle's
    order). :meth:`statistics` is the typed figure set
    (:class:`closerange.pipeline.statistics.ProjectStatistics`), whose ``to_dict()`` is ``result.json``, which
    the CSV files and the HTML report render.
    """

    project: object
    orientation: NetworkOrientation
    bundle: object
    snooping: object
    images: tuple
    points: tuple
    figures: ProjectStatistics

    def statistics(self):
        return self.figures

    @property
    def status(self):
        """``"ok"``: every image oriented, the bundle converged, nothing flagged; ``"flagged"``: a usable
        result with images not oriented or check points beyond their precision; ``"not converged"``: the
        bundle did not converge, the results are not usable."""
        return self.figures.run.status

    def summary(self):
        f = self.figures
        run = f.run
        lines = [f"closerange adjust: project {f.project}", "", self.orientation.summary(), "",
                 self.bundle.summary(), "", self.snooping.summary()]
        if f.check_rmse is not None:
            lines.append("check points (adjusted - given), RMS X Y Z: " + " ".join(
                f"{v:.4g}" for v in f.check_rmse) + f" {f.object_units}")
        lines += [f"warning: {w}" for w in f.warnings]
        lines += [f"note: {n}" for n in f.notes]
        lines.append(f"sigma0 {run.sigma0:.4g}, redundancy {run.redundancy}, "
                     f"{'converged' if run.converged else 'NOT converged: the results are not usable'}")
        return "\n".join(lines)


def adjust_project(project, options=None, progress=None):
    """Orient a project's images without approximate values and adjust it (``closerange adjust``).

    :func:`orient_network` gives the approximations (using the images'
    ``center``/``angles`` of project.toml where given and where they fit);
    the metric bundle (:func:`closerange.bundle.metric.metric_bundle`)
    adjusts every oriented image and every point seen in two of them (and
    every weighted control point seen in one) with the project's datum and
    self-calibration; data snooping (:func:`closerange.bundle.stats.data_snooping`,
    Baarda's w-test or, with ``[adjustment] test = "tau"``, Pope's tau test;
    Sidak's critical value for the project's family-wise ``alpha``, default
    5 %; off with ``snooping = false``) removes gross errors one at a time.

    Decisions (documented for the user):

    * check points are measured like tie points; their given coordinates
      never enter the adjustment and are compared with the adjusted ones
      (Lu Jue section 4); one whose difference exceeds its predicted
      precision (the 3-D test at the project's family-wise ``alpha``) is
      flagged, and so is the run;
    * control points without standard deviations are fixed, with them
      weighted (one project mixes none);
    * a point left with fewer than two rays after a rejection (a weighted
      control point: none) is removed from the adjustment and named;
    * a point that has no start value, or lies behind one of its images at
      the approximations, is left out and named;
    * datum ``"minimal"`` fixes X, Y, Z of the first two control points and Z
      of the third (object_points.csv order); further control points are
      then compared like check points;
    * datum ``"inner-7"`` ignores control coordinates in the adjustment
      (the approximations are in their frame when there are 3 or more);
    * datum ``"inner-15"`` adjusts the general bundle in the 11 DLT
      parameters of every image (Okamoto eqs. 5-12; the interior orientation
      of each image is free, distortion is not modelled) with the 15
      projective inner constraints, started from the orientation; each
      image's EO and (f, x0, y0, b1, b2) are the decomposition of its DLT,
      their covariance propagated from the DLT parameters';
    * no data snooping on a bundle that did not converge: its result is
      reported as not usable (``status``).

    Parameters
    ----------
    project : closerange.io.project.Project
    options : closerange.bundle.solver.Options, optional
        The bundle's (default: Levenberg-Marquardt, the project's ``max_iterations`` and ``loss``).
    progress : callable, optional
        ``progress(step)`` is called with the name of each step as it starts.

    Returns
    -------
    ProjectResult

    Raises
    ------
    InputError
        A project that cannot be adjusted (no image oriented, too few control
        points in the oriented images, a datum that the points do not fix).
    DegenerateGeometryError
        A network mirrored against the control frame.
    """

    say = progress or (lambda step: None)
    settings = dict(project.adjustment)
    alpha = float(settings.pop("alpha", ALPHA))
    snooping_on = bool(settings.pop("snooping", True))
    test = settings.pop("test", "w")
    if options is None:
        options = Options(method="levenberg-marquardt", step_tolerance=1e-8, precision_tolerance=1e-3, **settings)
    data = _ProjectData.of(project)
    say("orientation")
    control = (data.control_index, data.control_xyz)
    if project.datum.kind in ("inner-7", "inner-15") and len(data.control_index) < 3:
        control = ([], np.zeros((0, 3)))  # too few to give the frame: the inner constraints choose one
    observed = [j for j, image in enumerate(project.images) if image.center_sigma is not None]
    orientation = orient_network(ImagePoints(data.image_names, data.point_ids, data.xy), data.cams,
                                 control, sigma=data.sigma, uncalibrated=data.uncalibrated, priors=data.priors,
                                 centers=(observed, [project.images[j].center for j in observed]))
    if not orientation.oriented.any():
        reasons = "; ".join(f"{f['image']}: {f['reason']}" for f in orientation.failed)
        raise InputError(f"project {project.name}: no image could be oriented ({reasons})")
    setup = _BundleSetup.of(project, data, orientation, options)
    step = {"name": "bundle adjustment"}

    def iteration(it):
        say(f"{step['name']}: iteration {it['iteration']}, cost {float(np.ravel(it['cost'])[0]):.6g}")

    say(step["name"])
    removed = {}
    kept = setup.with_enough_rays(np.arange(len(setup.rows)), removed)
    final = {"kept": kept, "result": setup.bundle(kept, iteration)}

    def adjust(kept):
        kept = setup.with_enough_rays(kept, removed)
        if not np.array_equal(kept, final["kept"]):
            step["name"] = f"data snooping: {len(setup.rows) - len(kept)} observations out, adjusting again"
            final["kept"], final["result"] = kept, setup.bundle(kept, iteration)
        return final["result"].adjustment, kept

    say("data snooping")
    converged = bool(final["result"].adjustment.converged)
    off = ("off (snooping = false)" if not snooping_on else
           "not run: the bundle did not converge" if not converged else None)
    snooping = data_snooping(adjust, len(setup.rows), alpha=alpha, test=test, names=setup.label,
                             max_rejections=0 if off else None, off=off)
    result = final["result"]
    figures = project_statistics(project, orientation, setup, result, snooping, removed, alpha)
    return ProjectResult(project, orientation, result, snooping, setup.images_used, setup.used_ids, figures)


@dataclass
class _ProjectData:
    """A project's measurements as arrays: (m images, n points) in project order, the cameras of the images,
    the control points and the given approximations."""

    image_names: tuple
    point_ids: tuple
    xy: np.ndarray          # (m, n, 2) mm, NaN where not measured
    sigma: np.ndarray       # (m, n, 2) mm
    cams: list
    uncalibrated: np.ndarray
    role: dict
    given: dict
    given_sigma: dict
    control_index: list
    control_xyz: np.ndarray
    priors: list

    @classmethod
    def of(cls, project):
        table, objects = project.image_points, project.object_points
        image_names = tuple(image.name for image in project.images)
        listed = np.asarray(objects.point, dtype=str)
        measured = np.asarray(table.point, dtype=str)
        # the listed points first, then the others in the order first measured; indices by sorting, no loop
        every = np.concatenate([listed, measured])
        unique, first, code = np.unique(every, return_index=True, return_inverse=True)
        rank = np.empty(len(unique), dtype=np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(len(unique))
        point_ids = tuple(unique[np.argsort(first, kind="stable")].tolist())
        position = {p: i for i, p in enumerate(point_ids)}
        k = rank[code.reshape(-1)[len(listed):]]
        names = np.array(image_names, dtype=str)
        order = np.argsort(names, kind="stable")
        j = order[np.searchsorted(names[order], np.asarray(table.image, dtype=str))]
        m, n = len(image_names), len(point_ids)
        xy, sigma = np.full((m, n, 2), np.nan), np.ones((m, n, 2))
        xy[j, k], sigma[j, k] = table.xy, table.sigma
        specs = {c.name: c for c in project.cameras}
        role = dict(zip(listed.tolist(), np.asarray(objects.role, dtype=str).tolist()))
        given = dict(zip(listed.tolist(), objects.XYZ))
        given_sigma = dict(zip(listed.tolist(), objects.sigma))
        control = [p for p in point_ids if role.get(p) == "control"]
        priors = [None if image.center is None or image.angles is None else
                  (from_angles(*image.angles, project.angle_convention), np.asarray(image.center, dtype=float))
                  for image in project.images]
        return cls(image_names, point_ids, xy, sigma, [specs[image.camera].camera for image in project.images],
                   np.array(["f" in specs[image.camera].calibrate + specs[image.camera].calibrate_per_image
                             for image in project.images], dtype=bool),
                   role, given, given_sigma, [position[p] for p in control],
                   np.array([given[p] for p in control], dtype=float).reshape(-1, 3), priors)


@dataclass
class _BundleSetup:
    """What takes part in the bundle of a project and how it is solved (:func:`adjust_project`)."""

    project: object
    images: np.ndarray      # oriented images (project index)
    pts: np.ndarray         # points that take part (project index)
    used_ids: tuple
    rows: np.ndarray        # (k, 2): image (of images), point (of pts) of every observation
    obs_xy: np.ndarray
    obs_sigma: np.ndarray
    weighted: np.ndarray    # (len(pts),) bool: weighted control, which needs no second ray
    control: object
    compared: list
    datum_points: tuple | None
    start: tuple
    solve: object
    image_camera: tuple
    camera_names: list
    data: _ProjectData
    warnings: list

    @property
    def images_used(self):
        return tuple(self.data.image_names[i] for i in self.images)

    def label(self, o):
        """Observation ``o`` in the user's words: its image and point."""
        return f"image {self.data.image_names[self.images[self.rows[o, 0]]]}, point {self.used_ids[self.rows[o, 1]]}"

    @classmethod
    def of(cls, project, data, orientation, options):
        images = np.flatnonzero(orientation.oriented)
        seen = np.isfinite(data.xy[images, :, 0])
        warnings = list(getattr(project, "warnings", ()))
        pts, weighted = _taking_part(data, orientation, images, seen, warnings)
        rows = np.argwhere(seen[:, pts])
        used_ids = tuple(data.point_ids[p] for p in pts)
        position = {p: i for i, p in enumerate(used_ids)}
        camera_names = [c.name for c in project.cameras]
        image_camera = [camera_names.index(project.images[i].camera) for i in images]
        used_cameras = sorted(set(image_camera))
        image_camera = tuple(used_cameras.index(c) for c in image_camera)
        control, compared, datum_points = _datum(project, data, orientation, used_ids, position, warnings)
        kind = project.datum.kind
        start = (orientation.R[images], orientation.centers[images], orientation.points[pts])
        distances = _distances(project, position, warnings) if kind != "inner-15" else None
        if distances is not None and orientation.frame != "object":  # a model frame: its scale from the bars
            ends = start[2][distances.index]
            scale = float(np.median(distances.distance / np.linalg.norm(ends[:, 0] - ends[:, 1], axis=1)))
            start = (start[0], scale * start[1], scale * start[2])
        obs_xy = data.xy[images[rows[:, 0]], pts[rows[:, 1]]]
        obs_sigma = data.sigma[images[rows[:, 0]], pts[rows[:, 1]]]
        if kind == "inner-15":
            camera_names = [f"{data.image_names[i]} (DLT)" for i in images]
            image_camera = tuple(range(len(images)))
            solve = _projective_solver([orientation.cameras[i] for i in images], options)
        else:
            camera_names = [project.cameras[c].name for c in used_cameras]
            free = tuple(tuple(project.cameras[c].calibrate) for c in used_cameras)
            per_image = tuple(tuple(project.cameras[c].calibrate_per_image) for c in used_cameras)
            cameras = tuple(_started_camera(project.cameras[c].camera, free[k] + per_image[k], orientation,
                                            [j for i, j in enumerate(images) if image_camera[i] == k])
                            for k, c in enumerate(used_cameras))
            solve = _metric_solver(cameras, free, per_image, kind, options,
                                   tuple(data.image_names[i] for i in images), tuple(camera_names),
                                   _exterior_priors(project, images), distances)
        return cls(project, images, pts, used_ids, rows, obs_xy, obs_sigma, weighted[pts], control, compared,
                   datum_points, start, solve, image_camera, camera_names, data, warnings)

    def with_enough_rays(self, kept, removed):
        """``kept`` without the observations of points left with too few rays (fewer than two; a weighted
        control point: none); those points are recorded in ``removed`` (point -> image of the last ray lost)."""
        kept = np.asarray(kept, dtype=np.int64)
        while True:
            rays = np.bincount(self.rows[kept, 1], minlength=len(self.pts))
            short = (rays < np.where(self.weighted, 1, 2)) & (rays > 0)
            if not short.any():
                break
            kept = kept[~short[self.rows[kept, 1]]]
        lost = np.setdiff1d(np.arange(len(self.pts)), self.rows[kept, 1])
        for p in lost:
            removed.setdefault(self.used_ids[p], None)
        return kept

    def bundle(self, kept, iteration):
        """The bundle on the observations ``kept``, over the points they observe; points observed no more get
        NaN coordinates and covariances."""
        present = np.unique(self.rows[kept, 1])
        index = np.full(len(self.pts), -1, dtype=np.int64)
        index[present] = np.arange(len(present))
        obs = Observations(self.rows[kept, 0], index[self.rows[kept, 1]], self.obs_xy[kept], self.obs_sigma[kept])
        control = self.control
        if control is not None:
            keep = index[control.index] >= 0
            control = Control(index[control.index[keep]], control.XYZ[keep], mode=control.mode,
                              sigma=None if control.sigma is None else np.asarray(control.sigma)[keep],
                              axes=None if control.axes is None else np.asarray(control.axes)[keep])
        datum_points = None if self.datum_points is None else tuple(int(index[p]) for p in self.datum_points
                                                                       if index[p] >= 0)
        R, C, X = self.start
        result = self.solve(obs, self.image_camera, R, C, X[present], control, datum_points, iteration,
                            [self.used_ids[i] for i in present])
        if len(present) == len(self.pts):
            return result
        points = np.full(X.shape, np.nan)
        point_cov = np.full(X.shape + (3,), np.nan)
        points[present], point_cov[present] = result.points, result.point_cov
        return dataclasses.replace(result, points=points, point_cov=point_cov)


def _taking_part(data, orientation, images, seen, warnings):
    """The points that take part (project indices): seen in two oriented images (a weighted control point: in
    one), started and in front of their images; the others named in ``warnings``. Also (n,) whether each point
    is weighted control."""
    rays = seen.sum(axis=0)
    ids = np.array(data.point_ids, dtype=object)
    weighted = np.array([data.role.get(p) == "control" and bool(np.isfinite(data.given_sigma[p]).all())
                         for p in data.point_ids], dtype=bool)
    started = np.isfinite(orientation.points[:, 0])
    front = _in_front(orientation, images, seen)
    usable = ((rays >= 2) | (weighted & (rays >= 1))) & started & front
    why = {item["point"]: item["reason"] for item in orientation.left_out}
    for p in np.flatnonzero(~usable & (rays > 0)):
        reason = ("it lies behind one of its images at the approximations" if started[p] and not front[p] else
                  why.get(ids[p], "it has no start value") if rays[p] >= 2 or weighted[p] else
                  f"it is measured in {rays[p]} oriented image")
        warnings.append(f"point {ids[p]} is left out of the adjustment: {reason}")
    return np.flatnonzero(usable), weighted


def _datum(project, data, orientation, used_ids, position, warnings):
    """The control of the bundle (``Control`` or None), the points compared afterwards and the datum points of
    inner constraints (indices into ``used_ids``), by the project's datum kind."""
    role, kind = data.role, project.datum.kind
    compared = [p for p in used_ids if role.get(p) == "check"]
    ctrl = [p for p in used_ids if role.get(p) == "control"]
    control = datum_points = None
    if kind == "control":
        has_sigma = [bool(np.isfinite(data.given_sigma[p]).all()) for p in ctrl]
        if any(has_sigma) and not all(has_sigma):
            bare = ", ".join(p for p, s in zip(ctrl, has_sigma) if not s)
            raise InputError(f"project {project.name}: control points {bare} have no standard deviations "
                             "while others do: give all or none (none: fixed)")
        mode = "weighted" if ctrl and all(has_sigma) else "fixed"
        control = Control(np.array([position[p] for p in ctrl], dtype=np.int64),
                          np.array([data.given[p] for p in ctrl]).reshape(-1, 3), mode=mode,
                          sigma=np.array([data.given_sigma[p] for p in ctrl]) if mode == "weighted" else None
                          ) if ctrl else None  # none: the observed centres give the datum
    elif kind == "minimal":
        if len(ctrl) < 3:
            raise InputError(f"project {project.name}: datum 'minimal' needs 3 control points in the oriented "
                             f"images, got {len(ctrl)}")
        compared += ctrl[3:]
        control = Control(np.array([position[p] for p in ctrl[:3]], dtype=np.int64),
                          np.array([data.given[p] for p in ctrl[:3]]), mode="fixed",
                          axes=np.array([[1, 1, 1], [1, 1, 1], [0, 0, 1]], bool))
    else:
        compared += ctrl
        if orientation.frame != "object" and compared:  # an arbitrary frame: differences would mean nothing
            warnings.append(f"check and control points ({_listed(compared)}) are not compared: datum "
                            f'"{kind}" without 3 control points (or the images\' approximations) has no '
                            "object frame")
            compared = []
        if project.datum.points is not None:
            missing = [p for p in project.datum.points if p not in position]
            if missing:
                raise InputError(f"project {project.name}: datum points {', '.join(missing)} are not in the "
                                 "adjustment (not measured in two oriented images)")
            datum_points = tuple(position[p] for p in project.datum.points)
    return control, compared, datum_points


def _started_camera(camera, free, orientation, images):
    """A camera's start for the bundle: where f, x0, y0 are free, the orientation's closed forms for them (the
    planar start's, else the median of the DLTs' of the images the DLT oriented); the given values otherwise."""
    dlt_images = {m["image"] for m in orientation.methods if m["method"] == "dlt"}
    planar = [j for j in images if j in orientation.planar]
    dlts = [j for j in images if str(orientation.image_ids[j]) in dlt_images]
    if planar:
        values = {p: getattr(orientation.cameras[planar[0]], p) for p in ("f", "x0", "y0")}
    elif dlts:
        values = {p: float(np.median([getattr(orientation.cameras[j], p) for j in dlts])) for p in ("f", "x0", "y0")}
    else:
        return camera
    return dataclasses.replace(camera, **{p: v for p, v in values.items() if p in free})


def _in_front(orientation, images, seen):
    """(n,) bool: points in front of every oriented image that measures them, at the approximations (True where
    there is no approximation)."""
    X = orientation.points
    u = np.einsum("mji,mnj->mni", orientation.R[images], X[None] - orientation.centers[images][:, None])
    with np.errstate(invalid="ignore"):
        return ~((u[..., 2] >= 0) & seen).any(axis=0)


def _exterior_priors(project, images):
    """The observed exterior orientation (``[[image]] center_sigma`` / ``angles_sigma``) of the images that take
    part (``images``: project indices), or None."""
    specs = [project.images[i] for i in images]
    observed = [k for k, s in enumerate(specs) if s.center_sigma is not None or s.angles_sigma is not None]
    if not observed:
        return None

    def values(name, default):
        return np.array([getattr(specs[k], name) or (default,) * 3 for k in observed], dtype=float)

    return ExteriorPriors(np.array(observed, dtype=np.int64), values("center", np.nan),
                          values("center_sigma", np.inf), values("angles", np.nan), values("angles_sigma", np.inf),
                          project.angle_convention)


def _distances(project, position, warnings):
    """The project's distances between points that take part (``position``: point id -> index), or None; a
    distance with a point left out is named in ``warnings``."""
    table = project.distances
    if table is None:
        return None
    keep = np.array([a in position and b in position for a, b in zip(table.point1, table.point2)], dtype=bool)
    for a, b in zip(table.point1[~keep], table.point2[~keep]):
        warnings.append(f"the distance {a}-{b} is left out: {a if a not in position else b} is not in the adjustment")
    if not keep.any():
        return None
    index = np.array([[position[a], position[b]] for a, b in zip(table.point1[keep], table.point2[keep])])
    return Distances(index, table.distance[keep], np.nan_to_num(table.sigma[keep], nan=0.0))


def _metric_solver(cameras, free, per_image, kind, options, image_labels, camera_labels, priors, distances):
    def solve(obs, image_camera, R, C, X, control, datum_points, iteration, point_labels):
        network = MetricNetwork(obs, image_camera, cameras, free=free, per_image=per_image, control=control,
                                datum=kind, datum_points=datum_points, priors=priors, distances=distances, image_labels=image_labels, camera_labels=camera_labels,
                                point_labels=tuple(point_labels))
        return metric_bundle(network, R, C, X, options, progress=iteration)
    return solve


def _projective_solver(cameras, options):
    def solve(obs, image_camera, R, C, X, control, datum_points, iteration, point_labels):
        return ProjectiveResult.of(solve_blocks(DLTCameras(), dlt_parameters(R, C, cameras), X, obs,
                                                datum=projective(points=datum_points), options=options))
    return solve


def _adjust_one(_, project):
    """One project of :func:`adjust_projects`: its figures, or the sentence why it could not be adjusted."""
    try:
        return adjust_project(project).statistics(), None
    except CloserangeError as error:
        return None, str(error)


def adjust_projects(projects, workers=None, scheduler=None, progress=None):
    """Adjust many projects (or epochs), serially or on a dask cluster (:func:`closerange.parallel.run_chunks`).

    Returns ``[(figures, None) or (None, reason)]`` in the order of
    ``projects``: a project that cannot be adjusted is named by its reason
    and the others are still solved.
    """
    return run_chunks(_adjust_one, None, list(projects), workers, scheduler, progress).results
