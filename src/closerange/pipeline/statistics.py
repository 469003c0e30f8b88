"""The figure set of a project's adjustment, typed: :class:`ProjectStatistics`, whose :meth:`to_dict` is
``result.json`` (version :data:`RESULT_VERSION`), which the result files and the report render: cameras (also
in pixels, with their correlations), images, points (with their error ellipsoids), check points against their
predicted precision, scale bars, the observed exterior orientation, residuals, status.

Every record is a frozen dataclass; optional entries (``None``) of an image are left out of ``result.json``.
The vocabulary: ``center`` a perspective centre, ``angles`` in the order their convention names them,
``XYZ`` an object point, ``std`` standard deviations, ``w`` Baarda's (or Pope's) test statistic, ``residual``
adjusted minus observed.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..bundle.metric import CAMERA_PARAMETERS, brown_correction
from ..bundle.stats import correlations
from ..io.project import DISTORTION_POWER
from ..orient.dlt import dlt_projection
from ..rotation import angle_covariance, angle_names, to_angles
from .general import ProjectiveResult

__all__ = ["ProjectStatistics", "project_statistics", "CHECK_RATIO", "RESULT_VERSION"]

#: the version of result.json's layout (:meth:`ProjectStatistics.to_dict`)
RESULT_VERSION = 2


def _optional():
    """A field left out of result.json when None."""
    return field(default=None, metadata={"optional": True})


def _plain(value):
    """JSON-ready plain data of a record (dataclasses, tuples, dicts, numpy values)."""
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not (f.metadata.get("optional") and getattr(value, f.name) is None)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True)
class Value:
    """A value with its a posteriori standard deviation (None: not estimated)."""

    value: float
    std: float | None


@dataclass(frozen=True)
class Correlations:
    """The correlation matrix of a camera's free interior orientation parameters."""

    names: tuple
    matrix: tuple


@dataclass(frozen=True)
class PixelCamera:
    """A camera as a pixel project measured it (column, row; distortion in pixel units)."""

    pixel_size: float
    parameters: dict


@dataclass(frozen=True)
class CameraFigures:
    camera: str
    parameters: dict  # name -> Value, mm
    format: tuple | None
    correlations: Correlations | None
    pixels: PixelCamera | None


@dataclass(frozen=True)
class ImageFigures:
    image: str
    camera: str
    center: tuple
    center_std: tuple
    angles: tuple
    angles_std: tuple
    view: tuple
    points: int
    rms_residual: tuple
    rms_residual_px: tuple | None
    interior_orientation: dict | None = _optional()  # image-variant parameters: name -> Value (mm)
    interior_orientation_px: dict | None = _optional()
    center_residual: tuple | None = _optional()  # observed (GNSS) centre: adjusted - observed
    center_w: tuple | None = _optional()
    angles_residual: tuple | None = _optional()  # observed (INS) angles
    angles_w: tuple | None = _optional()


@dataclass(frozen=True)
class PointFigures:
    point: str
    role: str
    XYZ: tuple
    std: tuple
    ellipsoid: tuple  # (3, 3) semi-axes, largest first
    rays: int


@dataclass(frozen=True)
class CheckPoint:
    point: str
    difference: tuple
    ratio: float
    flagged: bool


@dataclass(frozen=True)
class DistanceFigures:
    point1: str
    point2: str
    distance: float
    sigma: float | None
    adjusted: float
    residual: float
    w: float | None


@dataclass(frozen=True)
class RunFigures:
    datum: str
    observations: int
    unknowns: int
    conditions: int
    redundancy: int
    sigma0: float
    iterations: int
    converged: bool
    termination: str
    time_s: float
    status: str  # "ok", "flagged", "not converged"
    orientation: tuple  # the orientation steps (dicts: image, method, detail)


@dataclass(frozen=True)
class Flagged:
    """An observation rejected by data snooping: its misclosure ``v`` (computed - measured, mm) and ``w``."""

    image: str
    point: str
    w: float
    v: tuple


@dataclass(frozen=True)
class ResidualFigures:
    rms: tuple
    max_abs_w: float
    critical_w: float | None
    alpha: float
    test: str
    snooping: str
    flagged: tuple
    w: np.ndarray


@dataclass(frozen=True)
class ObservationColumns:
    """The observations of the final adjustment, one array each (image, point, x, y mm, residuals vx, vy, w)."""

    image: np.ndarray
    point: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    wx: np.ndarray
    wy: np.ndarray


@dataclass(frozen=True)
class ProjectStatistics:
    """The figure set of a project's adjustment (module docstring); :meth:`to_dict` is result.json."""

    closerange: str
    project: str
    object_units: str
    angles: dict  # convention, unit, names (in the convention's order)
    run: RunFigures
    failed_images: tuple
    left_out_points: tuple
    notes: tuple
    warnings: tuple
    cameras: tuple
    images: tuple
    points: tuple
    check_points: tuple
    distances: tuple
    check_rmse: tuple | None
    check_rmse_3d: float | None
    residuals: ResidualFigures
    observations: ObservationColumns

    def to_dict(self):
        """``result.json``: plain data, ``"version"`` first."""
        return {"version": RESULT_VERSION, **_plain(self)}

    def summary(self):
        run = self.run
        return (f"project {self.project}: {len(self.images)} images, {len(self.points)} points, sigma0 "
                f"{run.sigma0:.4g}, redundancy {run.redundancy}, {run.status}")


def _misclosures(result, rows, xy):
    """Computed - corrected measured image coordinates (k, 2) mm of observations left out of ``result``."""
    if isinstance(result, ProjectiveResult):
        return dlt_projection(result.L[rows[:, 0]], result.points[rows[:, 1]][:, None, :])[0][:, 0] - xy
    R, C = result.R[rows[:, 0]], result.centers[rows[:, 0]]
    u = np.einsum("kji,kj->ki", R, result.points[rows[:, 1]] - C)
    cam = result.image_cameras[rows[:, 0]]
    return -cam[:, :1] * u[:, :2] / u[:, 2:] - brown_correction(xy - cam[:, 1:3], cam)[0]


#: a check point is flagged when its difference is more than this many times its predicted standard deviation
#: (``sqrt(T / 3)``, T the 3-D test statistic) and the 3-D test fails at the family-wise alpha
CHECK_RATIO = 3.0


def _ellipsoid_axes(cov):
    """(n, 3, 3) semi-axes of the standard error ellipsoids (rows: sqrt(eigenvalue) times eigenvector, largest
    first); NaN where the covariance is not finite (points left out)."""
    cov = np.asarray(cov, dtype=float)
    good = np.isfinite(cov).all(axis=(1, 2))
    axes = np.full(cov.shape, np.nan)
    if good.any():
        w, V = np.linalg.eigh(cov[good])
        axes[good] = (np.sqrt(np.clip(w, 0, None))[:, :, None] * np.swapaxes(V, 1, 2))[:, ::-1]
    return axes


def _io_correlations(result, i):
    """The correlation matrix of camera i's free interior orientation parameters (names, matrix)."""
    free = np.flatnonzero(result.free[i])
    if not len(free):
        return None
    r = correlations(result.camera_cov[i][np.ix_(free, free)])
    return Correlations(tuple(CAMERA_PARAMETERS[q] for q in free), np.round(r, 6))


def _in_pixels(values, cov, free, ps):
    """An interior orientation (10,) with its covariance (10, 10) and free parameters (10,) of a pixel project
    as the user measured: f, the principal point's column and row, fx and fy (``f / (1 + b1)`` and ``f``, from
    ``x - x0 = f / (1 + b1) ...``, the affinity of docs/CONVENTIONS.md), the distortion in pixel units (closerange.io.project),
    with standard deviations propagated to first order; None for a mm camera."""
    if not ps:
        return None
    q = {p: k for k, p in enumerate(CAMERA_PARAMETERS)}
    f, b1 = values[q["f"]], values[q["b1"]]
    rows = {"f": np.eye(10)[q["f"]] / ps, "x0": np.eye(10)[q["x0"]] / ps, "y0": -np.eye(10)[q["y0"]] / ps}
    fx = np.zeros(10)
    fx[q["f"]], fx[q["b1"]] = 1 / (1 + b1) / ps, -f / (1 + b1) ** 2 / ps
    rows["fx"], rows["fy"] = fx, np.eye(10)[q["f"]] / ps
    for name, power in DISTORTION_POWER.items():
        rows[name] = np.eye(10)[q[name]] * ps ** power
    value = {"f": f / ps, "x0": values[q["x0"]] / ps, "y0": -values[q["y0"]] / ps, "fx": f / (1 + b1) / ps,
             "fy": f / ps, **{name: values[q[name]] * ps ** power for name, power in DISTORTION_POWER.items()}}
    out = {}
    for name, J in rows.items():
        used = free & (J != 0)
        var = float(J[used] @ cov[np.ix_(used, used)] @ J[used]) if used.any() else None
        out[name] = Value(float(value[name]), None if var is None else float(np.sqrt(max(var, 0.0))))
    return PixelCamera(float(ps), out)


def _image_variant(result, i, camera, ps):
    """Image i's own values of its camera's image-variant parameters: ``interior_orientation`` (mm, value and
    std) and, in a pixel project, ``interior_orientation_px``; nothing where the camera has none."""
    if isinstance(result, ProjectiveResult) or not result.variant[camera].any():
        return {}
    values, cov, variant = result.image_cameras[i], result.image_camera_cov[i], result.variant[camera]
    std = np.sqrt(np.clip(np.diagonal(cov), 0, None))
    names = [p for q, p in enumerate(CAMERA_PARAMETERS) if variant[q]]
    out = {"interior_orientation": {p: Value(float(values[q]), float(std[q]))
                                    for q, p in enumerate(CAMERA_PARAMETERS) if variant[q]}}
    pixels = _in_pixels(values, cov, variant, ps)
    if pixels is not None:
        out["interior_orientation_px"] = {p: v for p, v in pixels.parameters.items() if p in names}
    return out


def _observed_orientation(result, stats, i, unit):
    """Image i's observed centre and angles (GNSS/INS priors): residuals (adjusted - observed; object units and
    the project's angle unit) and w-tests, where observed; nothing for an image without."""
    if isinstance(result, ProjectiveResult) or result.priors is None or i not in result.priors.image:
        return {}
    priors = result.priors
    k, h = int(np.flatnonzero(priors.image == i)[0]), len(priors.image)
    v, w = result.adjustment.outer_residuals, stats.outer_w
    out = {}
    for name, row, scale in (("center", k, lambda a: a), ("angles", h + k, unit)):
        if np.isfinite(getattr(priors, f"{name}_sigma")[k]).any():
            observed = np.isfinite(getattr(priors, f"{name}_sigma")[k])
            out[f"{name}_residual"] = tuple(float(scale(x)) if o else None for x, o in zip(v[row], observed))
            out[f"{name}_w"] = tuple(float(x) if o else None for x, o in zip(w[row], observed))
    return out


def _distance_figures(result, stats, used_ids):
    """The observed distances (scale bars): given, adjusted, the residual (adjusted - given) and its w-test."""
    if isinstance(result, ProjectiveResult) or result.distances is None:
        return ()
    d = result.distances
    first = 0 if result.priors is None else 2 * len(result.priors.image)
    v = result.adjustment.outer_residuals[first:, 0]
    w = stats.outer_w[first:, 0]
    out = []
    for e, (a, b) in enumerate(d.index):  # a loop over the few distances
        diff = result.points[a] - result.points[b]
        out.append(DistanceFigures(used_ids[a], used_ids[b], float(d.distance[e]),
                                   float(d.sigma[e]) if d.sigma[e] > 0 else None, float(np.linalg.norm(diff)),
                                   float(v[e]), None if not np.isfinite(w[e]) else float(w[e])))
    return tuple(out)


def _check_point_flags(result, setup, check, alpha):
    """Per check point: adjusted - given, its ratio ``sqrt(T / 3)`` to the predicted precision with ``T = d^T
    (C_adjusted + C_given)^-1 d``, and whether it is flagged: ``T`` above the chi-square critical value at the
    family-wise ``alpha`` over all check points (Sidak) and the ratio above :data:`CHECK_RATIO`."""
    import scipy.stats
    if not check:
        return ()
    position = {p: i for i, p in enumerate(setup.used_ids)}
    given, given_sigma = setup.data.given, setup.data.given_sigma
    d = np.array([result.points[position[p]] - given[p] for p in check])
    C = np.array([result.point_cov[position[p]] + np.diag(np.nan_to_num(given_sigma[p]) ** 2) for p in check])
    with np.errstate(all="ignore"):
        T = np.einsum("ci,ci->c", d, np.linalg.solve(C + 1e-300 * np.eye(3), d[..., None])[..., 0])
        ratio = np.sqrt(T / 3)
    critical = scipy.stats.chi2.isf(-np.expm1(np.log1p(-alpha) / len(check)), 3)
    flagged = (T > critical) & (ratio > CHECK_RATIO)
    return tuple(CheckPoint(p, tuple(d[i].tolist()), float(ratio[i]), bool(flagged[i])) for i, p in enumerate(check))


def _sigma0_notes(adjustment, snooping):
    """A sentence when sigma0 differs clearly from 1 (global test at 1 %, and by more than 10 %)."""
    import scipy.stats
    r, s0 = int(adjustment.redundancy), float(adjustment.sigma0)
    if r < 1 or not np.isfinite(s0):
        return ()
    low, high = np.sqrt(scipy.stats.chi2.ppf([0.005, 0.995], r) / r)
    if low <= s0 <= high or abs(s0 - 1) <= 0.1:
        return []
    advice = (" Baarda's w-test assumes them right: with [adjustment] test = \"tau\" the test uses sigma0 "
              "estimated (Pope)" if snooping.test == "w" and snooping.method != "off" else "")
    return (f"sigma0 {s0:.4g} differs from 1 (the global test's 99 % interval for redundancy {r} is "
            f"[{low:.3g}, {high:.3g}]): the a priori standard deviations of the observations are off by about this "
            f"factor.{advice}",)


def project_statistics(project, orientation, setup, result, snooping, removed, alpha):
    """The :class:`ProjectStatistics` of a project's adjustment (``result`` the final bundle, ``snooping`` its
    data snooping, ``removed`` the points it left with too few rays, ``alpha`` the family-wise significance)."""
    from importlib.metadata import version

    adj, used_ids = result.adjustment, setup.used_ids
    position = {p: i for i, p in enumerate(used_ids)}
    given = setup.data.given
    check = [p for p in setup.compared if np.isfinite(given[p]).all() and np.isfinite(result.points[position[p]]).all()]
    check_flags = _check_point_flags(result, setup, check, alpha)
    names = tuple(project.images[i].name for i in setup.images)
    specs = {c.name: c for c in project.cameras}
    pixel_size = [specs[n].pixel_size if n in specs and specs[n].units == "pixels" else None
                  for n in setup.camera_names]
    status = ("not converged" if not adj.converged else
              "flagged" if orientation.failed or any(c.flagged for c in check_flags) else "ok")
    differences = np.array([c.difference for c in check_flags]).reshape(-1, 3)
    conv = project.angle_convention
    return ProjectStatistics(
        closerange=version("closerange"), project=project.name, object_units=project.object_units,
        angles={"convention": conv, "unit": "deg" if project.degrees else "rad", "names": list(angle_names(conv))},
        run=RunFigures(f"{adj.datum}" + ("" if adj.control == "none" else f"; control {adj.control}"),
                       int(adj.n_observations), int(adj.n_unknowns), int(adj.n_conditions), int(adj.redundancy),
                       float(adj.sigma0), int(adj.iterations), bool(adj.converged), str(adj.termination),
                       float(adj.time_s), status, tuple(orientation.methods)),
        failed_images=tuple(orientation.failed), left_out_points=tuple(orientation.left_out),
        notes=_sigma0_notes(adj, snooping),
        warnings=_warnings(project, orientation, setup, snooping, removed, check_flags, alpha, names),
        cameras=tuple(_camera_figures(result, i, name, specs, pixel_size[i])
                      for i, name in enumerate(setup.camera_names)),
        images=_image_figures(project, setup, result, snooping, names, pixel_size),
        points=_point_figures(result, setup, snooping),
        check_points=check_flags, distances=_distance_figures(result, snooping.statistics, used_ids),
        check_rmse=tuple(np.sqrt(np.mean(differences**2, axis=0)).tolist()) if check_flags else None,
        check_rmse_3d=float(np.sqrt(np.mean(np.sum(differences**2, axis=1)))) if check_flags else None,
        residuals=_residual_figures(result, setup, snooping, names),
        observations=_observation_columns(result, setup, snooping, names))


def _warnings(project, orientation, setup, snooping, removed, check_flags, alpha, names):
    rows, used_ids = setup.rows, setup.used_ids
    out = np.asarray(snooping.rejected, dtype=np.int64)
    warnings = list(setup.warnings) + list(orientation.notes)
    for point in removed:
        lost = [names[rows[o, 0]] for o in out if used_ids[rows[o, 1]] == point]
        warnings.append(f"point {point} is removed from the adjustment: "
                        + (f"data snooping rejected its observation in image {', '.join(lost)}, which left it too "
                           "few rays" if lost else "too few rays"))
    warnings += [f"check point {c.point}: its difference {np.linalg.norm(c.difference):.4g} "
                 f"{project.object_units} is {c.ratio:.3g} times its predicted standard deviation (3-D test at "
                 f"family-wise alpha {alpha:g}: flagged)" for c in check_flags if c.flagged]
    return tuple(warnings)


def _camera_figures(result, i, name, specs, pixel_size):
    std = np.sqrt(np.clip(np.diagonal(result.camera_cov[i]), 0, None))
    return CameraFigures(
        name, {p: Value(float(result.cameras[i, q]), float(std[q]) if result.free[i, q] else None)
               for q, p in enumerate(CAMERA_PARAMETERS)},
        tuple(specs[name].format) if name in specs and specs[name].format else None, _io_correlations(result, i),
        _in_pixels(result.cameras[i], result.camera_cov[i], result.free[i], pixel_size))


def _image_figures(project, setup, result, snooping, names, pixel_size):
    conv, degrees = project.angle_convention, project.degrees
    unit = (lambda a: np.degrees(a)) if degrees else (lambda a: a)
    kept = np.asarray(snooping.kept)
    img_of = setup.rows[kept, 0]
    eo_std = np.sqrt(np.clip(np.diagonal(result.eo_cov, axis1=-2, axis2=-1), 0, None))
    angles = unit(to_angles(result.R, conv))
    angle_std = unit(np.sqrt(np.diagonal(angle_covariance(result.R, result.eo_cov[:, 3:, 3:], conv), axis1=-2,
                                         axis2=-1)))
    v = result.residuals
    count = np.bincount(img_of, minlength=len(names))
    rms = np.sqrt(np.bincount(img_of, v[:, 0] ** 2, len(names)) / np.maximum(count, 1)), np.sqrt(
        np.bincount(img_of, v[:, 1] ** 2, len(names)) / np.maximum(count, 1))
    rms = np.where(count[:, None] > 0, np.stack(rms, axis=1), np.nan)
    out = []
    for i, name in enumerate(names):  # a loop over the images
        c = setup.image_camera[i]
        ps = pixel_size[c]
        out.append(ImageFigures(
            name, setup.camera_names[c], tuple(result.centers[i].tolist()), tuple(eo_std[i, :3].tolist()),
            tuple(angles[i].tolist()), tuple(angle_std[i].tolist()), tuple((result.R[i] @ [0.0, 0.0, -1.0]).tolist()),
            int(count[i]), tuple(rms[i].tolist()), tuple((rms[i] / ps).tolist()) if ps else None,
            **_image_variant(result, i, c, ps), **_observed_orientation(result, snooping.statistics, i, unit)))
    return tuple(out)


def _point_figures(result, setup, snooping):
    kept = np.asarray(snooping.kept)
    rays = np.bincount(setup.rows[kept, 1], minlength=len(setup.used_ids))
    std = np.sqrt(np.clip(np.diagonal(result.point_cov, axis1=-2, axis2=-1), 0, None))
    ellipsoids = _ellipsoid_axes(result.point_cov)
    role = setup.data.role
    return tuple(PointFigures(p, role.get(p, "tie"), tuple(result.points[i].tolist()), tuple(std[i].tolist()),
                              tuple(map(tuple, ellipsoids[i].tolist())), int(rays[i]))
                 for i, p in enumerate(setup.used_ids))


def _residual_figures(result, setup, snooping, names):
    rows, used_ids = setup.rows, setup.used_ids
    v, w = result.residuals, snooping.statistics.w
    out = np.asarray(snooping.rejected, dtype=np.int64)
    misclosures = _misclosures(result, rows[out], setup.obs_xy[out])
    flagged = tuple(Flagged(names[rows[o, 0]], used_ids[rows[o, 1]], float(wo), tuple(vo.tolist()))
                    for o, wo, vo in zip(out, snooping.w_rejected, misclosures))
    return ResidualFigures(
        tuple(np.sqrt(np.mean(v**2, axis=0)).tolist()), float(np.nanmax(np.abs(w))) if w.size else 0.0,
        None if snooping.method == "off" else float(snooping.critical), float(snooping.alpha), snooping.test,
        snooping.reason if snooping.method == "off" else "on", flagged, np.nan_to_num(w).ravel())


def _observation_columns(result, setup, snooping, names):
    kept = np.asarray(snooping.kept)
    img_of, pt_of = setup.rows[kept, 0], setup.rows[kept, 1]
    v, w = result.residuals, np.nan_to_num(snooping.statistics.w)
    xy = setup.obs_xy[kept]
    return ObservationColumns(np.array(names, dtype=object)[img_of], np.array(setup.used_ids, dtype=object)[pt_of],
                              xy[:, 0], xy[:, 1], v[:, 0], v[:, 1], w[:, 0], w[:, 1])
